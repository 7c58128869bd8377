"""Adaptive-gain settings, per-part strengths, bone assignments, the Body Parts panel and the new CLI
options of the *installed* extension, under the real bpy module.

Uses the fixtures of ``test_ui_operators.py`` (the installed add-on and a fresh file holding the 3 s
synthetic Mixamo-named walk, armature active). Run alone per interpreter, e.g.
``.venv/bpy50/bin/python -m pytest tests/test_gain_ui.py -x -q``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_ui_operators import _draw, bvh_path, census, cli, ext, rig, track  # noqa: E402,F401  (fixtures)

GROUPS = ("spine", "head", "arm_l", "arm_r", "leg_l", "leg_r")
NEW_DEFAULTS = {
    "gain_mode": "ADAPTIVE", "settling_time": 0.1, "root_settling_time": 0.2, "root_strength": 1.0,
    "recover_frames": 10.0,
}


def _deform_bones(obj) -> list[str]:
    return [b.name for b in obj.data.bones if b.use_deform]


def _meta(obj) -> dict:
    return track(obj).strips[0].action["stunt_double"].to_dict()


# Properties -------------------------------------------------------------------------------------

def test_new_properties_defaults_limits_and_tooltips(rig):
    props = rig.stunt_double
    rna = props.bl_rna.properties
    for name, default in NEW_DEFAULTS.items():
        assert name in rna, name
        assert getattr(props, name) == pytest.approx(default) if not isinstance(default, str) \
            else getattr(props, name) == default, name
        assert rna[name].description, f"{name} has no tooltip"
    assert [i.identifier for i in rna["gain_mode"].enum_items] == ["ADAPTIVE", "MANUAL"]
    assert "settling time" in rna["gain_mode"].enum_items["ADAPTIVE"].description
    for name in ("settling_time", "root_settling_time"):
        assert rna[name].hard_min == pytest.approx(0.02) and rna[name].hard_max == pytest.approx(5.0)
        assert rna[name].soft_min == pytest.approx(0.03) and rna[name].soft_max == pytest.approx(1.0)
        assert "settle" in rna[name].description
    assert rna["root_strength"].hard_min == 0 and rna["root_strength"].hard_max == 10
    assert rna["root_strength"].soft_max == 2 and rna["root_strength"].is_animatable
    assert rna["recover_frames"].hard_min == 0
    assert "capture" in rna["recover_frames"].description

    assert tuple(props.part_strength) == pytest.approx((1.0,) * 6)
    assert rna["part_strength"].array_length == 6 and rna["part_strength"].is_animatable
    assert rna["part_strength"].hard_min == 0 and rna["part_strength"].hard_max == 10
    assert rna["part_strength"].soft_max == 2
    assert tuple(props.part_settling_time) == pytest.approx((0.0,) * 6)
    assert rna["part_settling_time"].array_length == 6
    assert rna["part_settling_time"].hard_min == 0 and rna["part_settling_time"].hard_max == 5

    assert len(props.bone_parts) == 0 and props.bone_parts_index == 0
    item = props.bone_parts.add()
    assert item.part == "AUTO"
    assert [i.identifier for i in item.bl_rna.properties["part"].enum_items] == ["AUTO", *GROUPS]
    props.bone_parts.clear()
    # Keyable for real, per part too.
    assert rig.keyframe_insert("stunt_double.root_strength", frame=1)
    assert rig.keyframe_insert("stunt_double.part_strength", index=4, frame=1)


def test_settings_from_props_reads_the_new_properties(ext, rig):
    import importlib

    runner = importlib.import_module(ext + ".addon.runner")
    props = rig.stunt_double
    props.gain_mode = "MANUAL"
    props.settling_time, props.root_settling_time = 0.3, 0.4
    props.root_strength, props.recover_frames = 0.5, 7.0
    props.part_strength[2] = 0.25
    props.part_settling_time[5] = 0.6
    s = runner.settings_from_props(props)
    assert (s.gain_mode, s.settling_time, s.root_settling_time) == ("MANUAL", pytest.approx(0.3), pytest.approx(0.4))
    assert s.root_strength == pytest.approx(0.5) and s.recover_frames == pytest.approx(7.0)
    assert s.part_strength[2] == pytest.approx(0.25) and s.part_settling_time[5] == pytest.approx(0.6)


# Refresh Body Parts -----------------------------------------------------------------------------

def test_refresh_bone_parts_lists_deform_bones_and_keeps_overrides(rig):
    import bpy

    assert bpy.ops.stunt_double.refresh_bone_parts.get_rna_type().name == "Refresh Body Parts"
    assert "UNDO" in bpy.ops.stunt_double.refresh_bone_parts.bl_options
    props = rig.stunt_double
    assert bpy.ops.stunt_double.refresh_bone_parts() == {"FINISHED"}
    bones = _deform_bones(rig)
    assert len(bones) >= 20
    assert [b.name for b in props.bone_parts] == bones
    assert all(b.part == "AUTO" for b in props.bone_parts)

    props.bone_parts["mixamorig:Spine"].part = "arm_l"
    # A stale entry (a bone that no longer exists) is dropped; the override survives.
    ghost = props.bone_parts.add()
    ghost.name, ghost.part = "Ghost", "head"
    assert bpy.ops.stunt_double.refresh_bone_parts() == {"FINISHED"}
    assert [b.name for b in props.bone_parts] == bones
    assert props.bone_parts["mixamorig:Spine"].part == "arm_l"
    assert sum(b.part != "AUTO" for b in props.bone_parts) == 1

    # A bone that stops deforming leaves the list too.
    rig.data.bones["mixamorig:LeftToeBase"].use_deform = False
    assert bpy.ops.stunt_double.refresh_bone_parts() == {"FINISHED"}
    assert "mixamorig:LeftToeBase" not in [b.name for b in props.bone_parts]
    assert props.bone_parts["mixamorig:Spine"].part == "arm_l"


def test_refresh_bone_parts_on_a_mesh_is_refused(rig):
    import bpy

    mesh = bpy.data.objects.new("Crate", bpy.data.meshes.new("Crate"))
    bpy.context.scene.collection.objects.link(mesh)
    bpy.context.view_layer.objects.active = mesh
    before = census()
    with pytest.raises(RuntimeError, match="not an armature"):
        bpy.ops.stunt_double.refresh_bone_parts()
    assert census() == before and len(mesh.stunt_double.bone_parts) == 0


def test_auto_part_hint(ext):
    import importlib

    auto_part = importlib.import_module(ext + ".operators.bone_parts").auto_part
    assert auto_part("mixamorig:Hips") == "spine"
    assert auto_part("mixamorig:Neck") == "head"
    assert auto_part("mixamorig:LeftForeArm") == "arm_l"
    assert auto_part("mixamorig:RightHand") == "arm_r"
    assert auto_part("mixamorig:LeftUpLeg") == "leg_l"
    assert auto_part("mixamorig:RightToeBase") == "leg_r"
    assert auto_part("Bone.007") is None


def test_override_reaches_the_bake_metadata(rig):
    import bpy

    assert bpy.ops.stunt_double.refresh_bone_parts() == {"FINISHED"}
    rig.stunt_double.bone_parts["mixamorig:Spine"].part = "arm_l"
    assert bpy.ops.stunt_double.simulate_range(frame_start=1, frame_end=40) == {"FINISHED"}
    settings = _meta(rig)["settings"]
    assert settings["part_overrides"] == {"mixamorig:Spine": "arm_l"}
    assert settings["gain_mode"] == "ADAPTIVE"


# Sidebar ---------------------------------------------------------------------------------------

def test_body_parts_panel_draws(rig):
    import bpy

    cls = bpy.types.STUNT_DOUBLE_PT_body_parts
    assert cls.bl_parent_id == "STUNT_DOUBLE_PT_main" and cls.bl_category == "Stunt Double"
    assert hasattr(bpy.types, "STUNT_DOUBLE_UL_bone_parts")
    log = _draw("STUNT_DOUBLE_PT_body_parts")
    labels = [x[1] for x in log if x[0] == "label"]
    assert not any(x.startswith("Stunt Double:") for x in labels), labels
    for label in ("Spine", "Neck/Head", "Left Arm", "Right Arm", "Left Leg", "Right Leg"):
        assert label in labels, label
    props = [x[1] for x in log if x[0] == "prop"]
    assert props.count("part_strength") == 6 and props.count("part_settling_time") == 6

    rig.stunt_double.show_bone_parts = True
    log = _draw("STUNT_DOUBLE_PT_body_parts")
    assert ("operator", "stunt_double.refresh_bone_parts") in log
    assert bpy.ops.stunt_double.refresh_bone_parts() == {"FINISHED"}
    log = _draw("STUNT_DOUBLE_PT_body_parts")
    assert not any(x[1].startswith("Stunt Double:") for x in log if x[0] == "label")

    # The list rows: name, the recognised part, the dropdown.
    ul = bpy.types.STUNT_DOUBLE_UL_bone_parts
    from test_ui_operators import _Layout

    row_log = []
    item = rig.stunt_double.bone_parts["mixamorig:LeftForeArm"]
    ul.draw_item(None, bpy.context, _Layout(row_log), rig.stunt_double, item, 0, rig.stunt_double,
                 "bone_parts_index", 0, 0)
    assert ("label", "mixamorig:LeftForeArm") in row_log and ("label", "auto: Left Arm") in row_log
    assert ("prop", "part") in row_log

    rig.stunt_double.gain_mode = "MANUAL"
    assert _draw("STUNT_DOUBLE_PT_body_parts")

    bpy.context.view_layer.objects.active = None
    assert _draw("STUNT_DOUBLE_PT_body_parts") is None


# Physics through the UI: a keyed limp window, manual gains ----------------------------------------

def _root_heights(obj, root: str, frames) -> np.ndarray:
    import bpy

    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append((obj.matrix_world @ obj.pose.bones[root].head).z)
    return np.array(out)


# joint_strength keys (frame, value, interpolation of the segment that starts there): 0 over frames 20-35.
_STEP = ((1, 1.0, "CONSTANT"), (20, 0.0, "CONSTANT"), (36, 1.0, "CONSTANT"))  # back to 1 at once
_RAMP = ((1, 1.0, "CONSTANT"), (20, 0.0, "CONSTANT"), (35, 0.0, "LINEAR"), (40, 1.0, "LINEAR"))  # over 5 frames


@pytest.mark.parametrize("keys", [pytest.param(_STEP, id="step"), pytest.param(_RAMP, id="ramp")])
def test_keyed_limp_window_sags_and_recovers(ext, rig, keys):
    import bpy

    props = rig.stunt_double
    # The animator keys the hit reaction: the root holds as keyed (Auto would let a figure that folded
    # to the floor stay there).
    props.root_release = 'KEYED'
    for frame, value, _ in keys:
        props.joint_strength = value
        assert rig.keyframe_insert("stunt_double.joint_strength", frame=frame)
    _set_interpolation(ext, rig, {frame: interp for frame, _, interp in keys})
    start, end = 1, 85
    frames = np.arange(start, end + 1)
    root = "mixamorig:Hips"
    capture = _root_heights(rig, root, frames)

    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    meta = _meta(rig)
    assert meta["root_bone"] == root
    baked = _root_heights(rig, root, frames)
    sag = capture - baked  # > 0: the baked hips are lower than the capture's
    limp = (frames >= 20) & (frames <= 50)
    blend_out_start = end - int(props.blend_out)
    tail = (frames >= blend_out_start - 10) & (frames < blend_out_start)
    tail_error = float(np.mean(np.abs(sag[tail])))
    worst = int(frames[limp][np.argmax(sag[limp])])
    print(f"\nlimp 20-35: max sag {sag[limp].max() * 100:.1f} cm at frame {worst}, "
          f"mean |dz| frames {frames[tail][0]}-{frames[tail][-1]} {tail_error * 100:.2f} cm, "
          f"mean error {props.last_mean_error:.1f} mm")
    print("sag (cm) per frame:", " ".join(f"{f}:{s * 100:.1f}" for f, s in zip(frames, sag)))
    assert sag[limp].max() > 0.02, "the figure did not sag while limp"
    assert tail_error < 0.02, f"not back on the capture before the blend-out: {tail_error * 100:.2f} cm"


def _set_interpolation(ext, obj, by_frame: dict) -> None:
    """Interpolation of the joint_strength keys (legacy and slotted actions alike, via the add-on's reader)."""
    import importlib

    action_io = importlib.import_module(ext + ".addon.action_io")
    curves = [fc for fc in action_io.iter_fcurves(obj.animation_data.action)
              if fc.data_path == "stunt_double.joint_strength"]
    assert len(curves) == 1
    for k in curves[0].keyframe_points:
        k.interpolation = by_frame[int(round(k.co[0]))]


def test_manual_mode_simulates(rig):
    import bpy

    rig.stunt_double.gain_mode = "MANUAL"
    assert bpy.ops.stunt_double.simulate_range(frame_start=1, frame_end=60) == {"FINISHED"}
    meta = _meta(rig)
    assert meta["settings"]["gain_mode"] == "MANUAL"
    assert 0 < rig.stunt_double.last_mean_error < 50.0
    print(f"\nMANUAL 1-60: mean {rig.stunt_double.last_mean_error:.2f} mm")


# CLI ---------------------------------------------------------------------------------------------

def test_cli_gain_options_are_stored(cli, rig, tmp_path, capsys):
    import bpy

    name = rig.name
    out = tmp_path / "gains.blend"
    code = cli.main(["simulate", "--armature", name, "--start", "1", "--end", "30", "--gain-mode", "MANUAL",
                     "--settling-time", "0.2", "--root-settling-time", "0.3", "--root-strength", "0.8",
                     "--recover-frames", "6", "--output", str(out)])
    assert code == 0, capsys.readouterr().err
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects[name]
    props = obj.stunt_double
    assert props.gain_mode == "MANUAL"
    assert props.settling_time == pytest.approx(0.2) and props.root_settling_time == pytest.approx(0.3)
    assert props.root_strength == pytest.approx(0.8) and props.recover_frames == pytest.approx(6)
    settings = _meta(obj)["settings"]
    assert settings["gain_mode"] == "MANUAL" and settings["settling_time"] == pytest.approx(0.2)


def test_cli_gain_options_bad_values(cli, rig, tmp_path, capsys):
    from test_ui_operators import _assert_cli_error

    out = str(tmp_path / "o.blend")
    base = ["simulate", "--armature", rig.name, "--start", "1", "--end", "30", "--output", out]
    _assert_cli_error(cli, capsys, base + ["--gain-mode", "FOO"], 2, "invalid choice")
    assert rig.stunt_double.gain_mode == "ADAPTIVE"
    assert cli.main(base + ["--gain-mode", "FOO"]) == 2
    err = capsys.readouterr().err
    assert "ADAPTIVE" in err and "MANUAL" in err, err
    _assert_cli_error(cli, capsys, base + ["--settling-time", "0.001"], 2, "settling_time")
    _assert_cli_error(cli, capsys, base + ["--root-settling-time", "9"], 2, "root_settling_time")
    _assert_cli_error(cli, capsys, base + ["--root-strength", "-1"], 2, "root_strength")
    _assert_cli_error(cli, capsys, base + ["--recover-frames", "-3"], 2, "recover_frames")
    assert rig.stunt_double.settling_time == pytest.approx(0.1)  # nothing stored on failure
    assert not Path(out).exists()


def test_cli_help_documents_gain_options(cli, capsys):
    assert cli.main(["simulate", "--help"]) == 0
    text = capsys.readouterr().out
    for flag in ("--gain-mode", "--settling-time", "--root-settling-time", "--root-strength", "--recover-frames"):
        assert flag in text, flag
    assert "ADAPTIVE" in text and "MANUAL" in text
