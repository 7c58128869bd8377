"""Unit tests for addon/action_io.py, run against whichever bpy is installed.

On bpy 4.2 this exercises the legacy ``action.fcurves`` path, on 4.4+/5.x the
slotted-action path (slots, channelbags, strip.action_slot).
"""

import importlib.util
import math
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "addon" / "action_io.py"
_spec = importlib.util.spec_from_file_location("stunt_double_action_io", _PATH)
aio = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = aio  # dataclasses resolves annotations via sys.modules
_spec.loader.exec_module(aio)

SLOTTED = hasattr(bpy.types.Action, "bl_rna") and "slots" in bpy.types.Action.bl_rna.properties
BONE = "arm"
QPATH = 'pose.bones["%s"].rotation_quaternion' % BONE
FRAMES = np.arange(1, 51, dtype=np.float64)
STRIP_START = 20  # baked strip covers scene frames 20..69


def _quat_x(angle):
    return (math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0)


def _baked_quats():
    # Rotation around Z, clearly different from the original's X rotation.
    a = np.linspace(0.1, 1.5, len(FRAMES))
    return np.stack([np.cos(a / 2), 0 * a, 0 * a, np.sin(a / 2)], axis=1)


@pytest.fixture
def rig():
    bpy.ops.wm.read_homefile(use_empty=True)  # keeps the installed add-on enabled
    scene = bpy.context.scene
    arm_data = bpy.data.armatures.new("RigData")
    obj = bpy.data.objects.new("Rig", arm_data)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    root = arm_data.edit_bones.new("root")
    root.head, root.tail = (0, 0, 0), (0, 0, 1)
    arm = arm_data.edit_bones.new(BONE)
    arm.head, arm.tail = (0, 0, 1), (0, 0, 2)
    arm.parent = root
    bpy.ops.object.mode_set(mode="OBJECT")

    # Original hand-keyed action (keyframe_insert is fine in test setup).
    pb = obj.pose.bones[BONE]
    for frame, angle in ((1, 0.0), (100, 2.0)):
        pb.rotation_quaternion = _quat_x(angle)
        pb.keyframe_insert("rotation_quaternion", frame=frame, group=BONE)
    obj.pose.bones["root"].location = (0, 0, 0)
    obj.pose.bones["root"].keyframe_insert("location", frame=1, group="root")
    scene.frame_start, scene.frame_end = 1, 100
    return obj


def _eval_quat(obj, frame):
    scene = bpy.context.scene
    scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return np.array(ev.pose.bones[BONE].rotation_quaternion[:])


def _bake(obj, name="Baked"):
    q = _baked_quats()
    channels = [aio.Channel(QPATH, i, BONE, q[:, i]) for i in range(4)]
    return aio.new_baked_action(obj, name, FRAMES, channels)


def test_bake_writes_exact_keys(rig):
    original = rig.animation_data.action
    before = aio.action_fingerprint(original)
    action = _bake(rig)

    assert action is not original
    assert rig.animation_data.action == original  # not assigned
    assert not action.use_fake_user
    assert aio.action_fingerprint(original) == before

    fcurves = aio.iter_fcurves(action)
    assert sorted((fc.data_path, fc.array_index) for fc in fcurves) == [
        (QPATH, i) for i in range(4)
    ]
    q = _baked_quats()
    for fc in fcurves:
        kps = fc.keyframe_points
        assert len(kps) == len(FRAMES)
        co = np.empty(2 * len(kps), dtype=np.float32)
        kps.foreach_get("co", co)
        np.testing.assert_array_equal(co[0::2], FRAMES.astype(np.float32))
        np.testing.assert_array_equal(
            co[1::2], q[:, fc.array_index].astype(np.float32)
        )
        assert {kp.interpolation for kp in kps} == {"LINEAR"}
        assert fc.group is not None and fc.group.name == BONE

    slot = aio.action_slot_for(action, rig)
    if SLOTTED:
        assert [s.identifier for s in action.slots] == ["OBRig"]
        assert slot is not None and slot.target_id_type == "OBJECT"
    else:
        assert slot is None


def test_bake_same_name_makes_new_action(rig):
    first = _bake(rig, "Take")
    fp = aio.action_fingerprint(first)
    second = _bake(rig, "Take")
    assert second is not first and second.name != first.name
    assert aio.action_fingerprint(first) == fp


def test_bake_rejects_wrong_length(rig):
    with pytest.raises(ValueError):
        aio.new_baked_action(rig, "Bad", FRAMES, [aio.Channel(QPATH, 0, "", np.zeros(3))])


def test_fingerprint_detects_change(rig):
    action = rig.animation_data.action
    fp = aio.action_fingerprint(action)
    assert aio.action_fingerprint(action) == fp
    aio.iter_fcurves(action)[0].keyframe_points[0].co.y += 0.25
    assert aio.action_fingerprint(action) != fp


