"""Simulate Range, start to finish, as a job the modal operator and the CLI share."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..sim import SimSettings, pipeline
from ..sim.errors import StuntDoubleError
from ..sim.schedule import Impulse, StrengthSchedule, control_frames
from . import animated, bake, rig

VERSION = "0.1.0"


@dataclass(frozen=True)
class RunSummary:
    object_name: str
    frame_start: int
    frame_end: int
    mean_error_mm: float
    max_error_mm: float
    foot_penetration_mm: float
    seconds: float
    action_name: str
    report: str = ""

    def text(self) -> str:
        return (f"Simulated '{self.object_name}' frames {self.frame_start}-{self.frame_end} in {self.seconds:.2f} s: "
                f"{self.report}")


def settings_from_props(props) -> SimSettings:
    """The object's Stunt Double properties as validated simulation settings."""
    return SimSettings(
        body_mass=props.body_mass, joint_stiffness=props.joint_stiffness, joint_damping=props.joint_damping,
        root_stiffness=props.root_stiffness, root_damping=props.root_damping,
        use_root_actuator=props.use_root_actuator, joint_strength=props.joint_strength,
        friction=props.friction, blend_in=props.blend_in, blend_out=props.blend_out,
        gain_mode=props.gain_mode, settling_time=props.settling_time,
        root_settling_time=props.root_settling_time, root_strength=props.root_strength,
        recover_frames=props.recover_frames, part_strength=tuple(props.part_strength),
        part_settling_time=tuple(props.part_settling_time),
        part_overrides=tuple((b.name, b.part) for b in props.bone_parts if b.part != "AUTO"),
    )


def strength_schedule(obj, frame_start: int, frame_end: int, fps: float, settings: SimSettings) -> StrengthSchedule:
    """Global, root and per-part strength at every control step, from their F-curves."""
    frames = control_frames(frame_start, frame_end, fps, settings.control_rate)
    path = "stunt_double."
    return StrengthSchedule(
        joint=animated.sample(obj, path + "joint_strength", frames, settings.joint_strength),
        root=animated.sample(obj, path + "root_strength", frames, settings.root_strength),
        parts=np.stack([animated.sample(obj, path + "part_strength", frames, settings.part_strength[i], index=i)
                        for i in range(len(settings.part_strength))], axis=1),
    )


def resolve_range(scene, props) -> tuple[int, int]:
    """The object's own range if set, else the preview or scene range clipped to its animation.

    Blender's BVH importer never shortens the scene, so a 90-frame clip often
    sits in a 1-250 scene; the scene range is a default, not a request.
    """
    if props.use_custom_range:
        return int(props.frame_start), int(props.frame_end)
    if scene.use_preview_range:
        start, end = int(scene.frame_preview_start), int(scene.frame_preview_end)
    else:
        start, end = int(scene.frame_start), int(scene.frame_end)
    obj = props.id_data
    try:
        lo, hi = rig.animation_range(obj)
    except (StuntDoubleError, AttributeError):
        return start, end
    clipped = max(start, int(np.ceil(lo))), min(end, int(np.floor(hi)))
    return clipped if clipped[0] < clipped[1] else (start, end)


