"""Operators, properties, sidebar and CLI of the *installed* extension, under the real bpy module.

The extension zip is built with ``tools/build_extension.py`` (or taken from ``$STUNT_DOUBLE_DIST``),
installed through Blender's extension machinery (``tests/blender_env.py``) and driven only through
``bpy.ops.stunt_double.*``, ``Object.stunt_double`` and the installed package's modules, never
through the source tree.

Run alone per interpreter, e.g. ``.venv/bpy50/bin/python -m pytest tests/test_ui_operators.py -x -q``.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_env  # noqa: E402  (must be importable without bpy)

REPO = blender_env.REPO_ROOT
TRACK = "Stunt Double"
CAPTURE_TRACK = "Stunt Double Capture"


def _load_synth_bvh():
    spec = importlib.util.spec_from_file_location("sd_test_synth_bvh", REPO / "tools" / "synth_bvh.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look the module up
    spec.loader.exec_module(module)
    return module


def _extension_zip(tmp_path_factory) -> Path:
    dist = os.environ.get("STUNT_DOUBLE_DIST")
    if dist:
        try:
            return blender_env.find_extension_zip(Path(dist))
        except FileNotFoundError:
            pass
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "build_extension.py"),
         "--blender-python", sys.executable, "--output-dir", str(out)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, f"building the extension failed:\n{proc.stdout}\n{proc.stderr}"
    return blender_env.find_extension_zip(out)


# Fixtures -----------------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def ext(tmp_path_factory) -> str:
    """Module name of the installed extension, e.g. ``bl_ext.user_default.stunt_double``."""
    module = f"bl_ext.{blender_env.REPO}.{blender_env.load_manifest()['id']}"
    if "bpy" in sys.modules and module in sys.modules:  # conftest.py installed it already
        blender_env.reenable_after_factory_reset(module)  # no-op unless another test reset prefs
        return module
    zip_path = _extension_zip(tmp_path_factory)
    if "bpy" not in sys.modules:
        blender_env.prepare_user_dirs(tmp_path_factory.mktemp("blender_user"))
    import bpy  # noqa: F401

    return blender_env.install_extension(zip_path)


@pytest.fixture(scope="session")
def bvh_path(tmp_path_factory) -> Path:
    synth = _load_synth_bvh()
    clip = synth.generate(motion="walk", duration=3, fps=30, naming="mixamo")
    return synth.write_bvh(clip, tmp_path_factory.mktemp("clips") / "walk.bvh")


@pytest.fixture
def rig(ext, bvh_path):
    """A fresh file holding only the imported walk clip; the armature is active."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    blender_env.reenable_after_factory_reset(ext)  # in case another module reset the preferences
    assert ext in bpy.context.preferences.addons
    result = bpy.ops.import_anim.bvh(filepath=str(bvh_path), global_scale=1.0,
                                     update_scene_fps=True, update_scene_duration=True)
    assert result == {"FINISHED"}
    obj = bpy.context.active_object
    assert obj is not None and obj.type == "ARMATURE"
    assert obj.animation_data is not None and obj.animation_data.action is not None
    # The importer only ever extends the scene (default 1-250); fit it to the clip like an animator.
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = (int(f) for f in obj.animation_data.action.frame_range)
    return obj


def census() -> dict:
    """Everything the operators could touch, by name."""
    import bpy

    objects = {}
    for o in bpy.data.objects:
        ad = o.animation_data
        objects[o.name] = {
            "action": ad.action.name if ad is not None and ad.action is not None else None,
            "tracks": [(t.name, [s.name for s in t.strips]) for t in ad.nla_tracks] if ad is not None else None,
            "has_result": o.stunt_double.has_result,
        }
    return {"objects": objects, "actions": sorted(a.name for a in bpy.data.actions)}


def baked_actions() -> list[str]:
    import bpy

    return sorted(a.name for a in bpy.data.actions if a.get("stunt_double") is not None)


