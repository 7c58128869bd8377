"""Simulated bone frames -> a new action on a "Stunt Double" NLA track.

The original action is never edited. If it was the active action it moves,
untouched, onto an NLA strip below, because Blender evaluates the active
action above every track and would hide the bake.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..sim import quat
from . import action_io, bake_record, control_rig, tracks
from .blendmath.pose import affine_inverse
from .rig import RigSamples
from .blendmath.rotations import (EULER_ORDERS, euler_compatible, matrix_to_euler, matrix_to_quat, quat_compatible,
                        quat_to_axis_angle)

TRACK_NAME = "Stunt Double"
CAPTURE_TRACK_NAME = "Stunt Double Capture"


def _frame_index(rig: RigSamples, frames: np.ndarray):
    """Rows of ``rig``'s per-frame arrays for ``frames``: a slice when they are all of them."""
    if len(frames) == len(rig.frames) and np.array_equal(frames, rig.frames):
        return slice(None)
    # Frames past the range (a released figure settling) read the armature as it is at the range's end.
    last = rig.frames[-1]
    within = np.minimum(frames, last)
    idx = np.searchsorted(rig.frames, within)
    if np.any(rig.frames[np.minimum(idx, len(rig.frames) - 1)] != within):
        raise ValueError("bake frames must be sampled frames")
    return idx


