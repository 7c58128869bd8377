"""Controller layers and the next motion: the armature's layer stack as plain targets for ``sim``.

Another action is sampled on a stand-in object that shares the armature's
data, so the user's own object, its action and its NLA are never touched;
the stand-in is removed before this returns.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ..sim import pipeline
from ..sim.body_parts import GROUPS, bone_groups, recognise
from ..sim.errors import InvalidSetting, StuntDoubleError
from ..sim.layers import ControllerLayer, MixedTargets, joint_mask_from_groups
from ..sim.reference import Reference
from ..sim.schedule import control_frames
from ..sim.settings import SimSettings
from . import action_io, animated, capture, rig

STAND_IN_SUFFIX = ".stunt_double_sampler"


@dataclass(frozen=True)
class NextMotion:
    """The action a range hands off into, and its root where the hand-off happens (world, unaligned)."""

    action_name: str
    frame: float
    root_pos: np.ndarray
    root_quat: np.ndarray


@dataclass(frozen=True)
class TargetPlan:
    targets: MixedTargets
    next_motion: NextMotion | None
    layer_names: tuple[str, ...]


def uses_layers(props) -> bool:
    return any(not l.mute for l in getattr(props, "layers", ())) or getattr(props, "end_target", "CAPTURE") != "CAPTURE"


def check_props(obj) -> None:
    """Layer and hand-off settings a run can use, before anything is sampled."""
    props = obj.stunt_double
    for n, layer in enumerate(props.layers, 1):
        if layer.mute:
            continue
        what = f"controller layer {n} ('{layer.name}') of '{obj.name}'"
        for prop, label in (("frame_offset", "Offset"), ("speed", "Speed"), ("weight", "Weight"),
                            ("gain_scale", "Gain Scale")):
            value = float(getattr(layer, prop))
            if not np.isfinite(value):
                raise InvalidSetting(f"{what}: its {label} is {value:g}; give it a number")
        if not float(layer.speed) > 0.0:
            raise InvalidSetting(f"{what}: its Speed is {float(layer.speed):g}; it must be above 0")
        if layer.source == 'ACTION' and layer.action is None:
            raise InvalidSetting(f"{what} has no action: pick one, or set its source to Evaluated Animation")
        if layer.source == 'ACTION':
            _check_action(obj, layer.action, what)
        if layer.bone_collection and _collection_bones(obj, layer.bone_collection) is None:
            names = ", ".join(repr(c.name) for c in getattr(obj.data, "collections", ())) or "none"
            raise InvalidSetting(f"{what} names bone collection '{layer.bone_collection}', which '{obj.data.name}' "
                                 f"does not have (its collections: {names})")
    if props.layers and all(l.mute for l in props.layers) and props.end_target == 'CAPTURE':
        return
    if props.end_target == 'NEXT_MOTION':
        if not np.isfinite(float(props.next_frame)):
            raise InvalidSetting(f"the next frame of '{obj.name}' is {float(props.next_frame):g}; give it a number")
        if props.next_action is None:
            raise InvalidSetting(f"'{obj.name}' ends into a next motion but none is chosen: pick the Next Motion "
                                 "action, or set End Into to Capture")
        _check_action(obj, props.next_action, f"the next motion of '{obj.name}'")
        lo, hi = props.next_action.frame_range
        if not lo <= props.next_frame <= hi:
            raise InvalidSetting(f"next frame {props.next_frame:g} lies outside '{props.next_action.name}', which "
                                 f"covers frames {lo:g}-{hi:g}")


def _check_action(obj, action, what: str) -> None:
    bones = set(obj.data.bones.keys())
    animated_bones = set()
    for fc in action_io.iter_fcurves(action):
        if fc.data_path.startswith('pose.bones["'):
            animated_bones.add(fc.data_path[len('pose.bones["'):].split('"]', 1)[0])
    if not animated_bones & bones:
        raise InvalidSetting(f"{what}: action '{action.name}' animates none of the bones of '{obj.name}' "
                             "(bones are matched by name)")
    if action_io.action_slot_for(action, obj) is None and hasattr(action, "slots"):
        slots = ", ".join(repr(s.name_display) for s in action.slots) or "none"
        raise InvalidSetting(f"{what}: action '{action.name}' has several slots ({slots}) and none is named after "
                             f"'{obj.name}'; rename the slot to use, or keep one")


def _collection_bones(obj, name: str) -> set[str] | None:
    collections = getattr(obj.data, "collections_all", None) or getattr(obj.data, "collections", None)
    if collections is None:
        return None
    coll = collections.get(name)
    if coll is None:
        return None
    return {b.name for b in coll.bones}


@contextmanager
def stand_in(scene, obj, action):
    """A temporary object on the armature's data playing ``action`` in the armature's place.

    An action shorter than a frame (a held pose, one key) plays from a temporary copy whose manual frame
    range spans one frame, so it can be sampled like any other. Errors name the action and the armature,
    never the stand-in."""
    import bpy
    tmp = bpy.data.objects.new(obj.name + STAND_IN_SUFFIX, obj.data)
    played, copy = action, None
    lo, hi = (float(v) for v in action.frame_range)
    if hi - lo < 1.0:
        copy = played = action.copy()
        copy.use_fake_user = False
        copy.use_frame_range = True
        copy.frame_start, copy.frame_end = np.floor(lo), np.floor(lo) + 1.0
    try:
        scene.collection.objects.link(tmp)
        tmp.matrix_world = obj.matrix_world.copy()
        action_io.ensure_pose(tmp)
        for name, mode in _rotation_modes(action, obj).items():
            tmp.pose.bones[name].rotation_mode = mode
        slot = action_io.action_slot_for(played, obj)
        ad = tmp.animation_data_create()
        ad.action = played
        if slot is not None and ad.action_slot != slot:
            ad.action_slot = slot
        try:
            yield tmp
        except StuntDoubleError as ex:
            text = str(ex).replace(f"'{tmp.name}'", f"'{obj.name}' playing action '{action.name}'")
            if copy is not None:
                text = text.replace(f"'{copy.name}'", f"'{action.name}'")
            ex.args = (text,)
            raise
    finally:
        ad = tmp.animation_data
        if ad is not None and ad.action is not None:
            ad.action = None
        bpy.data.objects.remove(tmp, do_unlink=True)
        if copy is not None and copy.users == 0:
            bpy.data.actions.remove(copy)


def _rotation_modes(action, obj) -> dict[str, str]:
    """Each pose bone's rotation mode that makes ``action``'s rotation channels take effect."""
    found: dict[str, set] = {}
    for fc in action_io.iter_fcurves(action):
        if fc.data_path.startswith('pose.bones["') and ".rotation_" in fc.data_path:
            bone, prop = fc.data_path[len('pose.bones["'):].split('"].', 1)
            found.setdefault(bone, set()).add(prop)
    modes = {}
    for pb in obj.pose.bones:
        props = found.get(pb.name, set())
        if "rotation_quaternion" in props:
            modes[pb.name] = 'QUATERNION'
        elif "rotation_axis_angle" in props:
            modes[pb.name] = 'AXIS_ANGLE'
        elif "rotation_euler" in props:
            modes[pb.name] = pb.rotation_mode if pb.rotation_mode not in ('QUATERNION', 'AXIS_ANGLE') else 'XYZ'
        else:
            modes[pb.name] = pb.rotation_mode
    return modes


def sample_motion(scene, obj, base: rig.RigSamples, action, offset: float, speed: float,
                  frame_start: int, frame_end: int, needed: tuple[float, float] | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scene frames, world_rot, world_heads) of ``base``'s simulated bones playing a motion.

    Scene frame f plays source frame f0 + offset + (f - f0) * speed; past
    the action's ends the motion holds. ``action`` None means the armature's
    own evaluated animation. ``needed`` limits the scene frames that matter
    (the rest hold), so a hand-off samples its window, not the whole range.
    """
    f0 = float(frame_start)
    lo_scene, hi_scene = needed if needed is not None else (f0, float(frame_end))

    def src(f):
        return f0 + offset + (f - f0) * speed
    if action is not None:
        a_lo, a_hi = (int(np.floor(v)) for v in action.frame_range)
        a_hi = max(a_hi, a_lo + 1)  # a held pose: its stand-in plays one frame (see stand_in)
    else:
        lo, hi = rig.animation_range(obj)
        a_lo, a_hi = int(np.ceil(lo)), int(np.floor(hi))
    first = int(np.clip(np.floor(src(lo_scene)) - 1, a_lo, a_hi))
    last = int(np.clip(np.ceil(src(hi_scene)) + 1, a_lo, a_hi))
    held = first if last <= first else None  # the whole span lies past one end: that end's pose holds
    if held is not None:
        first, last = (held, held + 1) if held < a_hi else (held - 1, held)
    if action is None:
        samples = capture.sample_without_bake(scene, obj, first, last, in_place_loops=False)
    else:
        with stand_in(scene, obj, action) as tmp:
            samples = rig.sample_rig(scene, tmp, first, last)
    world = np.einsum("fij,fnjk->fnik", samples.object_matrices, samples.pose_matrices[:, base.sim_bones])
    rot, heads = world[:, :, :3, :3] / base.scale, world[:, :, :3, 3]
    scene_frames = f0 + (samples.frames - f0 - offset) / speed
    if held is not None:
        i = int(np.flatnonzero(samples.frames == held)[0])
        rot, heads, scene_frames = rot[i:i + 1], heads[i:i + 1], scene_frames[i:i + 1]
    # Hold the ends: the motion stands still where the action (or the needed span) runs out.
    lo_pad, hi_pad = min(f0, scene_frames[0]) - 1.0, max(float(frame_end), scene_frames[-1]) + 1.0
    if scene_frames[0] > f0:
        scene_frames = np.concatenate([[lo_pad], scene_frames])
        rot, heads = np.concatenate([rot[:1], rot]), np.concatenate([heads[:1], heads])
    if scene_frames[-1] < frame_end:
        scene_frames = np.concatenate([scene_frames, [hi_pad]])
        rot, heads = np.concatenate([rot, rot[-1:]]), np.concatenate([heads, heads[-1:]])
    return scene_frames, rot, heads


