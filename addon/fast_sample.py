"""An armature's motion read straight from its F-curves, without stepping the scene frame by frame.

Only where keyframes on pose-bone transforms are all that moves the pose:
no constraints, drivers, F-curve or strip modifiers, parent, animated object
transform, time remapping or non-default bone inheritance, and the animation
is either the active action alone or one plain NLA strip (the capture pushed
down after a bake). Anything else raises ``Ineligible`` and the caller steps
the scene instead (``rig.sample_rig``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from . import action_io
from .blendmath import fcurve
from .blendmath.pose import PoseChannels, pose_matrices

CHANNEL_SIZES = {"location": 3, "rotation_euler": 3, "rotation_quaternion": 4, "rotation_axis_angle": 4, "scale": 3}
_POSE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(' + "|".join(CHANNEL_SIZES) + r')$')
# Our own animated settings live on the object but never move the pose.
IGNORED_PATH_PREFIX = "stunt_double."
_INTERPOLATION_CODES = {"CONSTANT": fcurve.CONSTANT, "LINEAR": fcurve.LINEAR, "BEZIER": fcurve.BEZIER}


class Ineligible(Exception):
    """Why the F-curves alone would not give what Blender shows."""


@dataclass
class PoseTrack:
    object_matrices: np.ndarray  # (F, 4, 4)
    pose_matrices: np.ndarray    # (F, nb, 4, 4) armature space (may be a bones-major view)
    pose_euler: np.ndarray       # (F, nb, 3)
    pose_quat: np.ndarray        # (F, nb, 4)
    # (name, earliest key, latest key) of the active action over the F-curves it plays (action_io.key_extremes),
    # from the keys read here; None when an NLA strip plays the capture
    action_keys: tuple | None = None


@dataclass
class _Curves:
    """The F-curves that decide the pose, their keys in one buffer (curve c owns rows starts[c]:+counts[c])."""

    keys: list                       # each curve's keyframe_points, to read more where needed
    bone: np.ndarray                 # (C,) bone index
    channel: list[str]               # CHANNEL_SIZES key per curve
    index: np.ndarray                # (C,) array index
    linear_extrapolation: np.ndarray  # (C,) bool
    co: np.ndarray                   # (N, 2) float32 key frames and values
    starts: np.ndarray               # (C,)
    counts: np.ndarray               # (C,)


def sample(scene, obj, bones, parents, rest_local: np.ndarray, frames: np.ndarray) -> PoseTrack:
    """Pose of ``bones`` (parents first) at integer scene ``frames``; raises ``Ineligible``."""
    _check_object(scene, obj)
    pose_bones = [obj.pose.bones[b.name] for b in bones]
    _check_bones(bones, pose_bones)
    fcurves, times = _evaluated_source(obj, frames.astype(np.float64))
    index = {b.name: i for i, b in enumerate(bones)}
    unread: list = []
    curves = _read_keys(fcurves, index, unread)
    action = obj.animation_data.action
    action_keys = None
    if action is not None:  # the bake pushes it down onto a strip fitted to these keys
        x = curves.co[:, 0] if curves is not None else np.zeros(0, dtype=np.float32)
        lo, hi = (float(x.min()), float(x.max())) if len(x) else (np.inf, -np.inf)
        action_keys = (action.name_full, *action_io.key_extremes(unread, lo, hi))
    channels = _static_channels(obj, [b.name for b in bones], len(frames))
    _apply_curves(channels, curves, times)
    pose = pose_matrices(rest_local, parents, tuple(pb.rotation_mode for pb in pose_bones),
                                   [b.use_connect for b in bones], channels)
    objm = np.repeat(np.array(obj.matrix_basis, dtype=np.float64)[None], len(frames), axis=0)
    return PoseTrack(object_matrices=objm, pose_matrices=pose.transpose(1, 0, 2, 3),  # a view: no copy
                     pose_euler=np.ascontiguousarray(channels.euler.transpose(1, 0, 2)),
                     pose_quat=np.ascontiguousarray(channels.quaternion.transpose(1, 0, 2)), action_keys=action_keys)


def _check_object(scene, obj) -> None:
    if obj.mode == 'EDIT':
        raise Ineligible("the armature is in Edit Mode")
    if obj.pose is None:
        raise Ineligible("the armature has not been evaluated yet")
    if obj.parent is not None:
        raise Ineligible("the armature has a parent")
    if len(obj.constraints):
        raise Ineligible("the armature object has constraints")
    if getattr(obj, "rigid_body", None) is not None:
        raise Ineligible("the armature is a rigid body")
    if obj.data.pose_position != 'POSE':
        raise Ineligible("the armature shows its rest position")
    if scene.render.frame_map_old != scene.render.frame_map_new:
        raise Ineligible("the scene remaps time")
    ad = obj.animation_data
    if ad is None:
        raise Ineligible("the armature has no animation")
    if len(ad.drivers):
        raise Ineligible("the armature object has drivers")
    if ad.use_tweak_mode:
        raise Ineligible("the NLA is in tweak mode")
    data_ad = obj.data.animation_data
    if data_ad is not None and (data_ad.action is not None or len(data_ad.drivers) or len(data_ad.nla_tracks)):
        raise Ineligible("the armature data is animated")


def _check_bones(bones, pose_bones) -> None:
    for bone, pb in zip(bones, pose_bones):
        if len(pb.constraints):
            raise Ineligible(f"bone '{bone.name}' has constraints")
        if (not bone.use_inherit_rotation or bone.inherit_scale != 'FULL' or not bone.use_local_location
                or bone.use_relative_parent):
            raise Ineligible(f"bone '{bone.name}' does not inherit its parent's full transform")


def _evaluated_source(obj, frames: np.ndarray) -> tuple[list, np.ndarray]:
    """(F-curves Blender plays, their action times at ``frames``) for the one action that decides the pose."""
    ad = obj.animation_data
    tracks = list(ad.nla_tracks) if ad.use_nla else []
    if any(t.is_solo for t in tracks):
        raise Ineligible("an NLA track is solo")
    strips = [s for t in tracks if not t.mute for s in t.strips if not s.mute]
    if ad.action is not None:
        if strips:
            raise Ineligible("the active action plays over NLA strips")
        if ad.action_blend_type != 'REPLACE' or ad.action_influence != 1.0:
            raise Ineligible("the active action blends")
        lo, hi = ad.action.frame_range
        if tracks and (frames[0] < lo or frames[-1] > hi):
            raise Ineligible("the range leaves the active action's frames while the NLA evaluates it")
        fcurves = action_io.evaluated_fcurves(ad.action, getattr(ad, "action_slot", None))
        times = frames
    elif len(strips) == 1:
        strip = strips[0]
        _check_strip(strip, frames)
        fcurves = action_io.evaluated_fcurves(strip.action, getattr(strip, "action_slot", None))
        times = strip.action_frame_start + (frames - strip.frame_start)
    else:
        raise Ineligible(f"{len(strips)} NLA strips play")
    if fcurves is None:
        raise Ineligible("the action has layers, blends them or has no slot for the armature")
    return fcurves, times


def _check_strip(strip, frames: np.ndarray) -> None:
    """A strip that plays its action 1:1 at full influence over the whole range."""
    if strip.type != 'CLIP' or strip.action is None:
        raise Ineligible("the NLA strip is not a plain action clip")
    if abs(strip.scale - 1.0) > 1e-6 or abs(strip.repeat - 1.0) > 1e-6 or strip.use_reverse:
        raise Ineligible("the NLA strip remaps time")
    if strip.use_animated_time or strip.use_animated_influence or len(strip.modifiers):
        raise Ineligible("the NLA strip is animated or modified")
    if strip.blend_type != 'REPLACE' or strip.blend_in > 0.0 or strip.blend_out > 0.0:
        raise Ineligible("the NLA strip blends")
    if frames[0] < strip.frame_start or frames[-1] > strip.frame_end:
        raise Ineligible("the range leaves the NLA strip")


def _interpolation_codes(keys, raw: np.ndarray) -> np.ndarray:
    """Blender's interpolation enum values -> fcurve codes, -1 for easing modes."""
    items = keys[0].bl_rna.properties["interpolation"].enum_items
    lookup = np.full(max(item.value for item in items) + 1, -1, dtype=np.int32)
    for item in items:
        lookup[item.value] = _INTERPOLATION_CODES.get(item.identifier, -1)
    return lookup[raw]


