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

from . import action_io, fcurve_eval, pose_math

CHANNEL_SIZES = {"location": 3, "rotation_euler": 3, "rotation_quaternion": 4, "rotation_axis_angle": 4, "scale": 3}
_POSE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(' + "|".join(CHANNEL_SIZES) + r')$')
# Our own animated settings live on the object but never move the pose.
IGNORED_PATH_PREFIX = "stunt_double."
_INTERPOLATION_CODES = {"CONSTANT": fcurve_eval.CONSTANT, "LINEAR": fcurve_eval.LINEAR, "BEZIER": fcurve_eval.BEZIER}


class Ineligible(Exception):
    """Why the F-curves alone would not give what Blender shows."""


@dataclass
class PoseTrack:
    object_matrices: np.ndarray  # (F, 4, 4)
    pose_matrices: np.ndarray    # (F, nb, 4, 4) armature space
    pose_euler: np.ndarray       # (F, nb, 3)
    pose_quat: np.ndarray        # (F, nb, 4)


@dataclass
class _Curve:
    bone: int
    channel: str
    index: int
    co: np.ndarray           # (K, 2)
    codes: np.ndarray        # (K,) fcurve_eval interpolation codes
    linear_extrapolation: bool
    handle_left: np.ndarray | None
    handle_right: np.ndarray | None


def sample(scene, obj, bones, parents, rest_local: np.ndarray, frames: np.ndarray) -> PoseTrack:
    """Pose of ``bones`` (parents first) at integer scene ``frames``; raises ``Ineligible``."""
    _check_object(scene, obj)
    pose_bones = [obj.pose.bones[b.name] for b in bones]
    _check_bones(bones, pose_bones)
    fcurves, times = _evaluated_source(obj, frames.astype(np.float64))
    index = {b.name: i for i, b in enumerate(bones)}
    curves = _read_curves(fcurves, index)
    channels = _static_channels(obj, [b.name for b in bones], len(frames))
    _apply_curves(channels, curves, times)
    basis = pose_math.basis_matrices(channels, tuple(pb.rotation_mode for pb in pose_bones),
                                     np.array([b.use_connect for b in bones]))
    pose = pose_math.forward_kinematics(rest_local, parents, basis)
    objm = np.repeat(np.array(obj.matrix_basis, dtype=np.float64)[None], len(frames), axis=0)
    return PoseTrack(object_matrices=objm, pose_matrices=np.ascontiguousarray(pose.transpose(1, 0, 2, 3)),
                     pose_euler=np.ascontiguousarray(channels.euler.transpose(1, 0, 2)),
                     pose_quat=np.ascontiguousarray(channels.quaternion.transpose(1, 0, 2)))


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


def _interpolation_lookup(keys) -> np.ndarray:
    """Blender's interpolation enum values -> fcurve_eval codes (-1 for easing modes)."""
    items = keys[0].bl_rna.properties["interpolation"].enum_items
    lookup = np.full(max(item.value for item in items) + 1, -1, dtype=np.int64)
    for item in items:
        lookup[item.value] = _INTERPOLATION_CODES.get(item.identifier, -1)
    return lookup