def simulated_basis(rig: RigSamples, frames: np.ndarray, sim_heads: np.ndarray,
                    sim_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """matrix_basis rotations, any bone scale dropped, (n, F, 3, 3) bones-major, of the simulated bones and
    the simulated root's location (F, 3).

    basis = inv(inv(parent rest) @ rest) @ inv(parent pose) @ pose. Between two simulated bones the
    object matrix cancels and the parent's world rotation inverts by transposing; only bones under an
    unsimulated parent (the root, bones below a non-deform bone) need full matrices.
    """
    idx = _frame_index(rig, frames)
    sim = np.asarray(rig.sim_bones)
    slot = {int(b): n for n, b in enumerate(sim)}
    parents = rig.bone_parents[sim]
    rest_parent = np.where((parents < 0)[:, None, None], np.eye(4), rig.rest_local[np.maximum(parents, 0)])
    rest_to_parent = affine_inverse(rig.rest_local[sim]) @ rest_parent  # (n, 4, 4), constant
    # Rest offsets are rotations up to float32 noise; made exact, products with them need no normalising
    # (through a unit quaternion: no LAPACK, whose first call in a process costs a fifth of a second).
    rest_turn = quat.to_matrix(quat.from_matrix(rest_to_parent[:, :3, :3] / np.linalg.norm(
        rest_to_parent[:, :3, :3], axis=-2, keepdims=True)))
    F = len(sim_rot)
    rot = np.empty((len(sim), F, 3, 3))
    root_loc = np.zeros((F, 3))
    unsimulated_pose = _unsimulated_pose(rig, idx, sim_heads, sim_rot)
    for n, p in enumerate(parents):
        if p in slot:
            # (R_parent @ Q^T)^T @ R = Q @ R_parent^T @ R; the constant product runs over all frames' rows at once
            turned = (sim_rot[:, slot[int(p)]].reshape(-1, 3) @ rest_turn[n].T).reshape(F, 3, 3)
            np.matmul(np.swapaxes(turned, -1, -2), sim_rot[:, n], out=rot[n])
            continue
        pose = affine_inverse(rig.object_matrices[idx]) @ _world(rig, sim_heads[:, n], sim_rot[:, n])
        parent = unsimulated_pose(int(p)) if p >= 0 else np.eye(4)
        basis = rest_to_parent[n] @ affine_inverse(parent) @ pose
        rot[n] = basis[:, :3, :3] / np.sqrt(np.einsum("fij,fij->fj", basis[:, :3, :3], basis[:, :3, :3]))[:, None]
        if n == 0:
            root_loc = basis[:, :3, 3]
    return rot, root_loc


def _world(rig: RigSamples, heads: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """World matrices (F, 4, 4) of one simulated bone."""
    world = np.zeros(rot.shape[:-2] + (4, 4))
    world[..., :3, :3] = rot * rig.scale
    world[..., :3, 3] = heads
    world[..., 3, 3] = 1.0
    return world


def _unsimulated_pose(rig: RigSamples, idx, sim_heads: np.ndarray, sim_rot: np.ndarray):
    """Armature-space pose of an unsimulated bone after the bake: it keeps its own local motion and follows
    its parent, so below a simulated bone it moves with it."""
    slot = {int(b): n for n, b in enumerate(rig.sim_bones)}
    memo: dict[int, np.ndarray] = {}

    def follows_parent(b: int) -> bool:
        p = int(rig.bone_parents[b])
        return b not in slot and p >= 0 and _below_simulated(rig, p, slot)

    def pose(b: int) -> np.ndarray:
        # Up the chain to the first bone known or not following its parent, then down it: no recursion, so
        # the closure holds no reference to itself and the run's arrays go with it.
        chain = [b]
        while chain[-1] not in memo and follows_parent(chain[-1]):
            chain.append(int(rig.bone_parents[chain[-1]]))
        for c in reversed(chain):
            if c in memo:
                continue
            orig = rig.pose_matrices[idx, c]
            p = int(rig.bone_parents[c])
            if c in slot:
                world = _world(rig, sim_heads[:, slot[c]], sim_rot[:, slot[c]])
                memo[c] = affine_inverse(rig.object_matrices[idx]) @ world
            elif not follows_parent(c):
                memo[c] = orig
            else:
                memo[c] = memo[p] @ affine_inverse(rig.pose_matrices[idx, p]) @ orig
        return memo[b]
    return pose


def _below_simulated(rig: RigSamples, b: int, slot: dict) -> bool:
    while b >= 0:
        if b in slot:
            return True
        b = int(rig.bone_parents[b])
    return False


BLOCK = 4  # bones per vectorised step: their frames' matrices still fit in cache


def channels_for(rig: RigSamples, frames: np.ndarray, rot: np.ndarray, root_loc: np.ndarray
                 ) -> list[action_io.Channel]:
    """F-curve channels in each bone's own rotation mode from ``simulated_basis``; location on the root only."""
    idx = _frame_index(rig, frames)
    euler_ref, quat_ref = rig.pose_euler[idx], rig.pose_quat[idx]
    modes = [rig.rotation_modes[b] for b in rig.sim_bones]
    values: list = [None] * len(modes)
    n = 0
    while n < len(modes):
        end = n + 1
        while end < min(n + BLOCK, len(modes)) and modes[end] == modes[n]:
            end += 1
        bones, mode = rig.sim_bones[n:end], modes[n]
        r = rot[n:end]
        if mode in EULER_ORDERS:
            # The original channels' own branch (Euler wraps, quaternion sign), so both blend smoothly.
            v = euler_compatible(matrix_to_euler(r, mode), np.swapaxes(euler_ref[:, bones], 0, 1), mode)
        elif mode == "AXIS_ANGLE":
            v = quat_to_axis_angle(matrix_to_quat(r))
        else:
            v = quat_compatible(matrix_to_quat(r), np.swapaxes(quat_ref[:, bones], 0, 1))
        values[n:end] = list(v)
        n = end
    prop = {"AXIS_ANGLE": "rotation_axis_angle", "QUATERNION": "rotation_quaternion"}
    channels: list[action_io.Channel] = []
    for n, b in enumerate(rig.sim_bones):
        name = rig.bone_names[b]
        path = f'pose.bones["{escape(name)}"].{prop.get(modes[n], "rotation_euler")}'
        channels += [action_io.Channel(path, i, name, values[n][:, i]) for i in range(values[n].shape[1])]
        if n == 0:
            path = f'pose.bones["{escape(name)}"].location'
            channels += [action_io.Channel(path, i, name, root_loc[:, i]) for i in range(3)]
    return channels


def escape(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


_ROLES = {TRACK_NAME: "result", CAPTURE_TRACK_NAME: "capture", "Stunt Double Next": "next",
          "Stunt Double Held": "held"}


def find_track(obj, name: str = TRACK_NAME):
    """The track holding the bake's own strip for that role (found by identity, see ``tracks``)."""
    return tracks.find_track(obj, _ROLES[name])


def result_strip(obj):
    """The bake's result strip on ``obj``, or None."""
    return tracks.find_strip(obj, "result")


def remove_result(obj, notes: list | None = None) -> bool:
    """Delete the baked strip and its action, and a next motion placed after it; True if there was one."""
    return tracks.remove_result(obj, notes)


def keyed_only(obj, channels: list[action_io.Channel]) -> list[action_io.Channel]:
    """The channels whose data path the user's animation keys: a bone (or a rotation mode) the capture leaves
    alone is never keyed by the bake, so after Clear it is where it was (and the next run reads the same
    capture)."""
    paths = tracks.keyed_paths(obj)
    own = f'["{ROOT_FORCE_PROPERTY}"]'  # the bake's own record of the root force, not a pose channel
    return [ch for ch in channels if ch.data_path in paths or ch.data_path == own]


def install_result(obj, action, start: float, notes: list | None = None, action_keys: tuple | None = None):
    """Put ``action`` on a new "Stunt Double" track above the capture (pushing the active action down;
    ``action_keys``: its key extremes as sampled, ``RigSamples.action_keys``)."""
    ad = obj.animation_data or obj.animation_data_create()
    capture = tracks.push_capture(obj, action_keys)
    track = tracks.new_track_above(obj, capture, TRACK_NAME)
    strip = action_io.add_strip(track, action, obj, int(start), "Stunt Double")
    return ad, track, strip


ROOT_FORCE_PROPERTY = "stunt_double_root_force"  # keyed on the bake: 1 while the root actuator holds, 0 released


def write_bake(obj, rig: RigSamples, frames: np.ndarray, channels: list[action_io.Channel],
               blend_in: float, blend_out: float, metadata: dict, notes: list | None = None,
               held: bool = False):
    """Replace any previous result with a new action on the "Stunt Double" track, keying ``channels``
    as given (the caller picks them: ``keyed_only``, or a control rig's own)."""
    remove_result(obj, notes)
    action = action_io.new_baked_action(obj, f"{obj.name}_StuntDouble", frames, channels)
    bake_record.write(action, metadata)
    _, track, strip = install_result(obj, action, frames[0], notes, rig.action_keys)
    strip.blend_type = "REPLACE"
    strip.use_auto_blend = False
    if held:
        # The figure was not re-acquired (lying, blocked, off a ledge): it stays where physics left it,
        # with no blend back through the world and no snap onto the capture after the range.
        strip.extrapolation = "HOLD_FORWARD"
        strip.blend_in, strip.blend_out = strip_blends(frames, blend_in, 0.0)
    else:
        strip.extrapolation = "NOTHING"
        strip.blend_in, strip.blend_out = strip_blends(frames, blend_in, blend_out)
    tracks.claim(obj, "result", action, strip,
                 fingerprint=action_io.written_edit_fingerprint(action, frames, channels))
    return action, track, strip


def strip_blends(frames: np.ndarray, blend_in: float, blend_out: float) -> tuple[float, float]:
    """The result strip's blend-in and blend-out, fitted into its length."""
    span = float(frames[-1] - frames[0])
    bi = min(float(blend_in), span)
    return bi, min(float(blend_out), span - bi)


def clear(obj, notes: list | None = None) -> bool:
    """Remove the bake and, if the bake moved it, put the original action back as active."""
    rest = tracks.recorded_rest(obj)
    removed = remove_result(obj, notes)
    if removed:
        tracks.put_back_rest(obj, rest)
        if ROOT_FORCE_PROPERTY in obj:
            del obj[ROOT_FORCE_PROPERTY]
    if tracks.entry(obj, "capture") is not None or (obj.get(tracks.RECORD) is None and obj.stunt_double.moved_action):
        removed = tracks.restore_capture(obj, notes) or removed
    return removed


def control_channels(scene, obj, samples: RigSamples, controls, frames: np.ndarray, heads: np.ndarray,
                     rots: np.ndarray) -> list[action_io.Channel]:
    """F-curve channels keying a control rig's controls (and its FK switches) to the simulated deform pose.

    Args:
        scene: the scene the rig plays in.
        obj: the armature.
        samples: its capture.
        controls: the control_rig.ControlMap found for it.
        frames: the bake's frames.
        heads: (F, n, 3) simulated bone heads.
        rots: (F, n, 3, 3) simulated bone frames.
    Returns:
        The channels, in each control's own rotation mode.
    """
    bones, rot, loc = control_rig.control_basis(scene, obj, samples, controls, frames, heads, rots)
    out = channels_for(replace(samples, sim_bones=bones), frames, rot, loc)
    for b, p, value in controls.switches:
        out.append(action_io.Channel(f'pose.bones["{escape(b)}"]["{p}"]', 0, b, np.full(len(frames), value)))
    return out
