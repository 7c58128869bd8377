"""The hand-off into a next motion, through the add-on: placed where the figure ends, with no
teleport, no facing flip and no pose jump; cleared cleanly; reproduced bit for bit after reopening."""
from __future__ import annotations

import bpy
import numpy as np
import pytest
from blend_helpers import bone_heads, census, import_bvh

BANDAI = "bandai_namco_dataset1"
START, END, NEXT_FRAME = 2, 120, 40.0


def select(obj) -> None:
    for o in bpy.context.view_layer.objects:
        o.select_set(o is obj)
    bpy.context.view_layer.objects.active = obj


def root_frame(obj, bone: str, frame: int) -> np.ndarray:
    bpy.context.scene.frame_set(frame)
    return np.array(obj.matrix_world) @ np.array(obj.pose.bones[bone].matrix)


def heading_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Turn about world Z between two bone frames (the twist of the relative rotation)."""
    import mathutils
    rel = mathutils.Matrix((b[:3, :3] @ a[:3, :3].T).tolist()).to_quaternion()
    yaw = 2.0 * np.arctan2(rel.z, rel.w)
    return float(np.degrees(abs((yaw + np.pi) % (2 * np.pi) - np.pi)))


@pytest.fixture
def walk_into_run(empty_file, shared_data):
    folder = shared_data / "bvh" / BANDAI
    walk = import_bvh(folder / "dataset-1_walk_normal_001.bvh")
    run = import_bvh(folder / "dataset-1_run_active_001.bvh")
    select(walk)
    props = walk.stunt_double
    props.end_target = 'NEXT_MOTION'
    props.next_action = run.animation_data.action
    props.next_frame = NEXT_FRAME
    props.recover_frames = 15
    return walk, run


def test_hand_off_lands_where_the_figure_ends(walk_into_run, addon):
    walk, run = walk_into_run
    fingerprints = {a.name: addon.addon.action_io.action_fingerprint(a) for a in bpy.data.actions}
    assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    tracks = [t.name for t in walk.animation_data.nla_tracks]
    assert tracks == ["Stunt Double Capture", "Stunt Double Next", "Stunt Double"]
    strip = walk.animation_data.nla_tracks["Stunt Double Next"].strips[0]
    blend_out = walk.animation_data.nla_tracks["Stunt Double"].strips[0].blend_out
    assert strip.frame_start == pytest.approx(END - blend_out)
    assert strip.action_frame_start == pytest.approx(NEXT_FRAME - blend_out)
    hips = walk.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]["root_bone"]

    # Where the simulated figure ends: the result alone, its blend-out switched off for the reading.
    result = walk.animation_data.nla_tracks["Stunt Double"].strips[0]
    nxt = walk.animation_data.nla_tracks["Stunt Double Next"]
    nxt.mute, result.blend_out = True, 0.0
    sim_end = root_frame(walk, hips, END)
    nxt.mute, result.blend_out = False, blend_out
    # Where the next motion's strip starts, and what the animator sees there.
    played = root_frame(walk, hips, END)
    position_gap = float(np.linalg.norm(played[:3, 3] - sim_end[:3, 3]))
    heading_gap = heading_deg(sim_end, played)

    frames = np.arange(END - int(blend_out) - 10, END + 15)
    steps = np.linalg.norm(np.diff(bone_heads(walk, frames), axis=0), axis=2).max(axis=1)
    jump = steps.max()
    in_blend = steps[(frames[1:] >= END - blend_out) & (frames[1:] <= END + 1)].max()
    walk_track = walk.animation_data.nla_tracks["Stunt Double"]
    walk_track.mute, nxt.mute = True, True
    own_walk = np.linalg.norm(np.diff(bone_heads(walk, np.arange(START, END + 1)), axis=0), axis=2).max()
    walk_track.mute, nxt.mute = False, False
    own_run = np.linalg.norm(np.diff(bone_heads(run, np.arange(NEXT_FRAME - 20, NEXT_FRAME + 30)), axis=0),
                             axis=2).max()
    # The run starts far from where the walk ends and faces elsewhere: the alignment did real work.
    meta = nxt.strips[0].action["stunt_double"]
    print(f"hand-off walk -> run frame {NEXT_FRAME:g}: root gap {position_gap * 1000:.1f} mm, heading gap "
          f"{heading_gap:.2f} deg, largest per-frame bone move {jump * 1000:.1f} mm, in the blend "
          f"{in_blend * 1000:.1f} mm (walk's own "
          f"{own_walk * 1000:.1f} mm, run's own {own_run * 1000:.1f} mm); alignment turned "
          f"{meta['alignment_yaw_deg']:.1f} deg and moved {np.linalg.norm(meta['alignment_shift']):.2f} m")
    assert position_gap <= 0.02
    assert heading_gap <= 3.0
    assert jump <= max(own_walk, own_run) + 1e-6
    assert np.linalg.norm(meta["alignment_shift"]) > 0.1
    # Past the range the next motion plays on, then holds its last pose.
    assert np.linalg.norm(np.diff(bone_heads(walk, [END + 20, END + 21]), axis=0)) > 0.0
    # The originals are untouched.
    for name, fp in fingerprints.items():
        assert addon.addon.action_io.action_fingerprint(bpy.data.actions[name]) == fp


def test_clear_removes_the_next_motion_too(walk_into_run, addon):
    walk, _ = walk_into_run
    before = census()
    assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    assert bpy.ops.stunt_double.clear() == {"FINISHED"}
    assert census() == before


def test_hand_off_round_trip_is_bit_identical(walk_into_run, shared_data, addon, tmp_path):
    """Layers (one with a keyed weight) and a hand-off: reopened and re-simulated, the same bake."""
    walk, _ = walk_into_run
    punch = import_bvh(shared_data / "bvh" / BANDAI / "dataset-1_punch_normal_001.bvh")
    select(walk)
    bpy.ops.stunt_double.layer_add()
    bpy.ops.stunt_double.layer_add()
    layer = walk.stunt_double.layers[1]
    layer.action, layer.parts, layer.drives_root = punch.animation_data.action, {'ARM_L', 'ARM_R'}, False
    layer.weight = 0.2
    layer.keyframe_insert("weight", frame=30)
    layer.weight = 0.8
    layer.keyframe_insert("weight", frame=80)
    name = walk.name
    fp = addon.addon.action_io.action_fingerprint

    def bakes(obj):
        tracks = obj.animation_data.nla_tracks
        return fp(tracks["Stunt Double"].strips[0].action), fp(tracks["Stunt Double Next"].strips[0].action)
    assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    first = bakes(walk)
    path = tmp_path / "handoff.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    walk = bpy.data.objects[name]
    assert bakes(walk) == first
    select(walk)
    assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    assert bakes(walk) == first
    assert sum(1 for a in bpy.data.actions if a.get("stunt_double")) == 2  # no pile-up


@pytest.mark.parametrize("case", ["no action", "frame outside", "recover zero"])
def test_bad_hand_off_is_refused_and_changes_nothing(walk_into_run, case):
    walk, run = walk_into_run
    props = walk.stunt_double
    if case == "no action":
        props.next_action = None
        expected = "none is chosen"
    elif case == "frame outside":
        props.next_frame = 5000
        expected = "lies outside"
    else:
        props.recover_frames = 0
        expected = "Recover to at least"
    before = census()
    with pytest.raises(RuntimeError, match=expected):
        bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END)
    assert census() == before


def test_layers_and_hand_off_in_a_stunt_scene(walk_into_run, shared_data, addon):
    """With a collider in the scene the scene simulation runs: layers and the hand-off work there too."""
    import demo_scenes
    from test_layers import walk_legs_punch_arms
    walk, run = walk_into_run
    punch = import_bvh(shared_data / "bvh" / BANDAI / "dataset-1_punch_normal_001.bvh")
    select(walk)
    props = walk.stunt_double
    walk_legs_punch_arms(walk, punch)
    demo_scenes.add_box("FarWall", (0.2, 2.0, 1.0), (30.0, 0.0, 0.5))
    select(walk)
    assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    tracks = [t.name for t in walk.animation_data.nla_tracks]
    assert tracks == ["Stunt Double Capture", "Stunt Double Next", "Stunt Double"]
    meta = walk.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]
    assert meta["scene_run"] and list(meta["scene_characters"]) == [walk.name]  # a scene run, the walk in it
    assert list(meta["layers"]) == [props.layers[0].name, props.layers[1].name]
    assert meta["next_action"] == run.animation_data.action.name
    assert meta["mean_error_mm"] < 10.0


def test_cli_hands_off_into_a_next_action(walk_into_run, addon, tmp_path, capsys):
    import importlib
    from test_ui_operators import _assert_cli_error
    walk, run = walk_into_run
    walk.stunt_double.end_target = 'CAPTURE'  # the flags alone ask for the hand-off
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    out = tmp_path / "cli_handoff.blend"
    base = ["simulate", "--armature", walk.name, "--start", str(START), "--end", str(END), "--output", str(out)]
    _assert_cli_error(cli, capsys, base + ["--next-action", "Nope"], 2, "no such action")
    _assert_cli_error(cli, capsys, base + ["--next-frame", "3"], 2, "--next-frame needs --next-action")
    _assert_cli_error(cli, capsys, base + ["--next-action", run.animation_data.action.name, "--next-frame", "900"],
                      2, "lies outside")  # a bad argument (issue 12), checked before anything runs
    assert walk.stunt_double.end_target == 'CAPTURE'  # nothing stored on failure
    name = walk.name
    assert cli.main(base + ["--next-action", run.animation_data.action.name, "--next-frame", "40"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    walk = bpy.data.objects[name]
    assert walk.stunt_double.end_target == 'NEXT_MOTION' and walk.stunt_double.next_frame == 40.0
    assert "Stunt Double Next" in walk.animation_data.nla_tracks
