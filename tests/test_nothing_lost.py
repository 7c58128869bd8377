"""Issue 12: nothing the user made is lost, the capture plays exactly as before outside the range, and every
refusal comes before anything is sampled or written, in the user's words.

Every test drives the installed add-on through its operators or its CLI on a synthetic walk."""
from __future__ import annotations

import importlib
import math
import os

import bpy
import numpy as np
import pytest
import synth_bvh
from blend_helpers import census, import_bvh

START, END = 10, 40


@pytest.fixture
def walk(empty_file, tmp_path):
    path = tmp_path / "walk.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=2.0, fps=30, naming="mixamo"), path)
    obj = import_bvh(path, 1.0)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 61
    scene.frame_set(5)
    return obj


@pytest.fixture
def mod(addon):
    return lambda name: importlib.import_module(f"{addon.__name__}.addon.{name}")


def simulate(start=START, end=END):
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}


def clear():
    return bpy.ops.stunt_double.clear()


def refuse(match: str, start=START, end=END) -> str:
    before = census()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end)
    text = str(info.value)
    print(text)
    assert match in text, text
    assert "Traceback" not in text
    assert census() == before
    return text


def poses(obj, frames) -> np.ndarray:
    """Armature-space pose matrices of every bone at ``frames`` (F, nb, 16), Blender's own evaluation."""
    scene = bpy.context.scene
    keep = scene.frame_current
    n = len(obj.pose.bones)
    out = np.empty((len(frames), n * 16))
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        obj.pose.bones.foreach_get("matrix", out[i])
    scene.frame_set(keep)
    return out


OUTSIDE = [-30, -3, 0, 1, 2, 5, 9, 41, 45, 55, 61, 64, 90, 200]


def tracks(obj) -> list[tuple[str, list[str]]]:
    return [(t.name, [s.name for s in t.strips]) for t in obj.animation_data.nla_tracks]


def user_action(obj, name="UserPose", bone="mixamorig:Hips", frame=3.0):
    """An action of the user's own keying one bone."""
    act = bpy.data.actions.new(name)
    keep = obj.animation_data.action
    obj.animation_data.action = act
    obj.pose.bones[bone].keyframe_insert("location", frame=frame)
    obj.animation_data.action = keep
    act.use_fake_user = False
    return act


