"""Sampling a rig from its F-curves (no frame_set) gives what Blender's own evaluation gives, and steps aside
(frame_set) wherever something else moves the pose.

Every comparison is against ``sample_rig(method="frame_set")``, Blender stepping the scene frame by frame.
"""
from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from blend_helpers import DATA, clip_range, import_bvh, shared_clips

CLIPS = [p.relative_to(DATA).as_posix() for p in shared_clips(DATA)] if DATA.is_dir() else ["missing"]
MATRIX_TOL = 2e-6  # Blender poses in float32; the F-curve path in float64
ANGLE_TOL = 1e-6
FIELDS = ("pose_matrices", "object_matrices", "world_rot", "world_heads")


def assert_same_samples(fast, slow) -> float:
    """The two samplings agree; returns the largest matrix difference."""
    assert fast.sampler == "fcurves" and slow.sampler == "frame_set"
    assert fast.bone_names == slow.bone_names and fast.rotation_modes == slow.rotation_modes
    np.testing.assert_array_equal(fast.sim_bones, slow.sim_bones)
    np.testing.assert_array_equal(fast.frames, slow.frames)
    worst = 0.0
    for field in FIELDS:
        a, b = getattr(fast, field), getattr(slow, field)
        assert a.shape == b.shape, field
        worst = max(worst, float(np.abs(a - b).max()))
        np.testing.assert_allclose(a, b, rtol=0, atol=MATRIX_TOL, err_msg=field)
    np.testing.assert_allclose(fast.pose_euler, slow.pose_euler, rtol=0, atol=ANGLE_TOL)
    np.testing.assert_allclose(fast.pose_quat, slow.pose_quat, rtol=0, atol=ANGLE_TOL)
    np.testing.assert_allclose(fast.skeleton.heads, slow.skeleton.heads, rtol=0, atol=MATRIX_TOL)
    return worst


def both(rig, scene, obj, start: int, end: int):
    return (rig.sample_rig(scene, obj, start, end, method="fcurves"),
            rig.sample_rig(scene, obj, start, end, method="frame_set"))


def push_capture_under_muted_bake(addon, obj, start: int, end: int):
    """What a bake leaves: the capture on its own strip, the previous result on a track above."""
    aio, bake = addon.addon.action_io, addon.addon.bake
    capture = aio.push_active_action_down(obj, bake.CAPTURE_TRACK_NAME)
    assert capture is not None and obj.animation_data.action is None
    frames = np.arange(start, end + 1, dtype=float)
    root = obj.data.bones[0].name
    path = f'pose.bones["{root}"].rotation_euler'
    other = aio.new_baked_action(obj, "Previous result", frames,
                                 [aio.Channel(path, i, root, np.full(len(frames), 0.7)) for i in range(3)])
    track = obj.animation_data.nla_tracks.new(prev=capture)
    track.name = bake.TRACK_NAME
    strip = aio.add_strip(track, other, obj, start, "Stunt Double")
    other["stunt_double"] = {"frame_start": start, "frame_end": end}
    addon.addon.tracks.claim(obj, "result", other, strip)  # the bake's own strip, as a real bake records it
    return track


@pytest.mark.parametrize("clip", CLIPS)
def test_real_clip_matches_frame_set(empty_file, shared_data, addon, clip):
    rig, figure = addon.addon.rig, addon.addon.figure
    obj = import_bvh(shared_data / clip)
    scene = bpy.context.scene
    start, end = clip_range(obj)
    worst = assert_same_samples(*both(rig, scene, obj, start, end))
    assert rig.sample_rig(scene, obj, start, end).sampler == "fcurves"

    # After a bake the capture plays from a pushed-down strip, and the previous result is muted while sampling.
    track = push_capture_under_muted_bake(addon, obj, start, end)
    fast = figure.sample_without_previous_bake(scene, obj, start, end)
    assert not track.mute
    track.mute = True
    slow = rig.sample_rig(scene, obj, start, end, method="frame_set")
    track.mute = False
    worst = max(worst, assert_same_samples(fast, slow))
    print(f"{clip}: {end - start + 1} frames, largest matrix difference {worst:.2e}")


MODES = ("QUATERNION", "XYZ", "ZXY", "AXIS_ANGLE")
KEY_FRAMES = (1.0, 7.5, 14.0, 22.25, 31.0)


