"""Controller layers through the add-on: per-body-part motions from two real clips, the
single-layer identity with the core, and bad layer settings."""
from __future__ import annotations

import importlib

import bpy
import numpy as np
import pytest
from blend_helpers import census, import_bvh

BANDAI = "bandai_namco_dataset1"


def local_rotations(obj, frames) -> np.ndarray:
    """Evaluated bone rotations relative to the parent's pose frame, (F, nb, 3, 3)."""
    scene = bpy.context.scene
    keep = scene.frame_current
    bones = list(obj.pose.bones)
    parent = [bones.index(pb.parent) if pb.parent else -1 for pb in bones]
    out = np.empty((len(frames), len(bones), 3, 3))
    buf = np.empty(len(bones) * 16)
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        obj.pose.bones.foreach_get("matrix", buf)
        m = buf.reshape(-1, 4, 4).transpose(0, 2, 1)
        for b, p in enumerate(parent):
            rel = m[b] if p < 0 else np.linalg.inv(m[p]) @ m[b]
            out[i, b] = rel[:3, :3] / np.linalg.norm(rel[:3, :3], axis=0)
    scene.frame_set(keep)
    return out


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c = np.einsum("...ij,...ij->...", a, b)
    return np.degrees(np.arccos(np.clip((c - 1.0) / 2.0, -1.0, 1.0)))


def select(obj) -> None:
    for o in bpy.context.view_layer.objects:
        o.select_set(o is obj)
    bpy.context.view_layer.objects.active = obj


def walk_legs_punch_arms(walk, punch, arm_parts=frozenset({'ARM_L', 'ARM_R'})):
    """Two layers on the active ``walk``: legs, spine and head from its own animation, arms from the punch."""
    assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
    assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
    legs, arms = walk.stunt_double.layers
    legs.parts = {'LEG_L', 'LEG_R', 'SPINE', 'HEAD'}
    arms.action, arms.parts, arms.drives_root = punch.animation_data.action, set(arm_parts), False
    return legs, arms


def part_masks(addon, obj) -> tuple[np.ndarray, np.ndarray]:
    body_parts = importlib.import_module(addon.__name__ + ".sim.body_parts")
    names = tuple(pb.name for pb in obj.pose.bones)
    parents = np.array([names.index(pb.parent.name) if pb.parent else -1 for pb in obj.pose.bones])
    heads = np.array([obj.matrix_world @ b.head_local for b in obj.data.bones])
    groups = body_parts.bone_groups(body_parts.recognise(names, parents, heads), names)
    legs = np.array([g.startswith("leg") for g in groups]) & (parents >= 0)
    arms = np.array([g.startswith("arm") for g in groups])
    return legs, arms


def test_legs_from_a_walk_and_arms_from_a_punch(empty_file, shared_data, addon):
    """Leg joints track clip A, arm joints clip B (both real Bandai clips), each within 5 deg mean."""
    folder = shared_data / "bvh" / BANDAI
    walk = import_bvh(folder / "dataset-1_walk_normal_001.bvh")
    punch = import_bvh(folder / "dataset-1_punch_normal_001.bvh")
    select(walk)
    props = walk.stunt_double
    legs_layer, arms_layer = walk_legs_punch_arms(walk, punch)
    start, end = 2, 150
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    frames = np.arange(start + int(props.blend_in) + 1, end - int(props.blend_out))
    baked = local_rotations(walk, frames)
    track = walk.animation_data.nla_tracks["Stunt Double"]
    track.mute = True
    walk_capture = local_rotations(walk, frames)
    track.mute = False
    punch_capture = local_rotations(punch, frames)
    legs, arms = part_masks(addon, walk)
    figures = {
        "legs vs walk": angle_deg(baked[:, legs], walk_capture[:, legs]).mean(),
        "legs vs punch": angle_deg(baked[:, legs], punch_capture[:, legs]).mean(),
        "arms vs punch": angle_deg(baked[:, arms], punch_capture[:, arms]).mean(),
        "arms vs walk": angle_deg(baked[:, arms], walk_capture[:, arms]).mean(),
    }
    print("per-part layers, mean joint angle error (deg): "
          + ", ".join(f"{k} {v:.2f}" for k, v in figures.items()))
    assert figures["legs vs walk"] < 5.0 and figures["arms vs punch"] < 5.0
    assert figures["legs vs punch"] > 4 * figures["legs vs walk"]
    assert figures["arms vs walk"] > 4 * figures["arms vs punch"]
    # The stand-in that sampled the punch is gone, and the punch action is untouched.
    assert not [o.name for o in bpy.data.objects if "stunt_double_sampler" in o.name]
    assert walk.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]["layers"] == [
        legs_layer.name, arms_layer.name]