def track(obj, name=TRACK):
    ad = obj.animation_data
    return next((t for t in ad.nla_tracks if t.name == name), None) if ad is not None else None


# Registration and properties -------------------------------------------------------------------

DEFAULTS = {
    "use_custom_range": False, "body_mass": 70.0, "joint_stiffness": 10.0, "joint_damping": 1.0,
    "root_stiffness": 5.0, "root_damping": 1.0, "use_root_actuator": True, "joint_strength": 1.0,
    "friction": 1.0, "blend_in": 5.0, "blend_out": 5.0, "has_result": False, "moved_action": False,
    "show_advanced": False,
}
GAINS = ("body_mass", "joint_stiffness", "joint_damping", "root_stiffness", "root_damping",
         "joint_strength", "friction", "blend_in", "blend_out", "use_root_actuator")


def test_properties_registered_with_fixed_names_and_defaults(rig):
    import bpy

    assert "stunt_double" in bpy.types.Object.bl_rna.properties
    props = rig.stunt_double
    rna = props.bl_rna.properties
    for name, default in DEFAULTS.items():
        assert name in rna, name
        assert getattr(props, name) == pytest.approx(default), name
        assert rna[name].description, f"{name} has no tooltip"
    for name in ("frame_start", "frame_end", "last_mean_error", "last_max_error", "last_seconds", "last_range"):
        assert name in rna, name
    assert tuple(props.last_range) == (0, 0) and rna["last_range"].array_length == 2
    assert "natural frequency" in rna["joint_stiffness"].description.lower()
    assert "ragdoll" in rna["joint_strength"].description.lower()
    assert rna["joint_stiffness"].hard_min == 0 and rna["joint_stiffness"].hard_max == 40
    assert rna["joint_strength"].hard_max == 10 and rna["joint_strength"].soft_max == 2
    assert rna["body_mass"].hard_min == 1
    assert rna["blend_in"].hard_min == 0 and rna["blend_out"].hard_min == 0
    for name in GAINS:
        assert rna[name].is_animatable, f"{name} should be animatable"
    assert rna["moved_action"].is_hidden
    # Animatable for real: a gain can be keyed.
    assert rig.keyframe_insert('stunt_double.joint_strength', frame=1)


def test_operators_and_panels_registered(ext):
    import bpy

    for op in ("simulate_range", "clear", "export_mjcf"):
        assert hasattr(bpy.ops.stunt_double, op), op
    assert bpy.ops.stunt_double.simulate_range.get_rna_type().name == "Simulate Range"
    assert bpy.ops.stunt_double.clear.get_rna_type().name == "Clear Simulation"
    assert bpy.ops.stunt_double.simulate_range.get_rna_type().description
    for panel in ("STUNT_DOUBLE_PT_main", "STUNT_DOUBLE_PT_last_run"):
        cls = getattr(bpy.types, panel)
        assert cls.bl_space_type == "VIEW_3D" and cls.bl_region_type == "UI"
        assert cls.bl_category == "Stunt Double"


# Simulate / clear ------------------------------------------------------------------------------