def _rotation(mode: str, t: float):
    if mode == "QUATERNION":  # not normalised: Blender normalises before use
        return (1.0 + 0.1 * t, 0.3 * math.sin(t), 0.2 * t, -0.1 * math.cos(2 * t))
    if mode == "AXIS_ANGLE":
        return (0.4 + 0.8 * t, 0.2 + math.sin(t), 1.0, 0.3 * t)
    return (0.5 * math.sin(t), 0.4 * t - 0.3, 0.7 * math.cos(1.3 * t))


def _rot_prop(mode: str) -> str:
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")


@pytest.fixture
def keyed_rig():
    """A small armature with hand-made keys: Bezier with moved handles, constant and linear segments,
    keys between frames, extrapolation before and after the keys, bone scale, a connected bone's
    (ignored) location, and a posed, scaled object."""
    def build(mode: str):
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        data = bpy.data.armatures.new("RigData")
        obj = bpy.data.objects.new("Rig", data)
        scene.collection.objects.link(obj)
        bpy.context.view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        bones = {}
        for name, head, tail, parent, connect, roll in (
                ("root", (0, 0, 0), (0, 0.1, 1), None, False, 0.0),
                ("spine", (0, 0.1, 1), (0.1, 0.3, 1.8), "root", True, 0.4),
                ("arm", (0.2, 0.3, 1.9), (0.7, 0.2, 2.0), "spine", False, -0.7),
                ("hand", (0.7, 0.2, 2.0), (0.9, 0.1, 2.1), "arm", True, 1.1),
                ("leg", (0.1, 0, 0), (0.2, 0.1, -0.9), "root", False, 0.2)):
            eb = data.edit_bones.new(name)
            eb.head, eb.tail, eb.roll = head, tail, roll
            if parent:
                eb.parent = bones[parent]
                eb.use_connect = connect
            bones[name] = eb
        bpy.ops.object.mode_set(mode="OBJECT")
        obj.location, obj.rotation_euler, obj.scale = (0.3, -0.2, 0.1), (0.1, 0.2, 0.3), (1.5, 1.5, 1.5)
        for pb in obj.pose.bones:
            pb.rotation_mode = mode
        prop = _rot_prop(mode)
        for n, f in enumerate(KEY_FRAMES):
            t = 0.3 * n
            for k, pb in enumerate(obj.pose.bones):
                setattr(pb, prop, _rotation(mode, t + k))
                pb.keyframe_insert(prop, frame=f, group=pb.name)
            root, spine, arm = obj.pose.bones["root"], obj.pose.bones["spine"], obj.pose.bones["arm"]
            root.location = (0.1 * t, math.sin(t), 0.05 * n * n)
            root.keyframe_insert("location", frame=f, group="root")
            spine.location = (0.5, 0.5, 0.5 * t)  # connected: Blender ignores it
            spine.keyframe_insert("location", frame=f, group="spine")
            arm.scale = (1.0 + 0.2 * t, 0.8, 1.0 - 0.1 * t)
            arm.keyframe_insert("scale", frame=f, group="arm")
        leg = obj.pose.bones["leg"]
        for f, z in ((10.0, 0.2), (20.0, -0.3)):  # keys inside the range only: extrapolated at both ends
            leg.location = (0.0, 0.1, z)
            leg.keyframe_insert("location", frame=f, group="leg")
        action = obj.animation_data.action
        _shape_keys(addon_fcurves(action))
        action.use_frame_range = True  # the range runs past the keys, into extrapolation
        action.frame_start, action.frame_end = -3, 36
        return scene, obj
    return build


def addon_fcurves(action):
    import sys
    for name, mod in sys.modules.items():
        if name.endswith("stunt_double.addon.action_io"):
            return mod.iter_fcurves(action)
    raise RuntimeError("the add-on's action_io module is not loaded")


