"""Bad input gets one clear report and changes nothing in the scene."""
from __future__ import annotations

import bpy
import pytest
import synth_bvh
from blend_helpers import census, import_bvh


def refuse(match: str, **kw) -> str:
    """Run Simulate Range expecting a refusal; returns Blender's error text."""
    before = census()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.stunt_double.simulate_range(**kw)
    text = str(info.value)
    print(text)
    assert match in text
    assert census() == before
    return text


@pytest.fixture
def clip_path(tmp_path):
    def make(units=1.0, motion="walk"):
        path = tmp_path / f"{motion}_{units:g}.bvh"
        synth_bvh.write_bvh(synth_bvh.generate(motion=motion, duration=2.0, fps=30, naming="mixamo", units=units), path)
        return path
    return make


def test_centimetre_import(empty_file, clip_path):
    import_bvh(clip_path(units=100.0), 1.0)
    refuse("Scale 0.01", frame_start=2, frame_end=40)


def test_non_uniform_scale(empty_file, clip_path):
    obj = import_bvh(clip_path(), 1.0)
    obj.scale = (1.0, 1.3, 1.0)
    refuse("non-uniform", frame_start=2, frame_end=40)


def test_zero_length_leaf_bone_gets_a_body(empty_file, clip_path, addon):
    """A leaf's size comes from anthropometry, not its tail (issue 11): a 0.3 mm bone no longer stops the run."""
    obj = import_bvh(clip_path(), 1.0)
    bpy.ops.object.mode_set(mode="EDIT")
    eb = obj.data.edit_bones
    bone = eb.new("TinyTwist")
    bone.head = (0.0, 0.0, 1.0)
    bone.tail = (0.0, 0.0, 1.0003)  # 0.3 mm: Blender keeps it
    bone.parent = eb["mixamorig:Spine"]
    bpy.ops.object.mode_set(mode="OBJECT")
    samples = addon.addon.rig.sample_rig(bpy.context.scene, obj, 2, 40)
    length = samples.skeleton.lengths[samples.skeleton.index["TinyTwist"]]
    assert 0.02 < length < 0.1
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}


def test_diverging_simulation(empty_file, clip_path):
    obj = import_bvh(clip_path(), 1.0)
    obj.stunt_double.gain_mode = "MANUAL"
    obj.stunt_double.joint_stiffness = 40.0
    obj.stunt_double.joint_damping = 0.0
    text = refuse("diverged at frame", frame_start=2, frame_end=40)
    assert "nothing was baked" in text


def test_no_animation(empty_file, clip_path):
    obj = import_bvh(clip_path(), 1.0)
    obj.animation_data.action = None
    refuse("no animation", frame_start=2, frame_end=40)


def test_not_an_armature(empty_file):
    bpy.ops.mesh.primitive_cube_add()
    refuse("not an armature", frame_start=1, frame_end=10)


def test_empty_and_outside_ranges(empty_file, clip_path):
    import_bvh(clip_path(), 1.0)
    refuse("end frame must come after", frame_start=30, frame_end=30)
    refuse("outside the animation", frame_start=10, frame_end=500)