def test_simulate_bake_resimulate_and_clear(rig):
    import bpy

    capture = rig.animation_data.action.name
    props = rig.stunt_double
    props.blend_in, props.blend_out = 4.0, 6.0

    assert bpy.ops.stunt_double.simulate_range(frame_start=1, frame_end=60) == {"FINISHED"}
    t = track(rig)
    assert t is not None and len(t.strips) == 1
    strip = t.strips[0]
    assert strip.blend_in == pytest.approx(4.0) and strip.blend_out == pytest.approx(6.0)
    assert strip.action.name in baked_actions()
    assert props.has_result
    assert 0 < props.last_mean_error < 10.0, props.last_mean_error
    assert props.last_max_error >= props.last_mean_error
    assert props.last_seconds > 0
    assert tuple(props.last_range) == (1, 60)
    print(f"\nsimulate 1-60: mean {props.last_mean_error:.2f} mm, max {props.last_max_error:.2f} mm, "
          f"{props.last_seconds:.2f} s")
    # The capture was active; it moved, untouched, onto the track below.
    assert rig.animation_data.action is None
    assert props.moved_action
    assert capture in bpy.data.actions

    # Again (invoked like a button, which runs synchronously in background mode): no pile-up.
    assert bpy.ops.stunt_double.simulate_range("INVOKE_DEFAULT", frame_start=1, frame_end=60) == {"FINISHED"}
    assert [tr.name for tr in rig.animation_data.nla_tracks].count(TRACK) == 1
    assert len(track(rig).strips) == 1
    assert len(baked_actions()) == 1
    assert [tr.name for tr in rig.animation_data.nla_tracks].count(CAPTURE_TRACK) == 1

    assert bpy.ops.stunt_double.clear() == {"FINISHED"}
    assert track(rig) is None
    assert baked_actions() == []
    assert rig.animation_data.action is not None and rig.animation_data.action.name == capture
    assert not props.has_result
    assert track(rig, CAPTURE_TRACK) is None

    # Nothing left: reported, CANCELLED, nothing changed.
    before = census()
    assert bpy.ops.stunt_double.clear() == {"CANCELLED"}
    assert census() == before


def test_simulate_uses_custom_range_when_unset(rig):
    import bpy

    props = rig.stunt_double
    props.use_custom_range = True
    props.frame_start, props.frame_end = 10, 40
    assert bpy.ops.stunt_double.simulate_range() == {"FINISHED"}
    assert tuple(props.last_range) == (10, 40)
    assert track(rig).strips[0].frame_start == pytest.approx(10)


def _expect_error(op, match: str, **kwargs) -> None:
    """Background-mode ERROR reports surface as RuntimeError; the scene must not change."""
    before = census()
    with pytest.raises(RuntimeError, match=match):
        op(**kwargs)
    assert census() == before


def test_simulate_on_mesh_reports_not_armature(rig):
    import bpy

    mesh = bpy.data.objects.new("Crate", bpy.data.meshes.new("Crate"))
    bpy.context.scene.collection.objects.link(mesh)
    bpy.context.view_layer.objects.active = mesh
    assert bpy.ops.stunt_double.simulate_range.poll()  # visible in F3 search...
    _expect_error(bpy.ops.stunt_double.simulate_range, "'Crate' is a mesh, not an armature")  # ...and explains
    _expect_error(bpy.ops.stunt_double.export_mjcf, "not an armature", filepath=str(Path(bpy.app.tempdir) / "x.xml"))
    before = census()
    assert bpy.ops.stunt_double.clear() == {"CANCELLED"}
    assert census() == before


def test_simulate_without_active_object_fails_poll(rig):
    import bpy

    bpy.context.view_layer.objects.active = None
    assert not bpy.ops.stunt_double.simulate_range.poll()
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.stunt_double.simulate_range()


def test_simulate_without_animation(rig):
    import bpy

    rig.animation_data.action = None
    _expect_error(bpy.ops.stunt_double.simulate_range, "has no animation", frame_start=1, frame_end=30)


def test_simulate_empty_range(rig):
    import bpy

    _expect_error(bpy.ops.stunt_double.simulate_range, "is empty", frame_start=30, frame_end=30)
    _expect_error(bpy.ops.stunt_double.simulate_range, "is empty", frame_start=40, frame_end=20)


def test_simulate_range_outside_animation(rig):
    import bpy

    _expect_error(bpy.ops.stunt_double.simulate_range, "outside the animation", frame_start=200, frame_end=260)


def test_simulate_in_edit_mode_refuses(rig):
    import bpy

    bpy.ops.object.mode_set(mode="EDIT")
    try:
        _expect_error(bpy.ops.stunt_double.simulate_range, "Edit Mode", frame_start=1, frame_end=30)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")


# Modal path (driven with stand-in context/event objects; the real job and bake run) --------------

class _Recorder:
    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)

        def record(*args, **kwargs):
            self.calls.append((name, args, kwargs))
            return ("timer", len(self.calls)) if name == "event_timer_add" else None

        return record

    def names(self):
        return [c[0] for c in self.calls]