def _shape_keys(fcurves) -> None:
    """Vary interpolation, handles and extrapolation over the curves."""
    for n, fc in enumerate(fcurves):
        keys = fc.keyframe_points
        if n % 3 == 1:
            fc.extrapolation = "LINEAR"
        for k, kp in enumerate(keys):
            kp.handle_left_type = kp.handle_right_type = "FREE"
            kp.handle_right = (kp.co.x + 1.5 + 0.5 * (n % 4), kp.co.y + 0.3 * (-1) ** (n + k))
            kp.handle_left = (kp.co.x - 2.0 - 0.3 * (k % 3), kp.co.y - 0.2 * (-1) ** n)
            if (n + k) % 4 == 1:
                kp.interpolation = "CONSTANT"
            elif (n + k) % 4 == 2:
                kp.interpolation = "LINEAR"
        if n % 5 == 4 and len(keys) > 2:  # a handle longer than its segment: Blender clamps it
            keys[1].handle_right = (keys[1].co.x + 40.0, keys[1].co.y + 3.0)


@pytest.mark.parametrize("mode", MODES)
def test_keyed_rig_matches_frame_set(keyed_rig, addon, mode):
    rig = addon.addon.rig
    scene, obj = keyed_rig(mode)
    fast, slow = both(rig, scene, obj, -3, 36)
    worst = assert_same_samples(fast, slow)
    # Not vacuous: the pose moves, the connected bone's keyed location is ignored, the arm is scaled.
    assert np.ptp(slow.pose_matrices[:, 2, :3, :3], axis=0).max() > 0.1
    spine = slow.bone_names.index("spine")
    np.testing.assert_allclose(slow.pose_matrices[:, spine, :3, 3], slow.pose_matrices[:, 0, :3, 3]
                               + np.einsum("fij,j->fi", slow.pose_matrices[:, 0, :3, :3],
                                           [0.0, np.linalg.norm([0, 0.1, 1]), 0.0]), atol=1e-5)
    print(f"{mode}: largest matrix difference {worst:.2e}")


def test_action_keys_are_keyed_range(keyed_rig, addon):
    """The key extremes the sampler hands the bake are what keyed_range reads from the action itself, counting
    the F-curves it does not sample (muted, in a muted group, our own settings) and their keys
    outside the range."""
    rig, aio = addon.addon.rig, addon.addon.action_io
    scene, obj = keyed_rig("XYZ")
    action = obj.animation_data.action
    slot = aio.action_slot_for(action, obj)
    fcurves = aio.evaluated_fcurves(action, slot)
    muted = next(fc for fc in fcurves if fc.data_path.endswith("rotation_euler"))
    muted.keyframe_points.insert(-40.5, 0.1)
    muted.mute = True
    grouped = next(fc for fc in fcurves if fc.group is not None and fc.group.name == "leg")
    grouped.keyframe_points.insert(80.25, 0.2)
    grouped.group.mute = True
    obj.stunt_double.body_mass = 70.0
    obj.stunt_double.keyframe_insert("body_mass", frame=-55.0)
    fast = rig.sample_rig(scene, obj, -3, 36, method="fcurves")
    assert fast.action_keys is not None and fast.action_keys[0] == action.name_full
    expected = aio.keyed_range(action, slot)
    assert aio.keyed_range(action, slot, fast.action_keys[1:]) == expected
    assert expected[0] == -55.0 and expected[1] == 80.25
    # Without our setting's far key the muted curve's decides: the comparison can tell.
    setting = next(fc for fc in aio.evaluated_fcurves(action, slot) if fc.data_path == "stunt_double.body_mass")
    setting.keyframe_points.remove(setting.keyframe_points[0])
    again = rig.sample_rig(scene, obj, -3, 36, method="fcurves").action_keys
    assert again[1:] == (-40.5, 80.25) == aio.keyed_range(action, slot)
    # A capture on a strip has no active action: nothing to hand over; stepping the scene reads none either.
    assert rig.sample_rig(scene, obj, -3, 36, method="frame_set").action_keys is None


def test_keyed_rig_on_a_pushed_down_strip(keyed_rig, addon):
    rig, figure = addon.addon.rig, addon.addon.figure
    scene, obj = keyed_rig("XYZ")
    track = push_capture_under_muted_bake(addon, obj, -3, 36)
    fast = figure.sample_without_previous_bake(scene, obj, -3, 36)
    track.mute = True
    slow = rig.sample_rig(scene, obj, -3, 36, method="frame_set")
    assert_same_samples(fast, slow)