class SimulationJob:
    """Sample and build on creation, ``step`` until done, then ``finish`` bakes.

    Nothing in the scene changes before ``finish``; dropping the job is a
    clean cancel.
    """

    def __init__(self, scene, obj, frame_start: int, frame_end: int, settings: SimSettings,
                 impulses: tuple[Impulse, ...] = ()) -> None:
        self.started = time.perf_counter()
        self.scene = scene
        self.object_name = obj.name
        self.settings = settings
        self.timings: dict[str, float] = {}
        self.rig = _sample_without_previous_bake(scene, obj, frame_start, frame_end)
        self.timings["sample"] = time.perf_counter() - self.started
        t = time.perf_counter()
        schedule = strength_schedule(obj, frame_start, frame_end, self.rig.fps, settings)
        self.sim = pipeline.prepare(self.rig.skeleton, self.rig.frames, self.rig.fps, self.rig.world_rot,
                                    self.rig.world_heads, frame_start, frame_end, settings, schedule, impulses)
        self.timings["build"] = time.perf_counter() - t

    @property
    def progress(self) -> float:
        return self.sim.k / max(self.sim.ref.steps, 1)

    def step(self, control_steps: int = 25) -> bool:
        """Advance; True while there is more to simulate."""
        return self.sim.advance(control_steps)

    def finish(self, obj) -> RunSummary:
        while self.step(1000):
            pass
        self.timings["simulate"] = self.sim.wall_time
        t = time.perf_counter()
        run = pipeline.finish(self.sim)
        self.timings["measure"] = time.perf_counter() - t
        t = time.perf_counter()
        frames = np.arange(self.rig.frame_start, self.rig.frame_end + 1).astype(float)
        heads, rots = run.result.sample(frames)
        pose = bake.pose_matrices(self.rig, frames, heads, rots)
        basis = bake.basis_matrices(self.rig, pose, self.rig.sim_bones)
        channels = bake.channels_for(self.rig, frames, basis)
        s = self.settings
        meta = {"version": VERSION, "frame_start": self.rig.frame_start, "frame_end": self.rig.frame_end,
                "mean_error_mm": run.report.mean_error * 1000, "max_error_mm": run.report.max_error * 1000,
                "max_error_clean_mm": run.report.max_error_clean * 1000,
                "foot_penetration_mm": run.report.foot_penetration * 1000,
                "foot_penetration_clean_mm": run.report.foot_penetration_clean * 1000,
                "glitch_frames": [float(f) for f in run.report.glitch_frames],
                "small_glitches": _by_bone(self.sim.ref.small_glitches, self.rig.skeleton.names),
                "root_bone": self.rig.skeleton.names[0], "floor_height": float(self.sim.h.floor_height),
                "root_height_start": run.report.root_height_start, "root_height_end": run.report.root_height_end,
                "settings": _settings_record(s)}
        action, _, _ = bake.write_bake(obj, self.rig, frames, channels, s.blend_in, s.blend_out, meta)
        self.timings["bake"] = time.perf_counter() - t
        summary = RunSummary(
            object_name=obj.name, frame_start=self.rig.frame_start, frame_end=self.rig.frame_end,
            mean_error_mm=run.report.mean_error * 1000, max_error_mm=run.report.max_error * 1000,
            foot_penetration_mm=run.report.foot_penetration * 1000,
            seconds=time.perf_counter() - self.started, action_name=action.name, report=run.report.summary())
        props = obj.stunt_double
        props.last_mean_error = summary.mean_error_mm
        props.last_max_error = summary.max_error_mm
        props.last_seconds = summary.seconds
        props.last_range = (summary.frame_start, summary.frame_end)
        props.has_result = True
        return summary


def _settings_record(s: SimSettings) -> dict:
    """Settings as ID-property-friendly values (numbers, strings, number lists)."""
    out = {}
    for k, v in vars(s).items():
        if isinstance(v, bool):
            out[k] = int(v)
        elif isinstance(v, (int, float)):
            out[k] = float(v)
        elif isinstance(v, str):
            out[k] = v
        elif k == "part_overrides":
            out[k] = {bone: group for bone, group in v}
        else:
            out[k] = [float(x) for x in v]
    return out


def _by_bone(glitches, names) -> dict:
    """{bone: [frames]}: ID properties cannot hold mixed lists."""
    out: dict[str, list[float]] = {}
    for frame, bone in glitches:
        out.setdefault(names[bone], []).append(float(frame))
    return out


def _sample_without_previous_bake(scene, obj, frame_start: int, frame_end: int) -> rig.RigSamples:
    """Sample the capture as the animator sees it, minus our own earlier result."""
    track = bake.find_track(obj)
    muted = track.mute if track is not None else None
    if track is not None:
        track.mute = True
    try:
        return rig.sample_rig(scene, obj, frame_start, frame_end)
    finally:
        if track is not None:
            track.mute = muted
            scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)


def simulate(scene, obj, frame_start: int, frame_end: int, settings: SimSettings,
             report=print, chunk: int = 100) -> RunSummary:
    """Synchronous run with progress lines, for background mode and the CLI."""
    job = SimulationJob(scene, obj, frame_start, frame_end, settings)
    last = -1
    while job.step(chunk):
        pct = int(job.progress * 100)
        if pct // 10 != last // 10:
            report(f"Stunt Double: simulating {pct}%")
            last = pct
    summary = job.finish(obj)
    report(summary.text())
    return summary


def export_mjcf(scene, obj, frame_start: int, frame_end: int, settings: SimSettings, filepath: str) -> str:
    """Write the humanoid (and its floor) the range would simulate, as MJCF."""
    job = SimulationJob(scene, obj, frame_start, frame_end, settings)
    xml = job.sim.h.to_xml()
    with open(filepath, "w", encoding="utf-8") as fh:
        fh.write(xml)
    return filepath


__all__ = ["RunSummary", "SimulationJob", "StuntDoubleError", "export_mjcf", "resolve_range",
           "settings_from_props", "simulate"]