def _fake_operator(cls):
    """A plain-Python stand-in instance carrying the operator's own methods and state."""
    body = {k: v for k, v in vars(cls).items() if isinstance(v, types.FunctionType)}
    body.update({k: v for k, v in vars(cls).items() if k.startswith("_") and not k.startswith("__")
                 and not callable(v)})
    op = type("FakeSimulateRange", (), body)()
    op.reports = []
    op.report = lambda kind, text: op.reports.append((set(kind), text))
    op.properties = types.SimpleNamespace(is_property_set=lambda name: True)
    op.frame_start, op.frame_end = 1, 45
    return op


def _fake_context(obj):
    import bpy

    return types.SimpleNamespace(
        active_object=obj, scene=bpy.context.scene, window=object(), window_manager=_Recorder(),
        workspace=_Recorder(), area=_Recorder(), screen=None,
    )


def _event(kind, value="NOTHING"):
    return types.SimpleNamespace(type=kind, value=value)


def test_modal_runs_to_finish_with_progress(ext, rig, monkeypatch):
    import bpy

    module = importlib.import_module(ext + ".operators.simulate")
    monkeypatch.setattr(module, "_SLICE_SECONDS", 0.0005)  # the physics is fast: force several ticks
    cls = module.STUNT_DOUBLE_OT_simulate_range
    op, ctx = _fake_operator(cls), _fake_context(rig)
    assert op._start_modal(ctx) == {"RUNNING_MODAL"}
    wm = ctx.window_manager
    assert wm.names()[:2] == ["event_timer_add", "progress_begin"] and "modal_handler_add" in wm.names()
    assert track(rig) is None  # nothing baked yet
    assert op.modal(ctx, _event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}  # swallowed, not cancelling
    assert op.modal(ctx, _event("MOUSEMOVE")) == {"PASS_THROUGH"}

    result, ticks = {"RUNNING_MODAL"}, 0
    while result == {"RUNNING_MODAL"}:
        result = op.modal(ctx, _event("TIMER"))
        ticks += 1
        assert ticks < 10000
    assert result == {"FINISHED"}, op.reports
    updates = [c[1][0] for c in wm.calls if c[0] == "progress_update"]
    assert updates == sorted(updates) and all(0 <= u <= 100 for u in updates)
    assert ticks > 1  # it was sliced, not run in one go
    assert wm.names()[-2:] == ["event_timer_remove", "progress_end"]
    status = [c[1][0] for c in ctx.workspace.calls]
    assert any("%" in str(s) for s in status) and status[-1] is None
    assert ctx.area.calls[-1][1][0] is None  # header text restored
    assert op.reports[-1][0] == {"INFO"} and "tracking error" in op.reports[-1][1]
    assert track(rig) is not None and len(track(rig).strips) == 1
    assert tuple(rig.stunt_double.last_range) == (1, 45)
    bpy.ops.stunt_double.clear()


def test_modal_escape_cancels_cleanly(ext, rig, monkeypatch):
    module = importlib.import_module(ext + ".operators.simulate")
    monkeypatch.setattr(module, "_SLICE_SECONDS", 0.0005)
    cls = module.STUNT_DOUBLE_OT_simulate_range
    op, ctx = _fake_operator(cls), _fake_context(rig)
    before = census()
    assert op._start_modal(ctx) == {"RUNNING_MODAL"}
    assert op.modal(ctx, _event("TIMER")) == {"RUNNING_MODAL"}
    assert op.modal(ctx, _event("ESC", "PRESS")) == {"CANCELLED"}
    assert op.reports == [({"WARNING"}, "Simulate Range cancelled, scene unchanged")]
    assert ctx.window_manager.names()[-2:] == ["event_timer_remove", "progress_end"]
    assert ctx.workspace.calls[-1][1][0] is None
    assert census() == before
    assert op.modal(ctx, _event("TIMER")) == {"CANCELLED"}  # a late tick after cleanup is harmless


