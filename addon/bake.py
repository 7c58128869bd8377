"""Simulated bone frames -> a new action on a "Stunt Double" NLA track.

The original action is never edited. If it was the active action it moves,
untouched, onto an NLA strip below, because Blender evaluates the active
action above every track and would hide the bake.
"""
from __future__ import annotations

import numpy as np

from . import action_io
from .rig import RigSamples
from .rotations import (EULER_ORDERS, euler_compatible, matrix_to_euler, matrix_to_quat, quat_compatible,
                        quat_to_axis_angle)

TRACK_NAME = "Stunt Double"
CAPTURE_TRACK_NAME = "Stunt Double Capture"


def pose_matrices(rig: RigSamples, frames: np.ndarray, sim_heads: np.ndarray, sim_rot: np.ndarray) -> np.ndarray:
    """Armature-space pose matrices of every bone with the simulated bones replaced, (F, nb, 4, 4)."""
    idx = np.searchsorted(rig.frames, frames)
    if np.any(rig.frames[np.minimum(idx, len(rig.frames) - 1)] != frames):
        raise ValueError("bake frames must be sampled frames")
    objm = rig.object_matrices[idx]
    orig = rig.pose_matrices[idx]
    world = np.zeros(sim_rot.shape[:2] + (4, 4))
    world[..., :3, :3] = sim_rot * rig.scale
    world[..., :3, 3] = sim_heads
    world[..., 3, 3] = 1.0
    sim_arm = np.einsum("fij,fnjk->fnik", np.linalg.inv(objm), world)

    new = orig.copy()
    slot = {int(b): n for n, b in enumerate(rig.sim_bones)}
    for b, p in enumerate(rig.bone_parents):
        if b in slot:
            new[:, b] = sim_arm[:, slot[b]]
        elif p >= 0 and p != b:
            # A bone we do not simulate keeps its own local motion and follows its parent.
            rest_rel = np.linalg.inv(rig.rest_local[p]) @ rig.rest_local[b]
            basis = np.linalg.inv(rest_rel) @ np.linalg.inv(orig[:, p]) @ orig[:, b]
            new[:, b] = new[:, p] @ rest_rel @ basis
    return new


def basis_matrices(rig: RigSamples, pose: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """pose_bone.matrix_basis of ``bones`` from armature-space pose matrices."""
    out = np.empty((pose.shape[0], len(bones), 4, 4))
    for n, b in enumerate(bones):
        p = rig.bone_parents[b]
        if p < 0:
            out[:, n] = np.linalg.inv(rig.rest_local[b]) @ pose[:, b]
        else:
            rest_rel = np.linalg.inv(rig.rest_local[p]) @ rig.rest_local[b]
            out[:, n] = np.linalg.inv(rest_rel) @ np.linalg.inv(pose[:, p]) @ pose[:, b]
    return out


def channels_for(rig: RigSamples, frames: np.ndarray, basis: np.ndarray) -> list[action_io.Channel]:
    """F-curve channels in each bone's own rotation mode; location on the simulated root only."""
    idx = np.searchsorted(rig.frames, frames)
    # The original channels' own branch (Euler wraps, quaternion sign), so both blend smoothly.
    original = basis_matrices(rig, rig.pose_matrices[idx], rig.sim_bones)[..., :3, :3]
    channels: list[action_io.Channel] = []
    for n, b in enumerate(rig.sim_bones):
        name = rig.bone_names[b]
        path = f'pose.bones["{_escape(name)}"]'
        rot = basis[:, n, :3, :3]
        rot = rot / np.linalg.norm(rot, axis=1, keepdims=True)  # drop any bone scale
        mode = rig.rotation_modes[b]
        if mode in EULER_ORDERS:
            ref = _continuous_euler(matrix_to_euler(original[:, n], mode), rig.start_euler[b], mode)
            values = euler_compatible(matrix_to_euler(rot, mode), ref, mode)
            channels += [action_io.Channel(f"{path}.rotation_euler", i, name, values[:, i]) for i in range(3)]
        elif mode == "AXIS_ANGLE":
            values = quat_to_axis_angle(matrix_to_quat(rot))
            channels += [action_io.Channel(f"{path}.rotation_axis_angle", i, name, values[:, i]) for i in range(4)]
        else:
            ref = _continuous_quat(matrix_to_quat(original[:, n]), rig.start_quat[b])
            values = quat_compatible(matrix_to_quat(rot), ref)
            channels += [action_io.Channel(f"{path}.rotation_quaternion", i, name, values[:, i]) for i in range(4)]
        if n == 0:
            loc = basis[:, n, :3, 3]
            channels += [action_io.Channel(f"{path}.location", i, name, loc[:, i]) for i in range(3)]
    return channels


def _continuous_euler(e: np.ndarray, start: np.ndarray, order: str) -> np.ndarray:
    """Frame-to-frame compatible Euler track beginning on the branch of ``start``."""
    out = np.empty_like(e)
    prev = start
    for f in range(len(e)):
        prev = out[f] = euler_compatible(e[f], prev, order)
    return out


def _continuous_quat(q: np.ndarray, start: np.ndarray) -> np.ndarray:
    out = np.empty_like(q)
    prev = start
    for f in range(len(q)):
        prev = out[f] = quat_compatible(q[f], prev)
    return out


def _escape(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


def find_track(obj, name: str = TRACK_NAME):
    ad = obj.animation_data
    if ad is None:
        return None
    return next((t for t in ad.nla_tracks if t.name == name), None)


def remove_result(obj) -> bool:
    """Delete the baked track and its action; True if there was one."""
    track = find_track(obj)
    if track is None:
        return False
    actions = [s.action for s in track.strips if s.action is not None]
    obj.animation_data.nla_tracks.remove(track)
    import bpy
    for action in actions:
        if action.users == 0 and action.get("stunt_double"):
            bpy.data.actions.remove(action)
    return True


def write_bake(obj, rig: RigSamples, frames: np.ndarray, channels: list[action_io.Channel],
               blend_in: float, blend_out: float, metadata: dict):
    """Replace any previous result with a new action on the "Stunt Double" track."""
    remove_result(obj)
    action = action_io.new_baked_action(obj, f"{obj.name}_StuntDouble", frames, channels)
    action["stunt_double"] = metadata
    ad = obj.animation_data or obj.animation_data_create()
    capture = find_track(obj, CAPTURE_TRACK_NAME)
    if ad.action is not None:
        capture = action_io.push_active_action_down(obj, CAPTURE_TRACK_NAME)
        obj.stunt_double.moved_action = True
    track = ad.nla_tracks.new(prev=capture) if capture is not None else ad.nla_tracks.new()
    track.name = TRACK_NAME
    strip = action_io.add_strip(track, action, obj, int(frames[0]), "Stunt Double")
    strip.extrapolation = "NOTHING"
    strip.blend_type = "REPLACE"
    strip.use_auto_blend = False
    span = float(frames[-1] - frames[0])
    strip.blend_in = min(float(blend_in), span)
    strip.blend_out = min(float(blend_out), span - strip.blend_in)
    return action, track, strip


def clear(obj) -> bool:
    """Remove the bake and, if the bake moved it, put the original action back as active."""
    removed = remove_result(obj)
    capture = find_track(obj, CAPTURE_TRACK_NAME)
    if capture is not None and obj.stunt_double.moved_action and len(capture.strips) == 1:
        action_io.restore_active_action(obj, capture)
        obj.stunt_double.moved_action = False
        removed = True
    return removed
