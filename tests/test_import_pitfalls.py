"""Importer pitfalls become help, not silence (issue 11): wrong units get the right factor, a 6 m figure is
accepted, a capture on its side and the BVH importer's 24 fps / 1-250 defaults are noted in the run
summary and the panel."""
from __future__ import annotations

import math

import bpy
import pytest
import synth_bvh
from blend_helpers import DATA, census, import_bvh

INCH = 1 / 0.0254  # BVH units per metre of a file in inches


def write_clip(tmp_path, units=1.0, height=1.75, motion="walk"):
    path = tmp_path / f"{motion}_{units:g}_{height:g}.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion=motion, duration=2.0, fps=30, naming="mixamo", units=units,
                                           height=height), path)
    return path


def notes(obj) -> list[str]:
    return [n for n in obj.stunt_double.last_notes.split("\n") if n]


def test_inch_bvh_gets_the_inch_factor(empty_file, tmp_path):
    import_bvh(write_clip(tmp_path, units=INCH), 1.0)
    before = census()
    with pytest.raises(RuntimeError, match="Scale 0.0254") as info:
        bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40)
    print(info.value)
    assert "inches" in str(info.value)
    assert census() == before


def test_inch_bvh_read_as_centimetres_is_noted(empty_file, tmp_path):
    """An inch file imported at the centimetre factor makes a 0.69 m, 70 kg figure: it runs, with a note."""
    obj = import_bvh(write_clip(tmp_path, units=INCH), 0.01)
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}
    print(notes(obj))
    assert any("Scale 0.0254" in n for n in notes(obj))


def test_six_metre_figure_is_accepted(empty_file, tmp_path):
    obj = import_bvh(write_clip(tmp_path, height=6.0), 1.0)
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    error = strip.action["stunt_double"]["mean_error_mm"]
    print(f"6 m figure: tracking error mean {error:.1f} mm")
    assert error < 0.01 * 6000  # within 1 % of its height, as 10 mm is for a person
    assert notes(obj) == []


def test_capture_on_its_side_is_noted(empty_file, tmp_path):
    obj = import_bvh(write_clip(tmp_path), 1.0)
    obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)  # a Y-up file read as Z-up
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}
    print(notes(obj))
    assert any("lies on its side" in n and "up axis" in n for n in notes(obj))
    upright = import_bvh(write_clip(tmp_path), 1.0)
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=40) == {"FINISHED"}
    assert notes(upright) == []


def test_bvh_importer_defaults_are_noted(empty_file, shared_data):
    """Blender's BVH importer leaves the scene at 24 fps and 1-250: a 120 fps, 1102-frame clip then plays
    at a fifth of its speed, and the default range covers a fifth of it. Both are said."""
    bpy.ops.import_anim.bvh(filepath=str(shared_data / "bvh/cmu_cgspeed_3dsmax/131_03.bvh"), global_scale=0.056444)
    obj = bpy.context.object
    scene = bpy.context.scene
    assert (scene.render.fps, scene.frame_start, scene.frame_end) == (24, 1, 250)
    assert bpy.ops.stunt_double.simulate_range() == {"FINISHED"}
    found = notes(obj)
    print(found)
    assert any("ends at frame 250" in n and "1102" in n for n in found)
    assert any("very slow at the scene's 24 fps" in n and "Update Scene FPS" in n for n in found)
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    assert "Update Scene FPS" in strip.action["stunt_double"]["notes"]


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data missing")
def test_the_shared_clips_imported_right_get_no_notes(empty_file, shared_data, addon):
    """No false alarms on a correctly imported real clip."""
    obj = import_bvh(shared_data / "bvh/cmu_cgspeed_motionbuilder/02_01.bvh")
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=120) == {"FINISHED"}
    assert notes(obj) == []


@pytest.mark.parametrize("tilt", [0.0, 90.0])
def test_one_recognition_serves_the_notes_and_the_segments(empty_file, tmp_path, addon, tilt):
    """The sampler recognises the bones and measures the figure once; notes and segment ends are what
    recognising and measuring anew, as each once did on its own, gives (a tilted capture: notes to compare)."""
    import numpy as np
    sim = addon.sim
    rig, import_checks = addon.addon.rig, addon.addon.import_checks
    obj = import_bvh(write_clip(tmp_path, motion="run"), 1.0)
    obj.rotation_euler = (math.radians(tilt), 0.0, 0.0)
    scene = bpy.context.scene
    samples = rig.sample_rig(scene, obj, 2, 40)
    sk = samples.skeleton
    parts = sim.body_parts.recognise(sk.names, sk.parents, samples.world_heads[0])
    height = float(np.max(np.ptp(samples.world_heads, axis=1))) + sim.anthropometry.HEAD_TOP
    _, animation_end = rig.animation_range(obj)
    assert samples.notes == import_checks.notes(scene, obj, samples, animation_end, parts, height)
    assert bool(samples.notes) == bool(tilt)
    rest_world = samples.object_matrices[0] @ samples.rest_local[samples.sim_bones]
    lengths = [obj.data.bones[samples.bone_names[b]].length for b in samples.sim_bones]
    bone_tails = np.einsum("nij,nj->ni", rest_world, [[0.0, v, 0.0, 1.0] for v in lengths])[:, :3]
    tails = sim.segments.segment_ends(rest_world[:, :3, 3], sk.parents, bone_tails, parts, height)
    np.testing.assert_array_equal(sk.tails, tails)
