"""Helpers to run the test-suite against the add-on installed the way users get it.

The extension zip built by ``tools/build_extension.py`` is installed through Blender's own
extension machinery (``bpy.ops.extensions.package_install_files``), so the module lives at
``bl_ext.user_default.stunt_double`` and its bundled mujoco-core wheel is extracted by Blender.

Typical use (e.g. in ``conftest.py``)::

    import blender_env
    blender_env.prepare_user_dirs(tmp_root)   # before anything imports bpy
    import bpy
    module = blender_env.install_extension(blender_env.find_extension_zip(dist_dir))

Behaviour verified with the bpy module 4.2.23 and 5.0.1 (identical for both):

- ``bpy.ops.wm.read_homefile(use_empty=True)`` keeps the extension enabled (preferences untouched).
- ``bpy.ops.wm.read_factory_settings(use_empty=True)`` resets preferences: the add-on is
  unregistered and dropped from ``preferences.addons`` (the module stays in ``sys.modules``).
  Repositories still point at the temporary directories since they derive from the environment.
  Call :func:`reenable_after_factory_reset` afterwards.

This module must not import bpy at import time.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import platform
import sys
import tomllib
import zipfile
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
REPO = "user_default"

# Each variable redirects one kind of user data; all are honoured by 4.2 and 5.0.
_USER_DIRS = {
    "BLENDER_USER_RESOURCES": "resources",
    "BLENDER_USER_CONFIG": "config",
    "BLENDER_USER_SCRIPTS": "scripts",
    "BLENDER_USER_EXTENSIONS": "extensions",
    "BLENDER_USER_DATAFILES": "datafiles",
}


class ExtensionInstallError(RuntimeError):
    pass


def _site_packages_under(extensions_dir: Path) -> Path:
    # Layout used by Blender's wheel manager (mirrors ~/.local).
    return extensions_dir / ".local" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"


def prepare_user_dirs(tmp_root: Path) -> dict[str, Path]:
    """Point every Blender user directory into ``tmp_root``; call before ``import bpy``."""
    if "bpy" in sys.modules:
        raise RuntimeError("prepare_user_dirs() must run before bpy is imported")
    tmp_root = Path(tmp_root).resolve()
    dirs = {var: tmp_root / name for var, name in _USER_DIRS.items()}
    for var, path in dirs.items():
        path.mkdir(parents=True, exist_ok=True)
        os.environ[var] = str(path)
    # If this exists when bpy starts, Blender puts it *before* the interpreter's site-packages.
    # Otherwise it is appended on first wheel install and the venv's own mujoco would shadow
    # the bundled one.
    _site_packages_under(dirs["BLENDER_USER_EXTENSIONS"]).mkdir(parents=True, exist_ok=True)
    return dirs


def blender_platform() -> str:
    """Blender's platform name for this machine, e.g. ``linux-x64``."""
    system = {"Linux": "linux", "Windows": "windows", "Darwin": "macos"}[platform.system()]
    machine = platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64", "arm64": "arm64"}[machine]
    return f"{system}-{arch}"


def load_manifest(path: Path = REPO_ROOT / "blender_manifest.toml") -> dict:
    with Path(path).open("rb") as fh:
        return tomllib.load(fh)


def find_extension_zip(dist_dir: Path, platform_name: str | None = None) -> Path:
    """The zip ``tools/build_extension.py`` produced for ``platform_name`` (default: this machine)."""
    manifest = load_manifest()
    plat = (platform_name or blender_platform()).replace("-", "_")
    zip_path = Path(dist_dir) / f"{manifest['id']}-{manifest['version']}-{plat}.zip"
    if not zip_path.is_file():
        found = ", ".join(p.name for p in sorted(Path(dist_dir).glob("*.zip"))) or "none"
        raise FileNotFoundError(
            f"{zip_path} not found (zips present: {found}); build it with "
            "`python tools/build_extension.py --blender-python <python with bpy> --output-dir dist`"
        )
    return zip_path


def blender_ext_cli() -> Path:
    """``blender_ext.py`` from this interpreter's bpy, located without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("bpy is not installed in this interpreter")
    found = sorted(Path(spec.submodule_search_locations[0]).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise RuntimeError("bl_pkg/cli/blender_ext.py not found in the bpy module")
    return found[-1]


def extension_site_packages() -> Path:
    """Where Blender extracts extension wheels (needs bpy)."""
    import bpy

    return _site_packages_under(Path(bpy.utils.user_resource("EXTENSIONS")))


def _zip_manifest(zip_path: Path) -> dict:
    with zipfile.ZipFile(zip_path) as zf:
        return tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))


def install_extension(zip_path: Path, repo: str = REPO) -> str:
    """Install ``zip_path`` like "Install from Disk" does and return the add-on module name.

    Raises :class:`ExtensionInstallError` if the install, enabling, or wheel setup failed.
    """
    import addon_utils
    import bpy

    zip_path = Path(zip_path).resolve()
    manifest = _zip_manifest(zip_path)
    module = f"bl_ext.{repo}.{manifest['id']}"

    # bl_pkg provides the extensions.* operators; enabled by default but be explicit.
    if "bl_pkg" not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module="bl_pkg")

    repos = {r.module: r for r in bpy.context.preferences.extensions.repos}
    if repo not in repos:
        raise ExtensionInstallError(f"extension repository {repo!r} not found (have: {sorted(repos)})")
    # Refuse to install into the real home directory.
    redirected = os.environ.get("BLENDER_USER_EXTENSIONS")
    if not redirected or Path(redirected).resolve() not in Path(repos[repo].directory).resolve().parents:
        raise ExtensionInstallError(
            f"repository {repo!r} lives at {repos[repo].directory}, not under $BLENDER_USER_EXTENSIONS; "
            "call prepare_user_dirs() before importing bpy"
        )

    try:
        result = bpy.ops.extensions.package_install_files(
            filepath=str(zip_path), repo=repo, enable_on_install=True,
        )
    except RuntimeError as ex:  # Operator ERROR reports surface as RuntimeError.
        raise ExtensionInstallError(f"installing {zip_path.name} failed: {ex}") from ex
    if result != {"FINISHED"}:
        raise ExtensionInstallError(f"installing {zip_path.name} returned {result}")

    if module not in bpy.context.preferences.addons or not addon_utils.check(module)[1]:
        raise ExtensionInstallError(f"{module} was installed but is not enabled")
    try:
        importlib.import_module(module)
    except ImportError as ex:
        raise ExtensionInstallError(f"{module} is enabled but not importable: {ex}") from ex

    _check_wheels_extracted(manifest)
    return module


def _check_wheels_extracted(manifest: dict) -> None:
    site_packages = extension_site_packages()
    # "name-version" of every bundled distribution; one dist-info per distribution is expected.
    dists = {"-".join(Path(w).name.split("-")[:2]) for w in manifest.get("wheels", [])}
    missing = [d for d in sorted(dists) if not (site_packages / f"{d}.dist-info").is_dir()]
    if missing:
        raise ExtensionInstallError(
            f"bundled wheels not extracted into {site_packages}: {', '.join(missing)}"
        )


def reenable_after_factory_reset(module: str) -> None:
    """Re-enable ``module`` after ``read_factory_settings`` dropped it (no-op if still enabled)."""
    import addon_utils
    import bpy

    if module in bpy.context.preferences.addons and addon_utils.check(module)[1]:
        return
    # Going through the operator also re-syncs the extension's wheels, as the UI does.
    bpy.ops.preferences.addon_enable(module=module)
    if module not in bpy.context.preferences.addons:
        raise ExtensionInstallError(f"could not re-enable {module} after factory reset")