def test_one_layer_at_weight_one_bakes_exactly_like_no_layers(empty_file, shared_data, addon):
    walk = import_bvh(shared_data / "bvh" / BANDAI / "dataset-1_walk_normal_001.bvh")
    action_io = addon.addon.action_io
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=80) == {"FINISHED"}
    plain = action_io.action_fingerprint(walk.animation_data.nla_tracks["Stunt Double"].strips[0].action)
    assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
    assert walk.stunt_double.layers[0].source == 'EVALUATED' and walk.stunt_double.layers[0].weight == 1.0
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=80) == {"FINISHED"}
    layered = action_io.action_fingerprint(walk.animation_data.nla_tracks["Stunt Double"].strips[0].action)
    assert layered == plain


def test_an_animated_weight_crossfades_between_layers(empty_file, shared_data, addon):
    folder = shared_data / "bvh" / BANDAI
    walk = import_bvh(folder / "dataset-1_walk_normal_001.bvh")
    punch = import_bvh(folder / "dataset-1_punch_normal_001.bvh")
    select(walk)
    props = walk.stunt_double
    walk_legs_punch_arms(walk, punch)
    props.layers[1].weight = 0.0
    props.layers[1].keyframe_insert("weight", frame=60)
    props.layers[1].weight = 1.0
    props.layers[1].keyframe_insert("weight", frame=90)
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=140) == {"FINISHED"}
    early, late = np.arange(20, 55), np.arange(100, 130)
    _, arms = part_masks(addon, walk)
    baked_early, baked_late = local_rotations(walk, early)[:, arms], local_rotations(walk, late)[:, arms]
    track = walk.animation_data.nla_tracks["Stunt Double"]
    track.mute = True
    walk_early = local_rotations(walk, early)[:, arms]
    track.mute = False
    punch_late = local_rotations(punch, late)[:, arms]
    # The arms are no layer's but the punch's: at weight 0 they fall back to every layer by weight (the walk).
    assert angle_deg(baked_early, walk_early).mean() < 5.0
    assert angle_deg(baked_late, punch_late).mean() < 5.0


@pytest.mark.parametrize("case", ["no action", "unknown collection", "foreign action", "all muted weights"])
def test_bad_layers_are_refused_and_change_nothing(empty_file, shared_data, addon, case):
    walk = import_bvh(shared_data / "bvh" / BANDAI / "dataset-1_walk_normal_001.bvh")
    props = walk.stunt_double
    bpy.ops.stunt_double.layer_add()
    bpy.ops.stunt_double.layer_add()
    expected = {"no action": "has no action", "unknown collection": "bone collection",
                "foreign action": "animates none of the bones", "all muted weights": "weight 0 at frame"}[case]
    if case == "unknown collection":
        if not hasattr(walk.data, "collections"):
            pytest.skip("bone collections are Blender 4.0+")
        props.layers[1].source = 'EVALUATED'
        props.layers[1].bone_collection = "Nope"
    elif case == "foreign action":
        empty = bpy.data.objects.new("Prop", None)
        bpy.context.scene.collection.objects.link(empty)
        empty.keyframe_insert("location", frame=1)
        props.layers[1].action = empty.animation_data.action
    elif case == "all muted weights":
        props.layers[0].weight = 0.0
        props.layers[1].source = 'EVALUATED'
        props.layers[1].weight = 0.0
    before = census()
    select(walk)
    with pytest.raises(RuntimeError, match=expected):
        bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=60)
    assert census() == before