def test_modal_divergence_reports_once_and_changes_nothing(ext, rig):
    cls = importlib.import_module(ext + ".operators.simulate").STUNT_DOUBLE_OT_simulate_range
    rig.stunt_double.gain_mode = "MANUAL"  # fixed gains: the adaptive ones would not diverge
    rig.stunt_double.joint_stiffness = 40.0
    rig.stunt_double.joint_damping = 0.0
    op, ctx = _fake_operator(cls), _fake_context(rig)
    op.frame_start, op.frame_end = 2, 60
    before = census()
    assert op._start_modal(ctx) == {"RUNNING_MODAL"}
    result, ticks = {"RUNNING_MODAL"}, 0
    while result == {"RUNNING_MODAL"}:
        result = op.modal(ctx, _event("TIMER"))
        ticks += 1
        assert ticks < 10000
    assert result == {"CANCELLED"}
    assert len(op.reports) == 1 and op.reports[0][0] == {"ERROR"}, op.reports
    assert "diverged at frame" in op.reports[0][1] and "nothing was baked" in op.reports[0][1]
    assert ctx.window_manager.names()[-2:] == ["event_timer_remove", "progress_end"]
    assert census() == before


def test_modal_start_error_reports_once(ext, rig):
    cls = importlib.import_module(ext + ".operators.simulate").STUNT_DOUBLE_OT_simulate_range
    op, ctx = _fake_operator(cls), _fake_context(rig)
    op.frame_start, op.frame_end = 50, 10
    before = census()
    assert op._start_modal(ctx) == {"CANCELLED"}
    assert len(op.reports) == 1 and op.reports[0][0] == {"ERROR"} and "is empty" in op.reports[0][1]
    assert ctx.window_manager.calls == []  # no timer or progress left behind
    assert census() == before


# Export ------------------------------------------------------------------------------------------

def test_export_mjcf_loads_in_mujoco(rig, tmp_path):
    import bpy
    import mujoco

    before = census()
    path = tmp_path / "hero.xml"
    assert bpy.ops.stunt_double.export_mjcf(filepath=str(path)) == {"FINISHED"}
    assert path.is_file()
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.nbody > 10 and model.njnt > 10
    assert census() == before

    # No extension given: .xml is added.
    assert bpy.ops.stunt_double.export_mjcf(filepath=str(tmp_path / "noext")) == {"FINISHED"}
    assert (tmp_path / "noext.xml").is_file()
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.stunt_double.export_mjcf(filepath=str(tmp_path / "missing" / "x.xml"))


# Sidebar -----------------------------------------------------------------------------------------

class _Layout:
    """Records a panel's layout calls and checks every property / operator it names exists."""

    def __init__(self, log):
        self.log = log

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        import bpy

        module, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), op), idname
        self.log.append(("operator", idname))
        return types.SimpleNamespace()

    def label(self, text="", **kwargs):
        self.log.append(("label", text))

    def panel_prop(self, data, name):
        assert name in data.bl_rna.properties, name
        self.log.append(("panel_prop", name))
        return _Layout(self.log), (_Layout(self.log) if getattr(data, name) else None)

    def __getattr__(self, name):  # row(), column(), box(), separator(), ...
        if name.startswith("__") or name == "log":
            raise AttributeError(name)
        return lambda *a, **k: _Layout(self.log)


def _draw(panel_name):
    import bpy

    cls = getattr(bpy.types, panel_name)
    log = []
    poll = getattr(cls, "poll", None)
    if poll is not None and not poll(bpy.context):
        return None
    cls.draw(types.SimpleNamespace(layout=_Layout(log)), bpy.context)
    return log


