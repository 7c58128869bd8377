"""Which bones are the body (issue 11): deform bones under one body root. Helpers, IK targets and mechanism
bones anywhere in the armature do not stop the run; two real skeletons in one armature get one message
naming both."""
from __future__ import annotations

import re

import bpy
import pytest
import synth_bvh
from blend_helpers import census, import_bvh


@pytest.fixture
def walk_path(tmp_path):
    path = tmp_path / "walk.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=2.0, fps=30, naming="mixamo"), path)
    return path


def baked_bones(addon, obj) -> set[str]:
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    return {re.match(r'pose\.bones\["(.+?)"\]', fc.data_path).group(1)
            for fc in addon.addon.action_io.iter_fcurves(strip.action) if fc.data_path.startswith("pose.bones")}


def add_bone(obj, name, head, tail, parent=None, deform=False):
    bpy.ops.object.mode_set(mode="EDIT")
    eb = obj.data.edit_bones
    bone = eb.new(name)
    bone.head, bone.tail = head, tail
    bone.parent = eb[parent] if parent else None
    bone.use_deform = deform
    bpy.ops.object.mode_set(mode="OBJECT")


def test_helpers_and_ik_targets_do_not_stop_the_run(empty_file, walk_path, addon):
    obj = import_bvh(walk_path, 1.0)
    add_bone(obj, "IK_hand.L", (0.5, -0.3, 1.0), (0.5, -0.3, 1.1))                       # unparented IK target
    add_bone(obj, "MCH-spine_helper", (0.0, 0.0, 1.2), (0.0, 0.1, 1.2), "mixamorig:Spine")  # a mechanism bone
    add_bone(obj, "Prop", (1.0, 0.0, 0.0), (1.0, 0.0, 0.2), deform=True)               # a lone deform prop
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}
    baked = baked_bones(addon, obj)
    assert "mixamorig:Hips" in baked and "mixamorig:LeftHand" in baked
    assert not baked & {"IK_hand.L", "MCH-spine_helper", "Prop"}


def two_skeletons_in_one_armature(walk_path):
    """Two imports of the walk joined into one armature (the second 2 m aside); the joined object."""
    first = import_bvh(walk_path, 1.0)
    second = import_bvh(walk_path, 1.0)
    second.location.x = 2.0
    for o in (first, second):
        o.select_set(True)
    bpy.context.view_layer.objects.active = first
    bpy.ops.object.join()
    return first


def test_two_skeletons_in_one_armature_are_named(empty_file, walk_path):
    two_skeletons_in_one_armature(walk_path)
    before = census()
    with pytest.raises(RuntimeError, match="2 separate skeletons") as info:
        bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40)
    text = str(info.value)
    print(text)
    assert "'mixamorig:Hips'" in text and "'mixamorig:Hips.001'" in text
    assert "P > Selection" in text and "Ctrl+P" in text and "untick Deform" in text
    assert census() == before


def test_a_bone_collection_picks_the_body(empty_file, walk_path, addon):
    """Of two skeletons in one armature, Advanced > Body Bones (a bone collection) picks the one to simulate."""
    first = two_skeletons_in_one_armature(walk_path)
    hero = first.data.collections.new("Hero")
    for bone in first.data.bones:
        if not bone.name.endswith(".001"):
            hero.assign(bone)
    first.stunt_double.body_collection = "Hero"
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}
    baked = baked_bones(addon, first)
    assert "mixamorig:Hips" in baked and not any(b.endswith(".001") for b in baked)
    first.stunt_double.body_collection = "Nobody"
    with pytest.raises(RuntimeError, match="'Hero'"):
        bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40)