@pytest.mark.parametrize("source", ["EVALUATED", "ACTION"])
def test_offset_and_speed_retime_a_layer(empty_file, shared_data, addon, source):
    """A layer at offset 10 and half speed: at frame f the figure plays the capture's frame
    start + 10 + (f - start) / 2."""
    walk = import_bvh(shared_data / "bvh" / BANDAI / "dataset-1_walk_normal_001.bvh")
    props = walk.stunt_double
    bpy.ops.stunt_double.layer_add()
    layer = props.layers[0]
    layer.source = source
    layer.action = walk.animation_data.action
    layer.frame_offset, layer.speed = 10.0, 0.5
    start, end = 2, 120
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    frames = np.arange(start + 8, end - 8, 2)  # even offsets land on whole source frames
    baked = local_rotations(walk, frames)
    track = walk.animation_data.nla_tracks["Stunt Double"]
    track.mute = True
    retimed = local_rotations(walk, start + 10 + (frames - start) // 2)
    as_is = local_rotations(walk, frames)
    track.mute = False
    legs, arms = part_masks(addon, walk)
    moving = legs | arms
    err, plain = angle_deg(baked[:, moving], retimed[:, moving]).mean(), angle_deg(baked[:, moving], as_is[:, moving]).mean()
    print(f"{source} layer, offset 10, speed 0.5: {err:.2f} deg from the retimed capture, {plain:.2f} from the capture")
    assert err < 3.0 and plain > 3 * err


def test_a_layer_past_its_action_holds_the_end_pose(empty_file, shared_data, addon):
    """Offset far past the action's end: the layer holds the action's last pose over the whole range."""
    folder = shared_data / "bvh" / BANDAI
    walk = import_bvh(folder / "dataset-1_walk_normal_001.bvh")
    punch = import_bvh(folder / "dataset-1_punch_normal_001.bvh")
    select(walk)
    _, layer = walk_legs_punch_arms(walk, punch)
    layer.frame_offset = 5000.0
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=90) == {"FINISHED"}
    _, arms = part_masks(addon, walk)
    baked = local_rotations(walk, np.arange(20, 80, 10))[:, arms]
    last = int(punch.animation_data.action.frame_range[1])
    held = local_rotations(punch, [last])[:, arms]
    err = angle_deg(baked, np.repeat(held, len(baked), axis=0)).mean()
    print(f"layer 5000 frames past its action: arms {err:.2f} deg from the action's last pose")
    assert err < 5.0


def test_layers_panel_draws_the_stack_and_the_hand_off(empty_file, shared_data, addon):
    from test_ui_operators import _draw, _Layout
    walk = import_bvh(shared_data / "bvh" / BANDAI / "dataset-1_walk_normal_001.bvh")
    log = _draw("STUNT_DOUBLE_PT_layers")
    labels = [x[1] for x in log if x[0] == "label"]
    assert not any(x.startswith("Stunt Double:") for x in labels), labels  # no swallowed exception
    assert "No layers: the figure tracks its animation" in labels
    assert ("operator", "stunt_double.layer_add") in log and ("prop", "end_target") in log
    bpy.ops.stunt_double.layer_add()
    bpy.ops.stunt_double.layer_add()
    walk.stunt_double.end_target = 'NEXT_MOTION'
    log = _draw("STUNT_DOUBLE_PT_layers")
    props = {x[1] for x in log if x[0] == "prop"}
    assert {"source", "action", "weight", "gain_scale", "frame_offset", "speed", "drives_root", "parts",
            "next_action", "next_frame", "recover_frames"} <= props, props
    for operator in ("stunt_double.layer_remove", "stunt_double.layer_move"):
        assert ("operator", operator) in log
    row = []
    ul = bpy.types.STUNT_DOUBLE_UL_layers
    item = walk.stunt_double.layers[1]
    ul.draw_item(None, bpy.context, _Layout(row), walk.stunt_double, item, 0, walk.stunt_double, "layers_index", 1, 0)
    assert ("label", "(no action)") in row and ("prop", "weight") in row
    # Reordering and removing through the operators.
    walk.stunt_double.layers_index = 1
    assert bpy.ops.stunt_double.layer_move(direction='UP') == {"FINISHED"}
    assert walk.stunt_double.layers[0].name == "Layer 2" and walk.stunt_double.layers_index == 0
    assert bpy.ops.stunt_double.layer_remove() == {"FINISHED"}
    assert [l.name for l in walk.stunt_double.layers] == ["Animation"]


def test_a_bone_collection_masks_a_layer(empty_file, shared_data, addon):
    folder = shared_data / "bvh" / BANDAI
    walk = import_bvh(folder / "dataset-1_walk_normal_001.bvh")
    if not hasattr(walk.data, "collections"):
        pytest.skip("bone collections are Blender 4.0+")
    punch = import_bvh(folder / "dataset-1_punch_normal_001.bvh")
    select(walk)
    _, arms = part_masks(addon, walk)
    names = [pb.name for pb in walk.pose.bones]
    collection = walk.data.collections.new("Punching arms")
    for i in range(len(names)):
        if arms[i]:
            collection.assign(walk.data.bones[names[i]])
    _, layer = walk_legs_punch_arms(walk, punch, arm_parts=())
    layer.bone_collection = "Punching arms"
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=90) == {"FINISHED"}
    frames = np.arange(10, 80, 5)
    baked = local_rotations(walk, frames)[:, arms]
    assert angle_deg(baked, local_rotations(punch, frames)[:, arms]).mean() < 5.0
