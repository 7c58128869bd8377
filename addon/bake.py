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


def affine_inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of affine 4x4 matrices (..., 4, 4) by the 3x3 adjugate: batched LAPACK is far slower here."""
    m = a[..., :3, :3]
    c0 = np.cross(m[..., 1, :], m[..., 2, :])
    c1 = np.cross(m[..., 2, :], m[..., 0, :])
    c2 = np.cross(m[..., 0, :], m[..., 1, :])
    det = np.einsum("...i,...i->...", m[..., 0, :], c0)
    inv3 = np.stack([c0, c1, c2], axis=-1) / det[..., None, None]
    out = np.zeros_like(a)
    out[..., :3, :3] = inv3
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", inv3, a[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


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
    sim_arm = np.einsum("fij,fnjk->fnik", affine_inverse(objm), world)

    new = orig.copy()
    slot = {int(b): n for n, b in enumerate(rig.sim_bones)}
    for b, p in enumerate(rig.bone_parents):
        if b in slot:
            new[:, b] = sim_arm[:, slot[b]]
        elif p >= 0 and p != b:
            # A bone we do not simulate keeps its own local motion and follows its parent.
            rest_rel = affine_inverse(rig.rest_local[p]) @ rig.rest_local[b]
            basis = affine_inverse(rest_rel) @ affine_inverse(orig[:, p]) @ orig[:, b]
            new[:, b] = new[:, p] @ rest_rel @ basis
    return new


def basis_matrices(rig: RigSamples, pose: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """pose_bone.matrix_basis of ``bones`` from armature-space pose matrices."""
    out = np.empty((pose.shape[0], len(bones), 4, 4))
    for n, b in enumerate(bones):
        p = rig.bone_parents[b]
        if p < 0:
            out[:, n] = affine_inverse(rig.rest_local[b]) @ pose[:, b]
        else:
            rest_rel = affine_inverse(rig.rest_local[p]) @ rig.rest_local[b]
            out[:, n] = affine_inverse(rest_rel) @ affine_inverse(pose[:, p]) @ pose[:, b]
    return out


def channels_for(rig: RigSamples, frames: np.ndarray, basis: np.ndarray) -> list[action_io.Channel]:
    """F-curve channels in each bone's own rotation mode; location on the simulated root only."""
    idx = np.searchsorted(rig.frames, frames)
    channels: list[action_io.Channel] = []
    for n, b in enumerate(rig.sim_bones):
        name = rig.bone_names[b]
        path = f'pose.bones["{escape(name)}"]'
        rot = basis[:, n, :3, :3]
        rot = rot / np.linalg.norm(rot, axis=1, keepdims=True)  # drop any bone scale
        mode = rig.rotation_modes[b]
        if mode in EULER_ORDERS:
            # The original channels' own branch (Euler wraps, quaternion sign), so both blend smoothly.
            values = euler_compatible(matrix_to_euler(rot, mode), rig.pose_euler[idx, b], mode)
            channels += [action_io.Channel(f"{path}.rotation_euler", i, name, values[:, i]) for i in range(3)]
        elif mode == "AXIS_ANGLE":
            values = quat_to_axis_angle(matrix_to_quat(rot))
            channels += [action_io.Channel(f"{path}.rotation_axis_angle", i, name, values[:, i]) for i in range(4)]
        else:
            values = quat_compatible(matrix_to_quat(rot), rig.pose_quat[idx, b])
            channels += [action_io.Channel(f"{path}.rotation_quaternion", i, name, values[:, i]) for i in range(4)]
        if n == 0:
            loc = basis[:, n, :3, 3]
            channels += [action_io.Channel(f"{path}.location", i, name, loc[:, i]) for i in range(3)]
    return channels


def escape(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


def find_track(obj, name: str = TRACK_NAME):
    ad = obj.animation_data
    if ad is None:
        return None
    return next((t for t in ad.nla_tracks if t.name == name), None)


def remove_track(obj, name: str) -> bool:
    """Delete one of our tracks and the actions we made for it; True if there was one."""
    track = find_track(obj, name)
    if track is None:
        return False
    actions = [s.action for s in track.strips if s.action is not None]
    obj.animation_data.nla_tracks.remove(track)
    import bpy
    for action in actions:
        if action.users == 0 and action.get("stunt_double"):
            bpy.data.actions.remove(action)
    return True


def remove_result(obj) -> bool:
    """Delete the baked track and its action, and a next motion placed after it; True if there was one."""
    from .next_motion import TRACK_NAME as NEXT_TRACK_NAME
    handed_off = remove_track(obj, NEXT_TRACK_NAME)
    return remove_track(obj, TRACK_NAME) or handed_off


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
    strip.blend_in, strip.blend_out = strip_blends(frames, blend_in, blend_out)
    return action, track, strip


def strip_blends(frames: np.ndarray, blend_in: float, blend_out: float) -> tuple[float, float]:
    """The result strip's blend-in and blend-out, fitted into its length."""
    span = float(frames[-1] - frames[0])
    bi = min(float(blend_in), span)
    return bi, min(float(blend_out), span - bi)


def clear(obj) -> bool:
    """Remove the bake and, if the bake moved it, put the original action back as active."""
    removed = remove_result(obj)
    capture = find_track(obj, CAPTURE_TRACK_NAME)
    if capture is not None and obj.stunt_double.moved_action and len(capture.strips) == 1:
        action_io.restore_active_action(obj, capture)
        obj.stunt_double.moved_action = False
        removed = True
    return removed