def test_sidebar_draws_in_every_state(rig):
    import bpy

    log = _draw("STUNT_DOUBLE_PT_main")
    labels = [x[1] for x in log if x[0] == "label"]
    assert not any(x.startswith("Stunt Double:") for x in labels), labels  # no swallowed exception
    assert rig.name in labels
    assert any(x.startswith("Frames 1 - 90") for x in labels), labels
    props = {x[1] for x in log if x[0] == "prop"}
    assert {"use_custom_range", "body_mass", "gain_mode", "settling_time", "use_root_actuator",
            "root_settling_time", "root_strength", "joint_strength", "recover_frames", "blend_in",
            "blend_out"} <= props
    assert not {"joint_stiffness", "joint_damping", "root_stiffness", "root_damping"} & props  # ADAPTIVE
    ops = {x[1] for x in log if x[0] == "operator"}
    assert ops == {"stunt_double.simulate_range", "stunt_double.clear", "stunt_double.export_mjcf"}
    assert _draw("STUNT_DOUBLE_PT_last_run") is None  # no result yet

    rig.stunt_double.use_custom_range = True
    rig.stunt_double.show_advanced = True
    rig.stunt_double.gain_mode = "MANUAL"
    props = {x[1] for x in _draw("STUNT_DOUBLE_PT_main") if x[0] == "prop"}
    assert {"frame_start", "frame_end", "friction", "joint_stiffness", "joint_damping", "root_stiffness",
            "root_damping", "root_strength"} <= props
    assert not {"settling_time", "root_settling_time"} & props

    rig.stunt_double.frame_start, rig.stunt_double.frame_end = 1, 20
    assert bpy.ops.stunt_double.simulate_range() == {"FINISHED"}
    last = [x[1] for x in _draw("STUNT_DOUBLE_PT_last_run") if x[0] == "label"]
    assert any("Mean tracking error" in x and "mm" in x for x in last), last
    assert any("Max tracking error" in x for x in last) and any("Frames 1 - 20" in x for x in last)
    assert any("Time taken" in x for x in last)

    mesh = bpy.data.objects.new("Crate", bpy.data.meshes.new("Crate"))
    bpy.context.scene.collection.objects.link(mesh)
    bpy.context.view_layer.objects.active = mesh
    labels = [x[1] for x in _draw("STUNT_DOUBLE_PT_main") if x[0] == "label"]
    assert "'Crate' is not an armature" in labels

    bpy.context.view_layer.objects.active = None
    labels = [x[1] for x in _draw("STUNT_DOUBLE_PT_main") if x[0] == "label"]
    assert "No active object" in labels
    assert _draw("STUNT_DOUBLE_PT_last_run") is None


# CLI ---------------------------------------------------------------------------------------------

@pytest.fixture
def cli(ext):
    return importlib.import_module(ext + ".addon.cli")