def _read_keys(fcurves, index: dict[str, int], unread: list) -> _Curves | None:
    """Key frames and values of the curves Blender plays on pose-bone channels (interpolation only on demand);
    the F-curves whose keys are not read go on ``unread``."""
    picked = []
    for fc in fcurves:
        if fc.mute or not fc.is_valid or (fc.group is not None and fc.group.mute):
            unread.append(fc)
            continue  # Blender skips these too
        path = fc.data_path
        if path.startswith(IGNORED_PATH_PREFIX):
            unread.append(fc)
            continue
        match = _POSE_PATH.match(path)
        if match is None:
            raise Ineligible(f"an F-curve animates '{path}'")
        if len(fc.modifiers) or len(fc.sampled_points):
            raise Ineligible(f"the F-curve of '{path}' has modifiers or baked samples")
        keys = fc.keyframe_points
        bone = index.get(re.sub(r"\\(.)", r"\1", match.group(1)))
        channel = match.group(2)
        if len(keys) == 0 or bone is None or not 0 <= fc.array_index < CHANNEL_SIZES[channel]:
            unread.append(fc)
            continue  # evaluates to nothing: no keys, or a path Blender cannot resolve
        picked.append((fc, keys, bone, channel))
    if not picked:
        return None
    counts = np.array([len(keys) for _, keys, _, _ in picked])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    co = np.empty(2 * counts.sum(), dtype=np.float32)  # one buffer: the numpy work then runs once, not per curve
    for (_, keys, _, _), a, n in zip(picked, starts, counts):
        keys.foreach_get("co", co[2 * a:2 * (a + n)])
    return _Curves(keys=[p[1] for p in picked], bone=np.array([p[2] for p in picked]), channel=[p[3] for p in picked],
                   index=np.array([p[0].array_index for p in picked]),
                   linear_extrapolation=np.array([p[0].extrapolation == 'LINEAR' for p in picked]),
                   co=co.reshape(-1, 2), starts=starts, counts=counts)