def _reference(base: rig.RigSamples, frames, rot, heads, settings: SimSettings) -> Reference:
    return Reference.from_samples(base.skeleton, frames, base.fps, rot, heads, base.frame_start, base.frame_end,
                                  dt=settings.control_dt)


def _weights(obj, index: int, default: float, base: rig.RigSamples, settings: SimSettings) -> np.ndarray:
    frames = control_frames(base.frame_start, base.frame_end, base.fps, settings.control_rate)
    return animated.sample(obj, f"stunt_double.layers[{index}].weight", frames, default)


def plan(scene, obj, base: rig.RigSamples, settings: SimSettings) -> TargetPlan | None:
    """The figure's targets from its layer stack and hand-off, or None when it simply tracks its animation."""
    props = obj.stunt_double
    if not uses_layers(props):
        return None
    check_props(obj)
    skeleton = base.skeleton
    groups = bone_groups(recognise(skeleton.names, skeleton.parents, base.world_heads[0]), skeleton.names,
                         dict(settings.part_overrides))
    layers, names = [], []
    active = [(i, l) for i, l in enumerate(props.layers) if not l.mute]
    base_ref = None
    for i, l in active:
        identity = l.source == 'EVALUATED' and l.frame_offset == 0.0 and l.speed == 1.0
        if identity:
            ref = base_ref = base_ref or _reference(base, base.frames, base.world_rot, base.world_heads, settings)
        else:
            action = l.action if l.source == 'ACTION' else None
            ref = _reference(base, *sample_motion(scene, obj, base, action, l.frame_offset, l.speed,
                                                   base.frame_start, base.frame_end), settings)
        parts = {g for g in GROUPS if g.upper() in l.parts}
        bones = _collection_bones(obj, l.bone_collection) if l.bone_collection else set()
        mask = joint_mask_from_groups(groups, parts, bones or set(), base.skeleton.names)
        layers.append(ControllerLayer(l.name, ref, _weights(obj, i, l.weight, base, settings), mask,
                                      bool(l.drives_root), float(l.gain_scale)))
        names.append(l.name)
    if not layers:  # only a hand-off: the evaluated animation is the single layer
        ref = _reference(base, base.frames, base.world_rot, base.world_heads, settings)
        layers.append(ControllerLayer("animation", ref, np.ones(ref.steps + 1),
                                      np.ones(len(base.skeleton) - 1, dtype=bool)))
    next_motion, next_ref = None, None
    if props.end_target == 'NEXT_MOTION':
        window = settings.recover_frames + 3.0
        offset = float(props.next_frame) - base.frame_end
        frames, rot, heads = sample_motion(scene, obj, base, props.next_action, offset, 1.0, base.frame_start,
                                           base.frame_end, needed=(base.frame_end - window, base.frame_end))
        next_ref = _reference(base, frames, rot, heads, settings)
        K = next_ref.steps
        next_motion = NextMotion(props.next_action.name, float(props.next_frame), next_ref.root_pos[K].copy(),
                                 next_ref.root_quat[K].copy())
    targets, _ = pipeline.controller_targets(base.skeleton, layers, settings, next_motion=next_ref)
    return TargetPlan(targets, next_motion, tuple(names))
