"""Armature -> plain arrays: the skeleton and its evaluated (NLA-aware) motion."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim import segments, treadmill
from ..sim.anthropometry import HEAD_TOP
from ..sim.body_parts import recognise
from ..sim.errors import InvalidRange, InvalidReference, InvalidSkeleton
from ..sim.humanoid import figure_height
from ..sim.skeleton import Skeleton
from . import body_bones, control_rig, fast_sample, import_checks, scene_state


@dataclass
class RigSamples:
    """Everything the simulation and the bake need, with no bpy objects inside."""

    object_name: str
    bone_names: tuple[str, ...]        # every bone of the armature, parents first
    bone_parents: np.ndarray           # (nb,) index into bone_names, -1 at roots
    rest_local: np.ndarray             # (nb, 4, 4) bone.matrix_local (armature space)
    rotation_modes: tuple[str, ...]
    frames: np.ndarray                 # (F,) sampled scene frames
    fps: float
    object_matrices: np.ndarray        # (F, 4, 4) armature world matrix per frame
    pose_matrices: np.ndarray          # (F, nb, 4, 4) pose_bone.matrix (armature space)
    pose_euler: np.ndarray             # (F, nb, 3) evaluated rotation_euler, the branch a bake must match
    pose_quat: np.ndarray              # (F, nb, 4) evaluated rotation_quaternion
    sim_bones: np.ndarray              # (n,) indices of simulated bones, parents first
    skeleton: Skeleton                 # simulated bones, rest pose in world metres
    world_rot: np.ndarray              # (F, n, 3, 3) simulated bones' world frames
    world_heads: np.ndarray            # (F, n, 3)
    frame_start: int
    frame_end: int
    scale: float                       # uniform object scale
    sampler: str = "frame_set"          # how the motion was read: "fcurves" or "frame_set"
    controls: object = None             # control_rig.ControlMap when the bake goes onto a control rig's controls
    notes: tuple = ()                   # importer pitfalls noticed (import_checks), for the run summary
    treadmill: np.ndarray | None = None  # (3,) m/s: an in-place loop, simulated travelling (sim/treadmill.py)
    action_keys: tuple | None = None    # the active action's key extremes as sampled (fast_sample.PoseTrack)

    def in_place(self, frames: np.ndarray, heads: np.ndarray) -> np.ndarray:
        """Simulated heads (F, n, 3) at ``frames`` as the bake plays them: an in-place loop shifted back."""
        if self.treadmill is None:
            return heads
        return treadmill.shift(heads, frames, self.frame_start, self.fps, -self.treadmill)


def check_armature(obj) -> None:
    if obj is None:
        raise InvalidSkeleton("no active object: select the armature that carries the motion capture")
    if obj.type != 'ARMATURE':
        raise InvalidSkeleton(f"'{obj.name}' is a {obj.type.lower()}, not an armature: select the armature "
                              "that carries the motion capture")
    scale = np.array(obj.matrix_world.to_scale())
    if np.any(scale <= 0) or np.ptp(scale) > 1e-4 * np.max(np.abs(scale)):
        raise InvalidSkeleton(
            f"'{obj.name}' has non-uniform or negative scale {tuple(round(s, 4) for s in scale)}; a physics body "
            "cannot be stretched. Apply the scale (Ctrl+A > Scale) or make it uniform")


def animation_range(obj) -> tuple[float, float]:
    """Frames the armature's animation covers: its action and NLA strips."""
    ad = obj.animation_data
    spans = []
    if ad is not None:
        if ad.action is not None and _has_keys(ad.action):
            spans.append(tuple(ad.action.frame_range))
        for track in ad.nla_tracks:
            if track.mute:
                continue
            for strip in track.strips:
                if strip.action is not None and not strip.mute:
                    spans.append((strip.frame_start, strip.frame_end))
    if not spans:
        raise InvalidReference(f"'{obj.name}' has no animation: import or key a motion first "
                               "(an active action or NLA strips)")
    return min(s[0] for s in spans), max(s[1] for s in spans)


def _has_keys(action) -> bool:
    from .action_io import iter_fcurves
    return any(len(fc.keyframe_points) for fc in iter_fcurves(action))


def check_range(obj, frame_start: int, frame_end: int) -> None:
    if frame_end <= frame_start:
        raise InvalidRange(f"the range {frame_start}-{frame_end} is empty: the end frame must come after the start")
    lo, hi = animation_range(obj)
    if frame_start < np.floor(lo) or frame_end > np.ceil(hi):
        raise InvalidRange(f"the range {frame_start}-{frame_end} lies outside the animation of '{obj.name}', "
                           f"which covers frames {lo:g}-{hi:g}; pick a range inside it")


def _order(bones) -> tuple[list, list[int]]:
    """Bones parents-first, and each bone's parent index in that order."""
    ordered = []
    seen = set()
    for b in bones:
        chain = []  # up to the first bone already placed, then placed from the top down
        while b is not None and b.name not in seen:
            chain.append(b)
            b = b.parent
        for c in reversed(chain):
            seen.add(c.name)
            ordered.append(c)
    index = {b.name: i for i, b in enumerate(ordered)}
    return ordered, [index[b.parent.name] if b.parent is not None else -1 for b in ordered]