def _static_channels(obj, names: list[str], n_frames: int) -> PoseChannels:
    """Every bone's current channel values (what an unanimated channel keeps), (nb, F, size)."""
    pbs = obj.pose.bones
    order = {pb.name: i for i, pb in enumerate(pbs)}
    take = np.array([order[n] for n in names])
    values = {}
    for channel, size in CHANNEL_SIZES.items():
        buf = np.empty(len(pbs) * size, dtype=np.float32)
        pbs.foreach_get(channel, buf)
        values[channel] = np.broadcast_to(buf.reshape(-1, size)[take][:, None].astype(np.float64),
                                          (len(names), n_frames, size))
    return PoseChannels(location=values["location"], euler=values["rotation_euler"],
                                  quaternion=values["rotation_quaternion"],
                                  axis_angle=values["rotation_axis_angle"], scale=values["scale"])


def _apply_curves(channels: PoseChannels, curves: _Curves | None, times: np.ndarray) -> None:
    """Overwrite the animated channels; for a channel keyed twice the later F-curve wins, as in Blender."""
    if curves is None:
        return
    last = {(int(b), ch, int(i)): c for c, (b, ch, i) in enumerate(zip(curves.bone, curves.channel, curves.index))}
    field = {"location": "location", "rotation_euler": "euler", "rotation_quaternion": "quaternion",
             "rotation_axis_angle": "axis_angle", "scale": "scale"}
    for rows, x in _same_key_frames(curves, np.array(sorted(last.values()))):
        hits = fcurve.key_hits(x, times)
        if hits is not None:  # every frame on a key: its value, whatever the interpolation
            values = curves.co[curves.starts[rows][:, None] + hits[None, :], 1].astype(np.float64)
        else:
            try:
                values = fcurve.evaluate(_curve_set(curves, rows, x), times)
            except fcurve.UnsupportedCurve as ex:
                raise Ineligible(str(ex)) from None
        for channel, name in field.items():
            mine = [r for r, c in enumerate(rows) if curves.channel[c] == channel]
            if mine:
                channels.writable(name)[curves.bone[rows[mine]], :, curves.index[rows[mine]]] = values[mine]


def _same_key_frames(curves: _Curves, rows: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """``rows`` grouped by identical key frames, with those frames (a capture's curves all share theirs)."""
    x_all = curves.co[:, 0]
    out = []
    todo = rows
    while len(todo):
        K, a = curves.counts[todo[0]], curves.starts[todo[0]]
        same = todo[curves.counts[todo] == K]
        starts = curves.starts[same]
        if np.all(np.diff(starts) == K):  # laid out back to back: a view, no gather
            frames = x_all[starts[0]:starts[0] + len(same) * K].reshape(len(same), K)
        else:
            frames = x_all[starts[:, None] + np.arange(K)[None, :]]
        group = same[np.all(frames == x_all[a:a + K][None, :], axis=1)]
        todo = np.setdiff1d(todo, group, assume_unique=True)
        x = x_all[a:a + K].astype(np.float64)
        if K > 1 and np.any(np.diff(x) <= 0):
            raise Ineligible("keys out of order or on top of each other")
        out.append((group, x))
    return out


def _curve_set(curves: _Curves, rows: np.ndarray, x: np.ndarray) -> fcurve.CurveSet:
    """Everything fcurve.evaluate needs between or beyond keys: interpolation, and handles of Bezier keys."""
    K = len(x)
    keys = curves.starts[rows][:, None] + np.arange(K)[None, :]
    curve_set = fcurve.CurveSet(x=x, y=curves.co[keys, 1].astype(np.float64), interpolation=None,
                                     linear_extrapolation=curves.linear_extrapolation[rows])
    _read_interpolation(curves, rows, curve_set)
    return curve_set


def _read_interpolation(curves: _Curves, group: np.ndarray, curve_set: fcurve.CurveSet) -> None:
    """Each key's interpolation, and the handles of curves with Bezier keys."""
    K = len(curve_set.x)
    raw = np.empty((len(group), K), dtype=np.int32)
    for r, c in enumerate(group):
        curves.keys[c].foreach_get("interpolation", raw[r])
    codes = _interpolation_codes(curves.keys[group[0]], raw)
    if codes.min() < 0:
        raise Ineligible("an F-curve uses easing interpolation")
    curve_set.interpolation = codes
    bezier = np.nonzero(np.any(codes == fcurve.BEZIER, axis=1))[0]
    if len(bezier):
        curve_set.handle_left, curve_set.handle_right = np.zeros((len(group), K, 2)), np.zeros((len(group), K, 2))
        buf = np.empty(2 * K, dtype=np.float32)
        for r in bezier:
            for side, array in (("handle_left", curve_set.handle_left), ("handle_right", curve_set.handle_right)):
                curves.keys[group[r]].foreach_get(side, buf)
                array[r] = buf.reshape(K, 2)