def reload(tmp_path):
    path = str(tmp_path / "saved.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)


# Data lost ---------------------------------------------------------------------------------------------

def test_clear_keeps_an_action_keyed_after_the_bake(walk, tmp_path):
    capture = walk.animation_data.action
    simulate()
    assert walk.animation_data.action is None
    pb = walk.pose.bones["mixamorig:Spine"]
    pb.rotation_mode = pb.rotation_mode
    assert pb.keyframe_insert(pb.rotation_mode == 'QUATERNION' and "rotation_quaternion" or "rotation_euler",
                              frame=20)
    new = walk.animation_data.action
    assert new is not None and new != capture
    new_name, capture_name = new.name, capture.name
    assert clear() == {"FINISHED"}
    assert walk.animation_data.action == new  # the user's newer work stays in place
    assert any(s.action == capture for t in walk.animation_data.nla_tracks for s in t.strips)
    reload(tmp_path)
    assert new_name in bpy.data.actions and capture_name in bpy.data.actions
    assert bpy.data.objects["walk"].animation_data.action.name == new_name


def test_clear_keeps_an_action_assigned_after_the_bake(walk, tmp_path):
    simulate()
    other = user_action(walk, "Assigned")
    walk.animation_data.action = other
    assert clear() == {"FINISHED"}
    assert walk.animation_data.action == other
    reload(tmp_path)
    assert "Assigned" in bpy.data.actions and bpy.data.actions["Assigned"].users > 0


def test_user_strips_on_the_result_track_survive(walk, mod):
    simulate()
    result = mod("bake").find_track(walk)
    mine = user_action(walk, "MyStrip")
    strip = result.strips.new("My strip", 100, mine)
    strip.extrapolation = 'NOTHING'  # a strip of the user's after the range (a held one would cover the result)
    simulate()
    assert any(s.name == "My strip" for t in walk.animation_data.nla_tracks for s in t.strips)
    assert clear() == {"FINISHED"}
    assert [s.name for t in walk.animation_data.nla_tracks for s in t.strips] == ["My strip"]
    assert bpy.data.actions["MyStrip"].users == 1


def test_user_track_named_stunt_double_survives(walk):
    mine = user_action(walk, "Mine")
    t = walk.animation_data.nla_tracks.new()
    t.name = "Stunt Double"
    t.strips.new("Mine", 200, mine)
    simulate()
    simulate()
    assert clear() == {"FINISHED"}
    assert tracks(walk) == [("Stunt Double", ["Mine"])]
    assert walk.animation_data.action is not None


def test_unkeyed_deform_bone_is_never_keyed(walk, mod):
    bpy.ops.object.mode_set(mode="EDIT")
    eb = walk.data.edit_bones
    bone = eb.new("Pouch")
    bone.head, bone.tail = (0.1, 0.0, 1.0), (0.1, 0.12, 1.0)
    bone.parent = eb["mixamorig:Spine"]
    bpy.ops.object.mode_set(mode="OBJECT")
    simulate()
    first = walk.stunt_double.last_mean_error
    result = mod("bake").result_strip(walk).action
    assert not [fc for fc in mod("action_io").iter_fcurves(result) if '"Pouch"' in fc.data_path]
    assert clear() == {"FINISHED"}
    bpy.context.scene.frame_set(20)
    assert np.allclose(np.array(walk.pose.bones["Pouch"].matrix_basis), np.eye(4))
    simulate()
    assert walk.stunt_double.last_mean_error == pytest.approx(first, abs=1e-9)


def test_edited_result_is_kept_on_resimulate_and_clear(walk, mod, capsys):
    simulate()
    action = mod("bake").result_strip(walk).action
    name = action.name
    fc = mod("action_io").iter_fcurves(action)[0]
    fc.keyframe_points[5].co.y += 0.5
    simulate()
    kept = bpy.data.actions.get(f"{name} (edited)")
    assert kept is not None and kept.use_fake_user
    assert kept.get("stunt_double") is None
    assert mod("action_io").iter_fcurves(kept)[0].keyframe_points[5].co.y == pytest.approx(fc.keyframe_points[5].co.y)
    # Edited again, then Clear: kept too.
    action = mod("bake").result_strip(walk).action
    mod("action_io").iter_fcurves(action)[0].keyframe_points[3].co.y += 0.5
    second = action.name
    assert clear() == {"FINISHED"}
    assert f"{second} (edited)" in bpy.data.actions


def test_unedited_result_survives_reload_as_unedited(walk, mod, tmp_path):
    simulate()
    reload(tmp_path)
    obj = bpy.data.objects["walk"]
    bpy.context.view_layer.objects.active = obj
    assert not mod("tracks").is_edited(obj, "result")
    before = len(bpy.data.actions)
    simulate()
    assert len(bpy.data.actions) == before  # the old result went, nothing kept


def _frame_set_rig(obj):
    """A bone constraint: sampling now steps frames."""
    c = obj.pose.bones["mixamorig:Head"].constraints.new("COPY_SCALE")
    c.target = obj
    c.subtarget = "mixamorig:Hips"


def _pending_edit(obj):
    pb = obj.pose.bones["mixamorig:LeftArm"]
    pb.rotation_mode = pb.rotation_mode
    attr = "rotation_quaternion" if pb.rotation_mode == 'QUATERNION' else "rotation_euler"
    value = list(getattr(pb, attr))
    value[1] += 0.7
    setattr(pb, attr, value)
    return lambda: np.array(getattr(obj.pose.bones["mixamorig:LeftArm"], attr)), np.array(value)


def test_pending_edit_survives_simulate_refusal_and_export(walk, tmp_path):
    _frame_set_rig(walk)
    read, value = _pending_edit(walk)
    simulate()
    assert np.allclose(read(), value)
    item = walk.stunt_double.impulses.add()
    item.frame, item.bone = 20.0, "mixamorig:LeftHand"
    walk.data.bones["mixamorig:LeftHand"].use_deform = False  # refused after sampling: not simulated
    with pytest.raises(RuntimeError, match="not simulated"):
        bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END)
    assert np.allclose(read(), value)
    walk.stunt_double.impulses.clear()
    walk.data.bones["mixamorig:LeftHand"].use_deform = True
    assert bpy.ops.stunt_double.export_mjcf(filepath=str(tmp_path / "h.xml")) == {"FINISHED"}
    assert np.allclose(read(), value)