def sample_rig(scene, obj, frame_start: int, frame_end: int, method: str = "auto",
               in_place_loops: bool = False) -> RigSamples:
    """Validate and read the armature; the scene's current frame is left as it was.

    ``in_place_loops``: a loop whose feet cycle while the root stays put is handed to the simulation
    travelling at its walking speed (a moving floor, ``sim/treadmill.py``); ``RigSamples.in_place``
    shifts the result back.

    ``method``: "auto" reads the F-curves where they alone decide the pose and
    steps the scene otherwise, "fcurves" insists (``fast_sample.Ineligible``),
    "frame_set" always steps the scene.
    """
    check_armature(obj)
    check_range(obj, frame_start, frame_end)
    bones, parents = _order(obj.data.bones)
    names = tuple(b.name for b in bones)
    rest_local = np.array([np.array(b.matrix_local) for b in bones], dtype=np.float64)  # mathutils gives float32

    # Only the range itself: a frame beyond it may belong to another take (CMU's T-pose frame 1).
    frames = np.arange(int(frame_start), int(frame_end) + 1)
    track, sampler = None, "frame_set"
    if method != "frame_set":
        try:
            track, sampler = fast_sample.sample(scene, obj, bones, parents, rest_local, frames), "fcurves"
        except fast_sample.Ineligible:
            if method == "fcurves":
                raise
    if track is None:
        track = _sample_by_frame_set(scene, obj, names, frames)
    objm, pose = track.object_matrices, track.pose_matrices
    if not np.all(np.isfinite(pose)):
        raise InvalidReference(f"the animation of '{obj.name}' evaluates to non-finite bone matrices")

    scale = float(np.cbrt(abs(np.linalg.det(objm[0][:3, :3]))))
    kept, body_parents = body_bones.choose(obj, bones, parents, pose)
    keep = np.array(kept)
    rest_world = objm[0] @ rest_local[keep]
    world_rot, world_heads = _world_frames(objm, pose[:, keep], scale)
    sub_names = tuple(names[i] for i in kept)
    heads = rest_world[:, :3, 3]
    bone_tails = np.einsum("nij,nj->ni", rest_world, np.array([[0.0, bones[i].length, 0.0, 1.0] for i in kept]))[:, :3]
    # What each bone is and how tall the figure stands, once: the segment ends, the notes and the loop check
    # all ask (the captured first frame, before any treadmill shift).
    parts = recognise(sub_names, np.array(body_parents, dtype=int), world_heads[0])
    height = figure_height(world_heads) + HEAD_TOP
    skeleton = Skeleton(
        names=sub_names, parents=np.array(body_parents, dtype=int), heads=heads,
        tails=segments.segment_ends(heads, np.array(body_parents, dtype=int), bone_tails, parts, height),
        rest_rotations=rest_world[:, :3, :3] / scale,
    )
    samples = RigSamples(
        object_name=obj.name, bone_names=names, bone_parents=np.array(parents), rest_local=rest_local,
        rotation_modes=tuple(obj.pose.bones[n].rotation_mode for n in names), frames=frames.astype(float),
        fps=scene.render.fps / scene.render.fps_base, object_matrices=objm, pose_matrices=pose,
        pose_euler=track.pose_euler, pose_quat=track.pose_quat,
        sim_bones=keep, skeleton=skeleton, world_rot=world_rot,
        world_heads=world_heads, frame_start=int(frame_start), frame_end=int(frame_end), scale=scale,
        sampler=sampler, controls=control_rig.find(obj, sub_names), action_keys=track.action_keys,
    )
    try:
        _, animation_end = animation_range(obj)
    except (InvalidReference, AttributeError):  # no animation: the range check refuses elsewhere, in its words
        animation_end = None
    samples.notes = import_checks.notes(scene, obj, samples, animation_end, parts, height)
    if in_place_loops:
        belt = treadmill.belt_velocity(parts, world_heads, samples.fps)
        if belt is not None:
            samples.treadmill = belt
            samples.world_heads = treadmill.shift(world_heads, frames, frame_start, samples.fps, belt)
            samples.notes += ((f"the feet cycle while the root stays put (an in-place loop): simulated on a floor "
                               f"moving at {np.linalg.norm(belt):.2f} m/s under the figure, so its feet grip; the "
                               "result stays in place"),)
    return samples


def _world_frames(objm: np.ndarray, pose: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """World rotations without the object scale (F, n, 3, 3) and heads (F, n, 3) of armature-space ``pose``."""
    if np.all(objm == objm[0]):  # a still object: one matrix for every frame
        rot = objm[0, :3, :3]
        return (rot / scale) @ pose[..., :3, :3], pose[..., :3, 3] @ rot.T + objm[0, :3, 3]
    world = objm[:, None] @ pose
    return world[..., :3, :3] / scale, world[..., :3, 3].copy()


def _sample_by_frame_set(scene, obj, names: tuple[str, ...], frames: np.ndarray) -> fast_sample.PoseTrack:
    """Blender's own evaluation, one frame_set per frame (constraints, drivers, any NLA set-up)."""
    F, nb = len(frames), len(names)
    pose = np.empty((F, nb, 4, 4))
    objm = np.empty((F, 4, 4))
    eul = np.empty((F, nb, 3))
    qua = np.empty((F, nb, 4))
    count = len(obj.pose.bones)
    buf, buf3, buf4 = np.empty(count * 16), np.empty(count * 3), np.empty(count * 4)
    position = {pb.name: i for i, pb in enumerate(obj.pose.bones)}
    order = np.array([position[n] for n in names])
    with scene_state.frames_stepped(scene):
        for i, f in enumerate(frames):
            scene.frame_set(int(f))
            objm[i] = np.array(obj.matrix_world)
            obj.pose.bones.foreach_get("matrix", buf)
            pose[i] = buf.reshape(-1, 4, 4).transpose(0, 2, 1)[order]
            obj.pose.bones.foreach_get("rotation_euler", buf3)
            eul[i] = buf3.reshape(-1, 3)[order]
            obj.pose.bones.foreach_get("rotation_quaternion", buf4)
            qua[i] = buf4.reshape(-1, 4)[order]
    return fast_sample.PoseTrack(object_matrices=objm, pose_matrices=pose, pose_euler=eul, pose_quat=qua)