def test_cli_simulate_saves_and_reopens(cli, rig, tmp_path, capsys):
    import bpy

    name = rig.name
    out = tmp_path / "shot_sim.blend"
    code = cli.main(["simulate", "--armature", name, "--start", "1", "--end", "40",
                     "--joint-strength", "0.9", "--no-root-actuator", "--blend-in", "3", "--blend-out", "2",
                     "--body-mass", "80", "--joint-stiffness", "12", "--root-stiffness", "4",
                     "--output", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "tracking error" in captured.out and "%" in captured.out
    assert out.is_file()

    bpy.ops.wm.read_homefile(use_empty=True)
    assert name not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects[name]
    t = track(obj)
    assert t is not None and len(t.strips) == 1
    # Without the root actuator the double stands on its servos alone; if it ends off the capture (fallen),
    # the bake holds it there instead of blending out.
    held = bool(t.strips[0].action["stunt_double"]["held"])
    assert t.strips[0].blend_in == pytest.approx(3) and t.strips[0].blend_out == pytest.approx(0 if held else 2)
    props = obj.stunt_double
    assert props.has_result and tuple(props.last_range) == (1, 40)
    assert props.joint_strength == pytest.approx(0.9) and not props.use_root_actuator
    assert props.body_mass == pytest.approx(80) and props.joint_stiffness == pytest.approx(12)
    assert props.root_stiffness == pytest.approx(4)
    assert props.use_custom_range and (props.frame_start, props.frame_end) == (1, 40)
    print(f"\ncli 1-40: mean {props.last_mean_error:.2f} mm, max {props.last_max_error:.2f} mm")


def test_cli_saves_in_place(cli, rig, tmp_path, capsys):
    import bpy

    name = rig.name
    path = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    assert cli.main(["simulate", "--start", "1", "--end", "20"]) == 0, capsys.readouterr().err  # sole armature
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert track(bpy.data.objects[name]) is not None


def _assert_cli_error(cli, capsys, argv, code, match):
    before = census()
    assert cli.main(argv) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("stunt_double: error: "), err
    assert match in err[-1], err[-1]
    assert census() == before


def test_cli_bad_arguments(cli, rig, tmp_path, capsys):
    out = str(tmp_path / "o.blend")
    _assert_cli_error(cli, capsys, ["simulate", "--armature", "Nobody", "--output", out], 2,
                      f"armature 'Nobody' not found (armatures in the file: '{rig.name}')")
    _assert_cli_error(cli, capsys, ["simulate", "--armature", rig.name, "--start", "40", "--end", "40",
                                    "--output", out], 2, "is empty")
    _assert_cli_error(cli, capsys, ["simulate", "--armature", rig.name, "--start", "300", "--end", "340",
                                    "--output", out], 2, "outside the animation")
    _assert_cli_error(cli, capsys, ["simulate", "--armature", rig.name, "--joint-strength", "50",
                                    "--output", out], 2, "joint_strength")
    _assert_cli_error(cli, capsys, ["simulate", "--armature", rig.name, "--start", "x"], 2, "invalid int value")
    _assert_cli_error(cli, capsys, ["simulate", "--armature", rig.name, "--start", "1", "--end", "20"], 2,
                      "never been saved")
    _assert_cli_error(cli, capsys, ["simulate", "--output", str(tmp_path / "no" / "dir.blend")], 2,
                      "does not exist")
    _assert_cli_error(cli, capsys, ["bogus"], 2, "invalid choice")
    _assert_cli_error(cli, capsys, [], 2, "no command given")
    assert not Path(out).exists()


def test_cli_simulation_error_returns_1(cli, rig, tmp_path, capsys):
    rig.animation_data.action = None
    _assert_cli_error(cli, capsys, ["simulate", "--armature", rig.name, "--start", "1", "--end", "20",
                                    "--output", str(tmp_path / "o.blend")], 1, "has no animation")


def test_cli_help(cli, capsys):
    assert cli.main(["--help"]) == 0
    assert "simulate" in capsys.readouterr().out
    assert cli.main(["simulate", "--help"]) == 0
    text = capsys.readouterr().out
    for flag in ("--armature", "--start", "--end", "--joint-strength", "--no-root-actuator", "--blend-in",
                 "--blend-out", "--output", "--body-mass", "--joint-stiffness", "--root-stiffness"):
        assert flag in text, flag
    assert "blender -c stunt_double" in text


def test_cli_command_registered(ext):
    import bpy

    module = sys.modules[ext]
    if hasattr(bpy.utils, "register_cli_command"):
        assert module._cli_handle is not None


def test_disable_and_reenable(ext):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.preferences.addon_disable(module=ext)
    try:
        assert "stunt_double" not in bpy.types.Object.bl_rna.properties
        assert not hasattr(bpy.types, "STUNT_DOUBLE_PT_main")
        with pytest.raises((KeyError, AttributeError, RuntimeError)):
            bpy.ops.stunt_double.simulate_range.get_rna_type()
        assert sys.modules[ext]._cli_handle is None
    finally:
        bpy.ops.preferences.addon_enable(module=ext)
    assert ext in bpy.context.preferences.addons
    assert "stunt_double" in bpy.types.Object.bl_rna.properties
    assert bpy.ops.stunt_double.simulate_range.get_rna_type().name == "Simulate Range"
    if hasattr(bpy.utils, "register_cli_command"):
        assert sys.modules[ext]._cli_handle is not None
