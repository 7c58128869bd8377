"""Stunt-scene set-up mistakes get one clear report and change nothing in the scene."""
from __future__ import annotations

import bpy
import demo_scenes
import pytest
from blend_helpers import census


def refuse(built, match: str) -> str:
    demo_scenes.select(built.armature)
    before = census()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.stunt_double.simulate_range(frame_start=built.start, frame_end=built.end)
    text = str(info.value)
    print(text)
    assert match in text
    assert census() == before
    return text


def test_flat_collider(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    built.props["Obstacle"].scale = (1.2, 0.3, 0.0)
    refuse(built, "zero scale")


def test_flat_mesh(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    mesh = bpy.data.meshes.new("Sheet")
    mesh.from_pydata([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [], [(0, 1, 2, 3)])
    sheet = bpy.data.objects.new("Sheet", mesh)
    bpy.context.scene.collection.objects.link(sheet)
    sheet.location = (0, 0, 2)
    sheet.stunt_double_collider.role = 'STATIC'
    refuse(built, "'Sheet' is flat along its local Z")


def test_kinematic_without_animation(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    built.props["Obstacle"].stunt_double_collider.role = 'KINEMATIC'
    refuse(built, "kinematic collider 'Obstacle' does not move")


def test_impulse_on_a_missing_bone(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    item = built.armature.stunt_double.impulses.add()
    item.frame, item.bone = 20.0, "Tail"
    refuse(built, "targets bone 'Tail', which 'Walker' does not have")


def test_impulse_outside_the_range(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    item = built.armature.stunt_double.impulses.add()
    item.frame, item.bone = 500.0, "Head"
    refuse(built, "lies outside the simulated range")


def test_impulse_without_direction(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    item = built.armature.stunt_double.impulses.add()
    item.frame, item.bone, item.direction = 20.0, "Head", (0.0, 0.0, 0.0)
    refuse(built, "zero vector")


def test_figure_starts_inside_a_collider(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    built.props["Obstacle"].location = (0.0, 4.0, 0.25)  # where the walker stands at the first frame
    refuse(built, "starts")


def test_other_armature_outside_its_animation(empty_file, shared_data):
    built = demo_scenes.scene_kick(shared_data)
    built.others[0].animation_data.nla_tracks["Idle"].strips[0].scale = 1.0  # ends at frame 40
    refuse(built, "outside the animation of 'Receiver'")


def test_impulse_direction_from_an_empty(empty_file, shared_data):
    """Not bad input: an Empty's +Z gives the direction, and the run bakes."""
    built = demo_scenes.scene_obstacle(shared_data)
    empty = bpy.data.objects.new("Arrow", None)
    empty.empty_display_type = 'SINGLE_ARROW'
    bpy.context.scene.collection.objects.link(empty)
    empty.rotation_euler = (1.5708, 0.0, 0.0)  # +Z -> -Y
    item = built.armature.stunt_double.impulses.add()
    item.frame, item.bone, item.direction_object, item.magnitude = 20.0, "Chest", empty, 40.0
    demo_scenes.select(built.armature)
    assert bpy.ops.stunt_double.simulate_range(frame_start=built.start, frame_end=built.end) == {'FINISHED'}


def test_impulse_list_operators_and_panels(empty_file, shared_data):
    built = demo_scenes.scene_obstacle(shared_data)
    obj = built.armature
    demo_scenes.select(obj)
    assert bpy.ops.stunt_double.impulse_add() == {'FINISHED'}
    assert bpy.ops.stunt_double.impulse_add() == {'FINISHED'}
    props = obj.stunt_double
    assert len(props.impulses) == 2 and props.impulses_index == 1
    assert props.impulses[0].bone in obj.data.bones and props.impulses[0].magnitude == 150.0
    assert bpy.ops.stunt_double.impulse_remove() == {'FINISHED'}
    assert len(props.impulses) == 1
    assert hasattr(bpy.types, "STUNT_DOUBLE_PT_collider") and hasattr(bpy.types, "STUNT_DOUBLE_PT_impulses")
    assert bpy.context.scene.stunt_double_scene.ground == 'CAPTURE'
    assert built.props["Obstacle"].stunt_double_collider.role == 'STATIC'