def test_pending_edit_survives_render_preview(walk, tmp_path):
    simulate()
    read, value = _pending_edit(walk)
    assert bpy.ops.stunt_double.render_preview(filepath=str(tmp_path / "p.png"), frames=2, resolution_x=64,
                                               resolution_y=64) == {"FINISHED"}
    assert np.allclose(read(), value)


def test_user_track_named_capture_is_not_taken_for_the_capture(walk):
    capture = walk.animation_data.action
    mine = user_action(walk, "Theirs")
    t = walk.animation_data.nla_tracks.new()
    t.name = "Stunt Double Capture"
    t.strips.new("Theirs", 300, mine)
    simulate()
    assert clear() == {"FINISHED"}
    assert walk.animation_data.action == capture
    assert tracks(walk) == [("Stunt Double Capture", ["Theirs"])]


# Silent wrong results ------------------------------------------------------------------------------------

def test_rest_position_is_refused(walk):
    walk.data.pose_position = 'REST'
    refuse("Rest Position")


def test_nla_off_is_refused(walk):
    walk.animation_data.use_nla = False
    refuse("NLA of 'walk' is switched off")


def _playback_unchanged(obj, frames=OUTSIDE):
    before = poses(obj, frames)
    simulate()
    during = poses(obj, frames)
    assert clear() == {"FINISHED"}
    after = poses(obj, frames)
    assert np.abs(during - before).max() < 1e-6
    assert np.abs(after - before).max() < 1e-6


def _shift_keys(action, mod, dx):
    for fc in mod("action_io").iter_fcurves(action):
        for k in fc.keyframe_points:
            k.co.x += dx
            k.handle_left.x += dx
            k.handle_right.x += dx


def test_fractional_keys_play_the_same(walk, mod):
    _shift_keys(walk.animation_data.action, mod, 0.4)
    _playback_unchanged(walk)


def test_linear_extrapolation_plays_the_same(walk, mod):
    for fc in mod("action_io").iter_fcurves(walk.animation_data.action):
        fc.extrapolation = 'LINEAR'
    _playback_unchanged(walk)


@pytest.mark.skipif(bpy.app.version < (4, 4, 0), reason="slotted actions are Blender 4.4+")
def test_two_slot_action_plays_the_same(walk):
    action = walk.animation_data.action
    empty = bpy.data.objects.new("Prop", None)
    bpy.context.scene.collection.objects.link(empty)
    ead = empty.animation_data_create()
    ead.action = action
    if ead.action_slot is None:
        ead.action_slot = action.slots.new(id_type='OBJECT', name="Prop")
    for f in (0, 1):
        empty.location.x = f
        empty.keyframe_insert("location", frame=f)
    ead.action = None
    assert len(action.slots) == 2
    _playback_unchanged(walk)


def test_renamed_result_track_does_not_hide_the_new_result(walk, mod):
    simulate()
    mod("bake").find_track(walk).name = "My bake"
    simulate()
    names = [t.name for t in walk.animation_data.nla_tracks]
    assert "My bake" not in names  # it held only our old strip
    assert names[-1] == "Stunt Double"


