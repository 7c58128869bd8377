"""Physics, not playback: take the servos away and the double falls."""
from __future__ import annotations

import bpy
import pytest
import synth_bvh
from blend_helpers import bone_heads, clip_range, import_bvh


def run(obj, start, end, **props):
    for k, v in props.items():
        setattr(obj.stunt_double, k, v)
    obj.stunt_double.blend_out = 0.0  # the last frame is pure simulation
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    meta = obj.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"].to_dict()
    return meta


def root_height(obj, frame, floor):
    hips = obj.pose.bones[obj.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]["root_bone"]]
    heads = bone_heads(obj, [frame])[0]
    return heads[list(obj.pose.bones).index(hips), 2] - floor


@pytest.fixture(params=["bandai_namco_dataset1/dataset-1_walk_normal_001.bvh",
                        "bandai_namco_dataset1/dataset-1_run_active_001.bvh", "generated-run"])
def moving_clip(request, empty_file, tmp_path):
    if request.param == "generated-run":
        path = tmp_path / "run.bvh"
        synth_bvh.write_bvh(synth_bvh.generate(motion="run", duration=3.0, fps=30, naming="cmu"), path)
        return import_bvh(path, 1.0)
    from blend_helpers import DATA
    if not DATA.is_dir():
        pytest.skip("shared data missing")
    return import_bvh(DATA / "bvh" / request.param)


def test_without_root_actuator_the_figure_falls(moving_clip):
    obj = moving_clip
    start, end = clip_range(obj)
    end = min(end, start + int(2.0 * bpy.context.scene.render.fps))
    meta = run(obj, start, end, use_root_actuator=False)
    h0, h1 = meta["root_height_start"], meta["root_height_end"]
    blender_h1 = root_height(obj, end, meta["floor_height"])
    print(f"root height {h0:.3f} m -> {h1:.3f} m (Blender plays {blender_h1:.3f} m)")
    assert h1 < 0.5 * h0
    assert abs(blender_h1 - h1) < 0.02


def test_limp_figure_collapses(moving_clip):
    obj = moving_clip
    start, end = clip_range(obj)
    end = min(end, start + int(2.0 * bpy.context.scene.render.fps))
    meta = run(obj, start, end, joint_strength=0.0)
    print(f"limp: root height {meta['root_height_start']:.3f} m -> {meta['root_height_end']:.3f} m, "
          f"mean error {meta['mean_error_mm']:.0f} mm")
    assert meta["root_height_end"] < 0.5 * meta["root_height_start"]
    assert meta["mean_error_mm"] > 100.0