def _read_curves(fcurves, index: dict[str, int]) -> list[_Curve]:
    picked = []
    for fc in fcurves:
        if fc.mute or not fc.is_valid or (fc.group is not None and fc.group.mute):
            continue  # Blender skips these too
        path = fc.data_path
        if path.startswith(IGNORED_PATH_PREFIX):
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
            continue  # evaluates to nothing: no keys, or a path Blender cannot resolve
        picked.append((fc, keys, bone, channel))
    if not picked:
        return []
    counts = np.array([len(keys) for _, keys, _, _ in picked])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # One buffer for all curves: the numpy work then runs once, not per curve.
    co = np.empty(2 * counts.sum(), dtype=np.float32)
    raw = np.empty(counts.sum(), dtype=np.int32)
    for (_, keys, _, _), a, n in zip(picked, starts, counts):
        keys.foreach_get("co", co[2 * a:2 * (a + n)])
        keys.foreach_get("interpolation", raw[a:a + n])
    codes = _interpolation_lookup(picked[0][1])[raw]
    co = co.reshape(-1, 2).astype(np.float64)
    bad = np.add.reduceat((codes < 0).astype(np.int64), starts) > 0
    if np.any(bad):
        raise Ineligible(f"the F-curve of '{picked[int(np.argmax(bad))][0].data_path}' uses easing interpolation")
    backwards = np.diff(co[:, 0]) < 0
    backwards[starts[1:] - 1] = False  # one curve's last key against the next curve's first
    if np.any(backwards):
        raise Ineligible("keys out of order")
    bezier = np.add.reduceat((codes == fcurve_eval.BEZIER).astype(np.int64), starts) > 0
    curves = []
    for (fc, keys, bone, channel), a, n, has_bezier in zip(picked, starts, counts, bezier):
        left = right = None
        if has_bezier:
            left, right = np.empty(2 * n, dtype=np.float32), np.empty(2 * n, dtype=np.float32)
            keys.foreach_get("handle_left", left)
            keys.foreach_get("handle_right", right)
            left, right = left.reshape(n, 2), right.reshape(n, 2)
        curves.append(_Curve(bone, channel, fc.array_index, co[a:a + n], codes[a:a + n],
                             fc.extrapolation == 'LINEAR', left, right))
    return curves


def _static_channels(obj, names: list[str], n_frames: int) -> pose_math.PoseChannels:
    """Every bone's current channel values (what an unanimated channel keeps), (nb, F, size)."""
    pbs = obj.pose.bones
    order = {pb.name: i for i, pb in enumerate(pbs)}
    take = np.array([order[n] for n in names])
    values = {}
    for channel, size in CHANNEL_SIZES.items():
        buf = np.empty(len(pbs) * size, dtype=np.float32)
        pbs.foreach_get(channel, buf)
        values[channel] = np.repeat(buf.reshape(-1, size)[take][:, None].astype(np.float64), n_frames, axis=1)
    return pose_math.PoseChannels(location=values["location"], euler=values["rotation_euler"],
                                  quaternion=values["rotation_quaternion"],
                                  axis_angle=values["rotation_axis_angle"], scale=values["scale"])


def _apply_curves(channels: pose_math.PoseChannels, curves: list[_Curve], times: np.ndarray) -> None:
    """Overwrite the animated channels; for a channel keyed twice the later F-curve wins, as in Blender."""
    last = {(c.bone, c.channel, c.index): n for n, c in enumerate(curves)}
    keep = sorted(last.values())
    sets: dict[bytes, list[int]] = {}
    for n in keep:
        co = curves[n].co
        sets.setdefault(co[:, 0].tobytes(), []).append(n)
    target = {"location": channels.location, "rotation_euler": channels.euler,
              "rotation_quaternion": channels.quaternion, "rotation_axis_angle": channels.axis_angle,
              "scale": channels.scale}
    for members in sets.values():
        group = [curves[n] for n in members]
        values = fcurve_eval.evaluate(_curve_set(group), times)
        for channel, array in target.items():
            rows = [r for r, c in enumerate(group) if c.channel == channel]
            if rows:
                array[[group[r].bone for r in rows], :, [group[r].index for r in rows]] = values[rows]


def _curve_set(group: list[_Curve]) -> fcurve_eval.CurveSet:
    K = len(group[0].co)
    bezier = any(c.handle_left is not None for c in group)

    def handles(side: str):
        if not bezier:
            return None
        zeros = np.zeros((K, 2))
        return np.stack([getattr(c, side) if getattr(c, side) is not None else zeros for c in group])
    return fcurve_eval.CurveSet(
        x=group[0].co[:, 0], y=np.stack([c.co[:, 1] for c in group]),
        interpolation=np.stack([c.codes for c in group]),
        linear_extrapolation=np.array([c.linear_extrapolation for c in group]),
        handle_left=handles("handle_left"), handle_right=handles("handle_right"))