def test_cli_armature_in_a_non_active_scene(walk, addon, tmp_path, capsys):
    _frame_set_rig(walk)
    shot = bpy.context.scene
    other = bpy.data.scenes.new("Other")
    other.render.fps = shot.render.fps
    other.collection.objects.link(walk)
    shot.collection.objects.unlink(walk)
    path = str(tmp_path / "two_scenes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)  # the armature's scene was never the active one
    assert bpy.context.scene.name == "Scene"
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    code = cli.main(["simulate", "--armature", "walk", "--start", str(START), "--end", str(END),
                     "--output", str(tmp_path / "o.blend")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert bpy.context.scene.name == "Scene"  # put back
    obj = bpy.data.objects["walk"]
    print("non-active scene: mean", obj.stunt_double.last_mean_error)
    assert obj.stunt_double.last_mean_error > 0.01
    result = importlib.import_module(addon.__name__ + ".addon.bake").result_strip(obj).action
    fc = next(c for c in importlib.import_module(addon.__name__ + ".addon.action_io").iter_fcurves(result)
              if "LeftUpLeg" in c.data_path and "rotation" in c.data_path)
    values = [k.co.y for k in fc.keyframe_points]
    assert max(values) - min(values) > 0.05  # a walk, not a frozen pose


# Valid input, right words ----------------------------------------------------------------------------------

def test_settling_time_at_the_ui_minimum(walk):
    walk.stunt_double.settling_time = 0.02
    walk.stunt_double.root_settling_time = 0.02
    assert walk.stunt_double.settling_time != 0.02  # float32
    simulate()


def test_impulse_just_before_the_range_end(walk):
    item = walk.stunt_double.impulses.add()
    item.frame, item.bone, item.magnitude = 39.8, "mixamorig:Spine", 10.0
    item.direction = (1.0, 0.0, 0.0)
    simulate(2, 40)


def test_divergence_advice_matches_the_gain_mode(walk):
    props = walk.stunt_double
    props.gain_mode = "MANUAL"
    props.joint_stiffness, props.joint_damping = 40.0, 0.0
    text = refuse("diverged")
    assert "stiffness" in text


def test_bad_setting_names_the_object_and_the_setting(walk):
    walk.stunt_double.joint_strength = float("nan")
    text = refuse("'walk'")
    assert "Joint Strength" in text


def test_no_mujoco_log_in_the_working_folder(walk, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    props = walk.stunt_double
    props.gain_mode = "MANUAL"
    props.joint_stiffness, props.joint_damping = 40.0, 0.0
    refuse("diverged")
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# Files and CLI ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("op", ["export_mjcf", "render_preview"])
def test_output_path_naming_a_folder_is_refused(walk, tmp_path, op):
    simulate()
    folder = tmp_path / "out"
    folder.mkdir()
    with pytest.raises(RuntimeError, match="is a folder"):
        getattr(bpy.ops.stunt_double, op)(filepath=str(folder))
    assert not (tmp_path / "out.xml").exists() and not (tmp_path / "out.png").exists()


@pytest.mark.parametrize("op", ["export_mjcf", "render_preview"])
def test_relative_path_in_an_unsaved_file_is_refused(walk, tmp_path, op, monkeypatch):
    tmp_path = tmp_path / "cwd"
    tmp_path.mkdir()
    monkeypatch.chdir(tmp_path)
    simulate()
    assert not bpy.data.filepath
    with pytest.raises(RuntimeError, match="never been saved"):
        getattr(bpy.ops.stunt_double, op)(filepath="//x")
    assert list(tmp_path.iterdir()) == []


def test_cli_preview_into_an_unwritable_folder_saves_nothing(walk, addon, tmp_path, capsys):
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    blend = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    stamp = blend.stat().st_mtime_ns
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        code = cli.main(["simulate", "--armature", "walk", "--start", str(START), "--end", str(END),
                         "--preview", str(locked / "sheet.png")])
    finally:
        locked.chmod(0o700)
    assert code == 2, capsys.readouterr().err
    assert blend.stat().st_mtime_ns == stamp
    assert not walk.stunt_double.has_result


@pytest.mark.parametrize("frame", ["500", "nan"])
def test_cli_bad_next_frame_exits_2(walk, addon, tmp_path, capsys, frame):
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    code = cli.main(["simulate", "--armature", "walk", "--start", str(START), "--end", str(END),
                     "--next-action", walk.animation_data.action.name, "--next-frame", frame,
                     "--output", str(tmp_path / "o.blend")])
    assert code == 2, capsys.readouterr().err


# Valid input, right words: layers, hand-off, scene -----------------------------------------------------

def _held_pose(obj, name="Held"):
    """A one-key action holding the armature's rest-frame pose (every bone keyed at frame 1)."""
    act = bpy.data.actions.new(name)
    keep = obj.animation_data.action
    obj.animation_data.action = act
    for pb in obj.pose.bones:
        pb.keyframe_insert("rotation_quaternion" if pb.rotation_mode == 'QUATERNION' else "rotation_euler", frame=1)
    obj.animation_data.action = keep
    return act


def test_next_motion_at_its_last_frame_with_no_blend_out(walk, mod):
    props = walk.stunt_double
    props.end_target, props.next_action = 'NEXT_MOTION', walk.animation_data.action
    props.next_frame, props.blend_out = walk.animation_data.action.frame_range[1], 0.0
    simulate()
    assert mod("tracks").find_strip(walk, "next") is not None


def test_one_key_action_as_a_layer_and_as_the_next_motion(walk):
    held = _held_pose(walk)
    assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
    layer = walk.stunt_double.layers[0]
    layer.source, layer.action = 'ACTION', held
    simulate()
    props = walk.stunt_double
    props.end_target, props.next_action, props.next_frame = 'NEXT_MOTION', held, 1.0
    simulate()
    assert [a.name for a in bpy.data.actions if a.name.startswith("Held")] == ["Held"]  # no stand-in copy left


def test_layer_messages_never_name_the_stand_in(walk):
    broken = _held_pose(walk, "Broken")
    for f in (1, 60):
        walk.animation_data.action = broken
        pb = walk.pose.bones["mixamorig:Spine"]
        attr = "rotation_quaternion" if pb.rotation_mode == 'QUATERNION' else "rotation_euler"
        value = list(getattr(pb, attr))
        value[0] = float("nan")
        setattr(pb, attr, value)
        pb.keyframe_insert(attr, frame=f)
    walk.animation_data.action = bpy.data.actions["walk"]
    assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
    layer = walk.stunt_double.layers[0]
    layer.source, layer.action = 'ACTION', broken
    text = refuse("'walk' playing action 'Broken'")
    assert "sampler" not in text


@pytest.mark.parametrize("prop", ["frame_offset", "speed", "weight", "gain_scale"])
def test_nan_layer_setting_is_refused_in_words(walk, prop):
    assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
    setattr(walk.stunt_double.layers[0], prop, float("nan"))
    text = refuse("controller layer 1")
    assert "not a number" in text or "nan" in text


def test_adaptive_divergence_advice_names_adaptive_settings(addon):
    errors = importlib.import_module(addon.__name__ + ".sim.errors")
    adaptive = str(errors.SimulationDiverged(12.0, "runaway velocity", "ADAPTIVE"))
    manual = str(errors.SimulationDiverged(12.0, "runaway velocity", "MANUAL"))
    assert "settling time" in adaptive and "stiffness" not in adaptive and "damping" not in adaptive
    assert "stiffness" in manual


def _second_figure(tmp_path, name="Other"):
    path = tmp_path / "other.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=2.0, fps=30, naming="mixamo"), path)
    active = bpy.context.view_layer.objects.active
    other = import_bvh(path, 1.0)
    other.name = name
    other.location.x = 3.0
    other.stunt_double.enabled = True
    for o in bpy.context.view_layer.objects:
        o.select_set(o is active)
    bpy.context.view_layer.objects.active = active
    return other


def test_bad_setting_on_another_figure_names_that_figure(walk, tmp_path):
    other = _second_figure(tmp_path)
    other.stunt_double.body_mass = float("nan")
    text = refuse("'Other'")
    assert "Body Mass" in text


def test_other_figure_in_rest_position_is_refused(walk, tmp_path):
    other = _second_figure(tmp_path)
    other.data.pose_position = 'REST'
    refuse("'Other' shows its Rest Position")


def _box(name, location, role):
    mesh = bpy.data.meshes.new(name)
    v = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    mesh.from_pydata(v, [], [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.scale = (0.3, 0.3, 0.3)
    obj.stunt_double_collider.role = role
    return obj


def test_nan_collider_location_is_refused(walk):
    box = _box("Crate", (5.0, 5.0, 0.15), 'STATIC')
    box.location.x = float("nan")
    refuse("collider 'Crate'")


def test_far_kinematic_mover_may_jump(walk):
    mover = _box("Teleporter", (50.0, 50.0, 0.15), 'KINEMATIC')
    for f, x in ((1, 50.0), (20, 50.0), (21, 150.0), (60, 150.0)):
        mover.location.x = x
        mover.keyframe_insert("location", frame=f)
    simulate()


def test_manual_zero_stiffness_reaches_the_end(empty_file, shared_data):
    """The UI allows 0 Hz: the figure goes limp, and the recover window has nothing to stiffen (no divergence)."""
    from blend_helpers import clip_range
    obj = import_bvh(shared_data / "bvh" / "bandai_namco_dataset1" / "dataset-1_walk_normal_001.bvh")
    props = obj.stunt_double
    props.gain_mode, props.joint_stiffness, props.root_stiffness = "MANUAL", 0.0, 0.0
    start, end = clip_range(obj)
    simulate(start, min(end, start + 150))


def test_capture_ghost_samples_only_the_frames_the_strip_covers(walk, addon, mod):
    simulate()
    action = mod("bake").result_strip(walk).action
    meta = action["stunt_double"]
    meta["frame_start"], meta["frame_end"] = -15000, 15000  # whatever the metadata claims
    samples = mod("overlay").ensure_capture(bpy.context.scene, walk)
    assert samples.frame_start == START and samples.frame_end == END


def test_clear_puts_an_unkeyed_dynamic_prop_back(walk, mod):
    box = _box("Crate", (4.0, 4.0, 1.0), 'DYNAMIC')
    simulate()
    bpy.context.scene.frame_set(35)
    assert box.matrix_world.translation.z < 0.5  # it fell
    first = [k.co.y for fc in mod("action_io").iter_fcurves(mod("bake").result_strip(box).action)
             for k in fc.keyframe_points]
    simulate()  # from where it stood, not from where it fell
    second = [k.co.y for fc in mod("action_io").iter_fcurves(mod("bake").result_strip(box).action)
              for k in fc.keyframe_points]
    assert np.allclose(first, second, atol=1e-5)
    bpy.context.scene.frame_set(35)
    assert clear() == {"FINISHED"}
    assert tuple(box.location) == pytest.approx((4.0, 4.0, 1.0))


def test_default_range_is_the_same_after_an_extrapolating_capture_moved(walk, mod):
    for fc in mod("action_io").iter_fcurves(walk.animation_data.action):
        fc.extrapolation = 'LINEAR'
    bpy.context.scene.frame_end = 250  # the importer's default scene, longer than the clip
    assert bpy.ops.stunt_double.simulate_range() == {"FINISHED"}
    first = tuple(walk.stunt_double.last_range)
    assert first == (1, 60)
    assert bpy.ops.stunt_double.simulate_range() == {"FINISHED"}
    assert tuple(walk.stunt_double.last_range) == first
