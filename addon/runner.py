"""Simulate Range, start to finish, as a job the modal operator and the CLI share."""
from __future__ import annotations

import time

import numpy as np

from ..sim import SimSettings, pipeline
from ..sim.errors import StuntDoubleError
from ..sim.schedule import Impulse
from . import action_io, bake, controller_layers, pending, rig, scene_job
from .figure import (VERSION, RunSummary, _sample_without_previous_bake, bake_character, character_channels,
                     check_can_play, check_impulse_bones, impulse_events, mujoco_warnings, next_bake,
                     settings_from_props, strength_schedule)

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
        lo, hi = _keyed_animation_range(obj)
    except (StuntDoubleError, AttributeError):
        return start, end
    clipped = max(start, int(np.ceil(lo))), min(end, int(np.floor(hi)))
    return clipped if clipped[0] < clipped[1] else (start, end)


def _keyed_animation_range(obj) -> tuple[float, float]:
    """``rig.animation_range``, but a capture the bake pushed down counts by its keys, not by its strip, which
    reaches far past them when the capture extrapolates: the default range is the same before and after."""
    lo, hi = rig.animation_range(obj)
    strip = bake.tracks.find_strip(obj, "capture")
    if strip is None or strip.action is None or strip.frame_end - strip.frame_start < 2 * action_io.EXTEND_MARGIN:
        return lo, hi
    ad = obj.animation_data
    spans = [action_io.keyed_range(strip.action, getattr(strip, "action_slot", None))]
    if ad.action is not None and rig._has_keys(ad.action):
        spans.append(tuple(ad.action.frame_range))
    spans += [(s.frame_start, s.frame_end) for t in ad.nla_tracks if not t.mute for s in t.strips
              if s.action is not None and not s.mute and s != strip]
    return min(a for a, _ in spans), max(b for _, b in spans)


class SimulationJob:
    """Sample and build on creation, ``step`` until done, then ``finish`` bakes.

    Nothing in the scene changes before ``finish``; dropping the job is a
    clean cancel.
    """

    def __init__(self, scene, obj, frame_start: int, frame_end: int, settings: SimSettings,
                 impulses: tuple[Impulse, ...] = (), scene_mode: bool | None = None) -> None:
        self.started = time.perf_counter()
        self.scene = scene
        self.object_name = obj.name
        self.settings = settings
        self.timings: dict[str, float] = {}
        self.scene_job = None
        self.warnings: list[str] = []
        self.edits: list = []
        check_can_play(obj)
        # Sampling may step frames: un-keyed edits are put back, whether the run goes on or is refused here.
        with pending.kept(scene, self.edits), mujoco_warnings(self.warnings):
            self._build(scene, obj, frame_start, frame_end, settings, impulses, scene_mode)

    def _build(self, scene, obj, frame_start, frame_end, settings, impulses, scene_mode) -> None:
        # Other enabled armatures or collider objects: the whole stunt scene simulates together.
        if scene_mode is None:
            scene_mode = scene_job.has_scene(scene, obj)
        if scene_mode:
            self.scene_job = scene_job.SceneJob(scene, obj, frame_start, frame_end, settings, impulses)
            self.rig, self.sim, self.timings = self.scene_job.rigs[0], self.scene_job.sim, self.scene_job.timings
            return
        self.rig = _sample_without_previous_bake(scene, obj, frame_start, frame_end)
        self.timings["sample"] = time.perf_counter() - self.started
        t = time.perf_counter()
        schedule = strength_schedule(obj, frame_start, frame_end, self.rig.fps, settings)
        impulses = tuple(impulses) + impulse_events(scene, obj, frame_start, frame_end)
        check_impulse_bones(obj, self.rig, impulses)
        self.plan = controller_layers.plan(scene, obj, self.rig, settings)
        self.sim = pipeline.prepare(self.rig.skeleton, self.rig.frames, self.rig.fps, self.rig.world_rot,
                                    self.rig.world_heads, frame_start, frame_end, settings, schedule, impulses,
                                    targets=self.plan.targets if self.plan is not None else None)
        self.timings["build"] = time.perf_counter() - t

    @property
    def progress(self) -> float:
        return self.sim.k / max(self.sim.ref.steps, 1)

    def step(self, control_steps: int = 25) -> bool:
        """Advance; True while there is more to simulate."""
        with mujoco_warnings(self.warnings):
            if self.scene_job is not None:
                return self.scene_job.step(control_steps)
            return self.sim.advance(control_steps)

    def finish(self, obj) -> RunSummary:
        summary = self._finish(obj)
        pending.settled(self.scene, self.edits)  # the new NLA re-evaluates: un-keyed edits go back on top
        if self.warnings:
            import dataclasses
            text = "; ".join(dict.fromkeys(self.warnings))
            summary = dataclasses.replace(summary, report=f"{summary.report}. MuJoCo warned: {text}")
        return summary

    def _finish(self, obj) -> RunSummary:
        if self.scene_job is not None:
            while self.step(1000):
                pass
            return self.scene_job.finish(obj)
        while self.step(1000):
            pass
        self.timings["simulate"] = self.sim.wall_time
        t = time.perf_counter()
        run = pipeline.finish(self.sim)
        self.timings["measure"] = time.perf_counter() - t
        t = time.perf_counter()
        handoff = next_bake(self.scene, obj, self.rig, run, self.plan, self.settings)
        _, summary = bake_character(obj, self.rig, self.sim, run, self.settings, self.started,
                                    plan=self.plan, handoff=handoff)
        self.timings["bake"] = time.perf_counter() - t
        return summary


def run(scene, obj, frame_start: int, frame_end: int, settings: SimSettings,
        report=print, chunk: int = 100) -> tuple[SimulationJob, RunSummary]:
    """Simulate and bake synchronously, with progress lines.

    Returns:
        The finished job (its simulation, and a scene's per-step contact record in ``job.scene_job``)
        and the run's summary. Only the caller holds the job: the run's arrays go when it drops it.
    """
    job = SimulationJob(scene, obj, frame_start, frame_end, settings)
    last = -1
    while job.step(chunk):
        pct = int(job.progress * 100)
        if pct // 10 != last // 10:
            report(f"Stunt Double: simulating {pct}%")
            last = pct
    summary = job.finish(obj)
    report(summary.text())
    return job, summary


def simulate(scene, obj, frame_start: int, frame_end: int, settings: SimSettings,
             report=print, chunk: int = 100) -> RunSummary:
    """Synchronous run with progress lines, for background mode and the CLI; nothing of it is kept."""
    return run(scene, obj, frame_start, frame_end, settings, report, chunk)[1]


def export_mjcf(scene, obj, frame_start: int, frame_end: int, settings: SimSettings, filepath: str) -> str:
    """Write the humanoid (and its floor) the range would simulate, as MJCF."""
    job = SimulationJob(scene, obj, frame_start, frame_end, settings)
    sim = job.sim
    xml = (sim.h if hasattr(sim, "h") else sim.characters[0].h).to_xml()  # a scene: the whole world
    with open(filepath, "w", encoding="utf-8") as fh:
        fh.write(xml)
    return filepath


# What callers (operators, CLI, tests) reach through the job's module; one figure's parts live in figure.py.
__all__ = ["VERSION", "RunSummary", "SimulationJob", "StuntDoubleError", "character_channels", "export_mjcf",
           "impulse_events", "resolve_range", "run", "settings_from_props", "simulate", "strength_schedule"]
