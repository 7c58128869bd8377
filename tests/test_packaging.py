"""Packaging tests: the per-platform zips, Blender's validator, and a real install.

Needs the zips from ``tools/build_extension.py``; the dist directory comes from
``$STUNT_DOUBLE_DIST`` (default ``<repo>/dist``).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_env  # noqa: E402  (must be importable without bpy)

DIST = Path(os.environ.get("STUNT_DOUBLE_DIST", blender_env.REPO_ROOT / "dist"))
MANIFEST = blender_env.load_manifest()
PLATFORMS: list[str] = MANIFEST["platforms"]
MODULE = f"bl_ext.{blender_env.REPO}.{MANIFEST['id']}"

REQUIRED_FILES = {"__init__.py", "README.md", "blender_manifest.toml"}
REQUIRED_DIRS = ("addon/", "operators/", "panels/", "sim/", "wheels/")
FORBIDDEN_PREFIXES = ("tests/", "tools/", "docs/", "dist/", "build/", "out/", ".")
FORBIDDEN_NAMES = {"Makefile", "pyproject.toml"}


def wheel_for_platform(filename: str, blender_platform: str) -> bool:
    """Whether a wheel's platform tag targets ``blender_platform`` (e.g. ``linux-x64``)."""
    tags = Path(filename).stem.split("-")[-1].split(".")
    checks = {
        "linux-x64": lambda t: "linux" in t and t.endswith("_x86_64"),
        "windows-x64": lambda t: t == "win_amd64",
        "macos-arm64": lambda t: t.startswith("macosx_") and t.endswith(("_arm64", "_universal2")),
    }
    return any(t == "any" or checks[blender_platform](t) for t in tags)


def zip_names(blender_platform: str) -> list[str]:
    with zipfile.ZipFile(blender_env.find_extension_zip(DIST, blender_platform)) as zf:
        return zf.namelist()


def zip_wheels(blender_platform: str) -> list[str]:
    """The wheel list of the manifest inside the zip (`build_extension.py --mujoco` swaps the release)."""
    with zipfile.ZipFile(blender_env.find_extension_zip(DIST, blender_platform)) as zf:
        return tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8")).get("wheels", [])


def any_release(wheel: str) -> str:
    return re.sub(r"mujoco_core-[^-]+-", "mujoco_core-*-", Path(wheel).name)


def bundled_release() -> str:
    versions = {Path(w).name.split("-")[1] for w in zip_wheels(blender_env.blender_platform())}
    assert len(versions) == 1, versions
    return versions.pop()


@pytest.mark.parametrize("blender_platform", PLATFORMS)
def test_zip_exists_per_platform(blender_platform: str) -> None:
    assert blender_env.find_extension_zip(DIST, blender_platform).stat().st_size > 0


@pytest.mark.parametrize("blender_platform", PLATFORMS)
def test_zip_has_code_and_only_its_own_wheels(blender_platform: str) -> None:
    names = zip_names(blender_platform)
    assert REQUIRED_FILES <= set(names)
    for folder in REQUIRED_DIRS:
        assert any(n.startswith(folder) for n in names), f"{folder} missing from zip"

    unwanted = [
        n for n in names
        if n.startswith(FORBIDDEN_PREFIXES) or Path(n).name in FORBIDDEN_NAMES
        or "__pycache__/" in n or n.endswith((".pyc", ".blend", ".blend1"))
    ]
    assert not unwanted, f"dev-only files packaged: {unwanted}"

    packaged_wheels = {Path(n).name for n in names if n.startswith("wheels/")}
    expected = {Path(w).name for w in zip_wheels(blender_platform) if wheel_for_platform(w, blender_platform)}
    assert expected, f"manifest lists no wheel for {blender_platform}"
    assert packaged_wheels == expected
    # The repository's manifest, at most with another mujoco-core release.
    assert {any_release(w) for w in expected} == {any_release(w) for w in MANIFEST["wheels"]
                                                  if wheel_for_platform(w, blender_platform)}
    assert not any("numpy" in w or w.startswith("mujoco-") for w in packaged_wheels)


@pytest.mark.parametrize("blender_platform", PLATFORMS)
def test_blender_validator_accepts_zip(blender_platform: str) -> None:
    zip_path = blender_env.find_extension_zip(DIST, blender_platform)
    proc = subprocess.run(
        [sys.executable, str(blender_env.blender_ext_cli()), "validate", str(zip_path)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope="session")
def installed_module(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    # A conftest may already have redirected the user dirs, imported bpy and installed the zip; don't
    # redo that. (Installing the same extension twice in one bpy-module session makes bpy 4.2 crash at
    # interpreter exit while it frees editor types, after every test has passed.)
    if "bpy" not in sys.modules:
        blender_env.prepare_user_dirs(tmp_path_factory.mktemp("blender_user"))
    import bpy

    if MODULE in bpy.context.preferences.addons:
        yield MODULE
        return
    yield blender_env.install_extension(blender_env.find_extension_zip(DIST))


def test_install_enables_extension_module(installed_module: str) -> None:
    import bpy

    assert installed_module == MODULE
    assert MODULE in bpy.context.preferences.addons
    module = sys.modules[MODULE]
    assert callable(module.register) and callable(module.unregister)
    install_dir = Path(bpy.utils.user_resource("EXTENSIONS")) / blender_env.REPO / MANIFEST["id"]
    assert Path(module.__file__).parent == install_dir


def test_bundled_mujoco_wheel_is_used(installed_module: str) -> None:
    import mujoco

    site_packages = blender_env.extension_site_packages()
    assert Path(mujoco.__file__).is_relative_to(site_packages), mujoco.__file__
    assert mujoco.__version__ == bundled_release()
    assert mujoco.__version__ != "4.0.0"  # unsupported (pyproject: !=4.0.0)
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    assert model.ngeom == 1


def test_read_homefile_keeps_extension(installed_module: str) -> None:
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    assert installed_module in bpy.context.preferences.addons


def test_factory_reset_then_reenable(installed_module: str) -> None:
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        # Documented in blender_env: factory settings drop extension add-ons.
        assert installed_module not in bpy.context.preferences.addons
    finally:
        blender_env.reenable_after_factory_reset(installed_module)
    assert installed_module in bpy.context.preferences.addons