def test_active_action_over_muted_tracks(keyed_rig, addon):
    """With NLA tracks present (all muted) Blender plays the active action through the NLA."""
    rig, aio = addon.addon.rig, addon.addon.action_io
    scene, obj = keyed_rig("ZXY")
    obj.pose.bones["leg"].scale = (1.3, 0.9, 1.1)  # unkeyed by the active action, keyed on the muted track
    frames = np.arange(-3, 37, dtype=float)
    other = aio.new_baked_action(obj, "Other", frames, [
        aio.Channel('pose.bones["leg"].scale', i, "leg", np.full(len(frames), 2.0)) for i in range(3)] + [
        aio.Channel('pose.bones["arm"].rotation_euler', i, "arm", np.full(len(frames), 0.5)) for i in range(3)])
    track = obj.animation_data.nla_tracks.new()
    aio.add_strip(track, other, obj, -3, "other")
    track.mute = True
    fast, slow = both(rig, scene, obj, -3, 36)
    assert_same_samples(fast, slow)
    leg = slow.bone_names.index("leg")
    np.testing.assert_allclose(np.linalg.norm(slow.pose_matrices[:, leg, :3, 0], axis=1), 1.3, atol=1e-5)


def _with_bone_constraint(obj):
    c = obj.pose.bones["arm"].constraints.new("LIMIT_ROTATION")
    c.use_limit_x, c.max_x = True, 0.1


def _with_driver(obj):
    fc = obj.pose.bones["leg"].driver_add("rotation_euler", 0)
    fc.driver.expression = "frame * 0.05"


def _with_modifier(obj):
    fc = next(fc for fc in addon_fcurves(obj.animation_data.action) if fc.data_path.endswith('"arm"].rotation_euler'))
    fc.modifiers.new("NOISE").strength = 2.0


def _with_easing(obj):
    fc = next(fc for fc in addon_fcurves(obj.animation_data.action) if fc.data_path.endswith('"root"].location'))
    fc.keyframe_points[1].interpolation = "SINE"


def _with_animated_object(obj):
    obj.keyframe_insert("location", frame=1)
    obj.location.x += 1.0
    obj.keyframe_insert("location", frame=30)


def _with_two_strips(obj):
    ad = obj.animation_data
    action = ad.action
    track = ad.nla_tracks.new()
    track.strips.new("first", 1, action)
    ad.nla_tracks.new().strips.new("second", 5, action)
    ad.action = None


@pytest.mark.parametrize("change", [_with_bone_constraint, _with_driver, _with_modifier, _with_easing,
                                    _with_animated_object, _with_two_strips], ids=lambda f: f.__name__[6:])
def test_falls_back_to_frame_set(keyed_rig, addon, change):
    rig, fast_sample = addon.addon.rig, addon.addon.fast_sample
    scene, obj = keyed_rig("XYZ")
    change(obj)
    with pytest.raises(fast_sample.Ineligible):
        rig.sample_rig(scene, obj, 1, 30, method="fcurves")
    auto = rig.sample_rig(scene, obj, 1, 30)
    slow = rig.sample_rig(scene, obj, 1, 30, method="frame_set")
    assert auto.sampler == "frame_set"
    np.testing.assert_array_equal(auto.pose_matrices, slow.pose_matrices)


def test_easing_is_fine_on_keys(keyed_rig, addon):
    """A key's value is the value at its frame whatever the interpolation: easing only matters between keys."""
    rig, fast_sample = addon.addon.rig, addon.addon.fast_sample
    scene, obj = keyed_rig("XYZ")
    fcurves = addon_fcurves(obj.animation_data.action)
    frames = range(1, 32)
    for fc in fcurves:  # a key on every frame, like a capture
        values = [fc.evaluate(f) for f in frames]
        fc.keyframe_points.clear()
        fc.keyframe_points.add(len(values))
        for kp, f, v in zip(fc.keyframe_points, frames, values):
            kp.co = (f, v)
            kp.interpolation = "ELASTIC"
        fc.update()
    assert_same_samples(*both(rig, scene, obj, 1, 31))
    keys = fcurves[0].keyframe_points
    keys.remove(keys[10])  # now frame 11 falls between keys
    with pytest.raises(fast_sample.Ineligible):
        rig.sample_rig(scene, obj, 1, 31, method="fcurves")