def test_push_down_bake_evaluate_restore(rig):
    ad = rig.animation_data
    original = ad.action
    original_slot = ad.action_slot if SLOTTED else None
    fp = aio.action_fingerprint(original)
    mid, outside_after, outside_before = 40, 80, 10
    expected_after = _eval_quat(rig, outside_after)
    expected_before = _eval_quat(rig, outside_before)

    base = aio.push_active_action_down(rig, "SD_Original")
    assert base is not None and base.name == "SD_Original"
    assert ad.action is None
    assert list(ad.nla_tracks) == [base] and len(base.strips) == 1
    base_strip = base.strips[0]
    assert base_strip.action == original
    assert base_strip.frame_start == original.frame_range[0]
    assert original.users > 0
    assert aio.action_fingerprint(original) == fp
    if SLOTTED:
        assert base_strip.action_slot == original_slot
    # The pushed-down strip alone must evaluate like the active action did.
    np.testing.assert_allclose(_eval_quat(rig, outside_after), expected_after, atol=1e-6)

    baked = _bake(rig)
    top = ad.nla_tracks.new(prev=base)
    top.name = "SD_Ragdoll"
    strip = aio.add_strip(top, baked, rig, STRIP_START, "ragdoll")
    strip.blend_type = "REPLACE"
    strip.extrapolation = "NOTHING"  # HOLD would leak the bake outside the strip
    strip.blend_in = 5
    strip.blend_out = 5
    strip.influence = 1.0
    assert [t.name for t in ad.nla_tracks] == ["SD_Original", "SD_Ragdoll"]
    assert strip.frame_start == STRIP_START
    assert strip.frame_end == STRIP_START + len(FRAMES) - 1
    if SLOTTED:
        assert strip.action_slot == aio.action_slot_for(baked, rig)

    # Middle of the strip: full influence, exactly the baked key.
    q = _baked_quats()[mid - STRIP_START]
    np.testing.assert_allclose(_eval_quat(rig, mid), q, atol=1e-6)
    # Inside blend-in: somewhere between original and baked, equal to neither.
    blend = _eval_quat(rig, STRIP_START + 2)
    assert not np.allclose(blend, _baked_quats()[2], atol=1e-4)
    # Outside the strip: the original action again.
    np.testing.assert_allclose(_eval_quat(rig, outside_after), expected_after, atol=1e-6)
    np.testing.assert_allclose(_eval_quat(rig, outside_before), expected_before, atol=1e-6)
    assert aio.action_fingerprint(original) == fp

    aio.restore_active_action(rig, base)
    assert ad.action == original
    if SLOTTED:
        assert ad.action_slot == original_slot
    assert [t.name for t in ad.nla_tracks] == ["SD_Ragdoll"]
    assert original.users > 0
    assert aio.action_fingerprint(original) == fp


def test_push_down_without_action(rig):
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    assert empty.animation_data is None
    assert aio.push_active_action_down(empty, "x") is None
    empty.animation_data_create()
    assert aio.push_active_action_down(empty, "x") is None
    assert len(empty.animation_data.nla_tracks) == 0


def test_add_strip_uses_foreign_slot(rig):
    # An action keyed on another object (like a BVH import on 4.4+) carries
    # its keys in a slot named after that object; the strip must use it.
    other = bpy.data.objects.new("Other", None)
    bpy.context.scene.collection.objects.link(other)
    other.location = (1.0, 2.0, 3.0)
    other.keyframe_insert("location", frame=1)
    foreign = other.animation_data.action
    other.animation_data.action = None
    fp = aio.action_fingerprint(foreign)

    ad = rig.animation_data
    ad.action = None
    track = ad.nla_tracks.new()
    strip = aio.add_strip(track, foreign, rig, 1, "foreign")
    if SLOTTED:
        assert [s.identifier for s in foreign.slots] == ["OBOther"]
        assert strip.action_slot == foreign.slots[0]
    bpy.context.scene.frame_set(1)
    ev = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
    np.testing.assert_allclose(ev.location[:], (1.0, 2.0, 3.0), atol=1e-6)
    assert aio.action_fingerprint(foreign) == fp


def test_push_down_on_never_evaluated_armature(rig):
    # A never-evaluated armature has pose None; on 5.0.1 unassigning a slot's
    # last user then segfaults. Push/restore must cope (see _ensure_pose).
    fresh = bpy.data.objects.new("Fresh", bpy.data.armatures.new("FreshData"))
    bpy.context.scene.collection.objects.link(fresh)
    fresh.keyframe_insert("location", frame=3)
    action = fresh.animation_data.action
    fp = aio.action_fingerprint(action)
    track = aio.push_active_action_down(fresh, "SD_Original")
    assert fresh.animation_data.action is None
    assert track.strips[0].frame_start == 3
    aio.restore_active_action(fresh, track)
    assert fresh.animation_data.action == action
    assert len(fresh.animation_data.nla_tracks) == 0
    assert aio.action_fingerprint(action) == fp


def test_edit_fingerprint_sees_what_an_edit_changes(rig):
    """The bake's edit fingerprint: stable while nothing changes; a moved key, a changed interpolation or
    extrapolation each change it."""
    action = _bake(rig)
    first = aio.edit_fingerprint(action)
    assert first.startswith(aio.EDIT_FINGERPRINT) and aio.edit_fingerprint(action) == first
    fc = aio.iter_fcurves(action)[0]
    key = fc.keyframe_points[3]
    for edit, undo in ((lambda: setattr(key.co, "y", key.co.y + 0.25), lambda: setattr(key.co, "y", key.co.y - 0.25)),
                       (lambda: setattr(key, "interpolation", 'BEZIER'), lambda: setattr(key, "interpolation", 'LINEAR')),
                       (lambda: setattr(fc, "extrapolation", 'LINEAR'), lambda: setattr(fc, "extrapolation", 'CONSTANT'))):
        edit()
        assert aio.edit_fingerprint(action) != first
        undo()
        assert aio.edit_fingerprint(action) == first


def test_written_edit_fingerprint_is_the_read_one(rig):
    """The bake records its edit fingerprint from what it wrote: the same digest as reading the keys back."""
    q = _baked_quats()
    channels = [aio.Channel(QPATH, i, BONE, q[:, i]) for i in range(4)]
    action = aio.new_baked_action(rig, "Baked", FRAMES, channels)
    assert aio.written_edit_fingerprint(action, FRAMES, channels) == aio.edit_fingerprint(action)
    # A curve it did not write (or a changed key count) is read instead.
    assert aio.written_edit_fingerprint(action, FRAMES, channels[:3]) == aio.edit_fingerprint(action)
