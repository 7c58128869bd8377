"""House rules: one version (the manifest's), units on masses and frequencies, MuJoCo's warnings in the log."""
from __future__ import annotations

import ast
import importlib
import logging
import tomllib
from pathlib import Path

import bpy
import mujoco
import numpy as np

REPO = Path(__file__).resolve().parent.parent


def manifest_version() -> str:
    with (REPO / "blender_manifest.toml").open("rb") as fh:
        return tomllib.load(fh)["version"]


def test_one_version(addon_module):
    version = manifest_version()
    assert importlib.import_module(addon_module + ".addon.version").VERSION == version
    assert importlib.import_module(addon_module + ".addon.runner").VERSION == version   # the bake record's
    # The two literals that cannot read the manifest: bl_info (Blender parses it without running the
    # package) and pyproject.toml.
    tree = ast.parse((REPO / "__init__.py").read_text(encoding="utf-8"))
    bl_info = next(ast.literal_eval(n.value) for n in tree.body
                   if isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "bl_info" for t in n.targets))
    assert ".".join(map(str, bl_info["version"])) == version
    with (REPO / "pyproject.toml").open("rb") as fh:
        assert tomllib.load(fh)["project"]["version"] == version


def test_version_without_tomllib(addon_module, tmp_path, monkeypatch):
    """Official Blender 3.x builds run Python 3.10, which has no tomllib."""
    version = importlib.import_module(addon_module + ".addon.version")
    monkeypatch.setitem(__import__("sys").modules, "tomllib", None)
    assert version.read_version() == manifest_version()
    (tmp_path / "m.toml").write_text('schema_version = "1.0.0"\nid = "x"\nversion = "2.3.4"\n')
    assert version.read_version(tmp_path / "m.toml") == "2.3.4"


def _unit(struct, name: str) -> str:
    return struct.bl_rna.properties[name].unit


def test_units_on_mass_and_frequency(empty_file):
    obj = bpy.data.objects.new("Probe", None)
    assert _unit(obj.stunt_double, "body_mass") == 'MASS'
    assert _unit(obj.stunt_double_collider, "mass") == 'MASS'
    known = bpy.types.FloatProperty.bl_rna.properties["unit"].enum_items.keys()
    hertz = 'FREQUENCY' if 'FREQUENCY' in known else 'NONE'   # Blender 5.0 has it, 4.2 not
    assert _unit(obj.stunt_double, "joint_stiffness") == hertz
    assert _unit(obj.stunt_double, "root_stiffness") == hertz
    assert _unit(obj.stunt_double, "settling_time") == 'TIME_ABSOLUTE'


def _unstable_step():
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom size='.1'/></body>"
                                           "</worldbody></mujoco>")
    data = mujoco.MjData(model)
    data.qvel[0] = np.nan
    mujoco.mj_step(model, data)


def test_mujoco_warnings_go_to_the_log(addon_module, caplog, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # MuJoCo's own handler would write MUJOCO_LOG.TXT here
    with caplog.at_level(logging.WARNING):
        _unstable_step()
    ours = [r for r in caplog.records if r.name == addon_module + ".sim"]
    assert ours and "MuJoCo: Nan, Inf or huge value in QVEL" in ours[0].getMessage()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_warning_route_is_undone(addon_module):
    engine = importlib.import_module(addon_module + ".sim.engine")
    seen = []

    def other(message):
        seen.append(message)
    mujoco.set_mju_user_warning(other)
    try:
        previous = engine.route_warnings()
        assert previous is other
        engine.restore_warnings(previous)
        assert mujoco.get_mju_user_warning() is other
        _unstable_step()
        assert len(seen) == 1
    finally:
        engine.route_warnings()   # as register() left it
