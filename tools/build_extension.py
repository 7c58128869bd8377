#!/usr/bin/env python3
"""Build the Stunt Double extension zips (one per platform) with Blender's own extension CLI.

Usage::

    python tools/build_extension.py --blender-python .venv/bpy50/bin/python --output-dir dist
    python tools/build_extension.py --blender-python .venv/bpy50/bin/python --output-dir dist-mj401 --mujoco 4.0.1

Steps: fetch the wheels listed in ``blender_manifest.toml`` into ``wheels/`` (gitignored) with
``pip download``, check them against the sha256 pins below, run ``blender_ext.py build
--split-platforms`` and ``blender_ext.py validate`` on every zip, then print the zip paths.
``--mujoco VERSION`` bundles another pinned mujoco-core release instead of the manifest's (the
sources are staged in a temporary copy whose manifest names that release's wheels).
"""

from __future__ import annotations

import argparse
import hashlib
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

if sys.version_info < (3, 11):
    sys.exit("build_extension.py: Python >= 3.11 is required (for tomllib)")
import tomllib

REPO_ROOT = Path(__file__).resolve().parent.parent
MANIFEST = "blender_manifest.toml"

# Pinned so a re-uploaded or tampered wheel can't slip into a release.
# Update together with the manifest's `wheels` list.
WHEEL_SHA256: dict[str, str] = {
    "mujoco_core-4.1.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl":
        "bd020e033ab0679caff92e2776a906ef27b5f0bf729377a56089a7548aef7710",
    "mujoco_core-4.1.0-cp311-cp311-win_amd64.whl":
        "e78d07067f885b01868f88b589d643bb8759b612231bf683c7cf89346d599880",
    "mujoco_core-4.1.0-cp311-cp311-macosx_11_0_arm64.whl":
        "aa6cc91dc1d3502e13de3effb660e4ae1f3eac3ffe1159bdc960e36796c9e841",
    "mujoco_core-4.1.0-cp313-cp313-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl":
        "30daedac2e9f54f2b8cd24228ed831ebea1802d83bae776b5f471c4f09fbf910",
    "mujoco_core-4.1.0-cp313-cp313-win_amd64.whl":
        "7c97d779e9212aa28d931ee10e91b266dc47ca611b85cd8734d0476aa090fcd0",
    "mujoco_core-4.1.0-cp313-cp313-macosx_11_0_arm64.whl":
        "085b790f38081a12cea7c3dfede8c2129d4048288c227463e55387b157646279",
    # 4.0.1, the oldest supported engine: `--mujoco 4.0.1` builds zips that bundle it (make test runs one).
    "mujoco_core-4.0.1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl":
        "be28c0c7587347ef996b4de0487264e9da296282082b092bae211a9163e9aed6",
    "mujoco_core-4.0.1-cp311-cp311-win_amd64.whl":
        "e6bdf0b7a4d7381ff199b0172f192d2a2c79dc31d48dabb8d8121863554a8f8a",
    "mujoco_core-4.0.1-cp311-cp311-macosx_11_0_arm64.whl":
        "2a898046fab1961b57b07bc199620d57c695eac19c3b49f6fd906cd29e5cc11f",
    "mujoco_core-4.0.1-cp313-cp313-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl":
        "578c67b41be8a715b488f1f1b6bab13534f11c020d407b9605826f72eed086b3",
    "mujoco_core-4.0.1-cp313-cp313-win_amd64.whl":
        "767f1c1f1f8e0126b7175c06303f630546b512005bb19744690a0bf941dc4855",
    "mujoco_core-4.0.1-cp313-cp313-macosx_11_0_arm64.whl":
        "918f0127ceb56faacb1374ae6bf49f2e426d4cc11a8b98939ccfbbcb9ebab7e8",
}

# Locates bpy without importing it: importing bpy starts Blender and touches ~/.config/blender.
_FIND_BPY = (
    "import importlib.util as u; s = u.find_spec('bpy'); "
    "print(s.submodule_search_locations[0] if s and s.submodule_search_locations else '')"
)


class BuildError(Exception):
    pass


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def load_manifest(source_dir: Path) -> dict:
    path = source_dir / MANIFEST
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as ex:
        raise BuildError(f"cannot read {path}: {ex}") from ex


def find_blender_ext(blender_python: str) -> Path:
    """Return the ``blender_ext.py`` shipped with the bpy module of ``blender_python``."""
    proc = subprocess.run([blender_python, "-c", _FIND_BPY], capture_output=True, text=True)
    bpy_dir = proc.stdout.strip()
    if proc.returncode != 0 or not bpy_dir:
        raise BuildError(f"no bpy module importable by {blender_python!r}\n{proc.stderr.strip()}")
    found = sorted(Path(bpy_dir).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"blender_ext.py not found under {bpy_dir}")
    return found[-1]


def pip_download_args(filename: str) -> list[str]:
    """pip arguments that select exactly the wheel ``filename`` (PEP 427 name)."""
    parts = filename.removesuffix(".whl").split("-")
    if len(parts) not in (5, 6):
        raise BuildError(f"not a wheel filename: {filename}")
    name, version, python_tag, abi_tag, platform_tag = parts[0], parts[1], *parts[-3:]
    args = ["--no-deps", "--only-binary=:all:", f"{name}=={version}"]
    # Compressed tag sets (`manylinux_2_27_x86_64.manylinux_2_28_x86_64`) need every member.
    for plat in platform_tag.split("."):
        args += ["--platform", plat]
    for py in python_tag.split("."):
        if py.startswith("cp"):
            args += ["--implementation", "cp", "--python-version", py[2:]]
    for abi in abi_tag.split("."):
        args += ["--abi", abi]
    return args


def ensure_wheels(source_dir: Path, wheels_rel: list[str], pip_python: str) -> None:
    for rel in wheels_rel:
        dest = (source_dir / rel).resolve()
        name = dest.name
        expected = WHEEL_SHA256.get(name)
        if expected is None:
            raise BuildError(f"{name} has no sha256 pin; add it to WHEEL_SHA256 in {Path(__file__).name}")
        if not dest.exists():
            print(f"downloading {name}", flush=True)
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [pip_python, "-m", "pip", "download", "--disable-pip-version-check",
                       "--quiet", "-d", tmp, *pip_download_args(name)]
                if subprocess.run(cmd).returncode != 0:
                    raise BuildError(f"pip download failed for {name}: {' '.join(cmd)}")
                got = Path(tmp) / name
                if not got.exists():
                    names = ", ".join(p.name for p in Path(tmp).iterdir())
                    raise BuildError(f"pip fetched {names or 'nothing'} instead of {name}")
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(got, dest)
        actual = sha256_of(dest)
        if actual != expected:
            raise BuildError(
                f"sha256 mismatch for {dest}\n  expected {expected}\n  actual   {actual}\n"
                "Delete the file to re-download, or update the pin if the change is intended."
            )
    listed = {Path(rel).name for rel in wheels_rel}
    for stray in sorted((source_dir / "wheels").glob("*.whl")):
        if stray.name not in listed and stray.name not in WHEEL_SHA256:
            # Harmless (the manifest excludes wheels/ except listed wheels), but worth knowing.
            print(f"note: ignoring unlisted wheel {stray.relative_to(source_dir)}")


def run_cli(python: str, blender_ext: Path, *args: str) -> None:
    cmd = [python, str(blender_ext), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"`{' '.join(cmd)}` failed:\n{output}")


_STAGE_IGNORE = shutil.ignore_patterns(".git", ".venv", "dist*", "build", "wheels", "out", "tests", "tools", "docs",
                                       "__pycache__", ".pytest_cache", "*.blend", "*.blend1")


def stage_with_mujoco(source_dir: Path, version: str, stage: Path) -> Path:
    """A copy of the extension sources in ``stage`` whose manifest bundles mujoco-core ``version``."""
    text = (source_dir / MANIFEST).read_text(encoding="utf-8")
    staged, count = re.subn(r"mujoco_core-[0-9][0-9A-Za-z.]*-", f"mujoco_core-{version}-", text)
    if not count:
        raise BuildError(f"{MANIFEST} lists no mujoco_core wheels to swap for {version}")
    shutil.copytree(source_dir, stage, ignore=_STAGE_IGNORE)
    (stage / MANIFEST).write_text(staged, encoding="utf-8")
    # Downloads land in (and are reused from) the real wheels/ folder.
    (source_dir / "wheels").mkdir(exist_ok=True)
    (stage / "wheels").symlink_to(source_dir / "wheels", target_is_directory=True)
    return stage


def build(source_dir: Path, output_dir: Path, blender_python: str, blender_ext: Path | None,
          mujoco: str | None = None) -> list[Path]:
    if mujoco:
        with tempfile.TemporaryDirectory(prefix="stunt_double_stage_") as tmp:
            stage = stage_with_mujoco(source_dir, mujoco, Path(tmp) / source_dir.name)
            return build(stage, output_dir, blender_python, blender_ext)
    manifest = load_manifest(source_dir)
    if not (source_dir / "__init__.py").exists():
        raise BuildError(f"{source_dir}/__init__.py is missing; nothing to package")
    platforms: list[str] = manifest.get("platforms") or []
    if not platforms:
        raise BuildError("manifest declares no `platforms`; --split-platforms needs them")

    blender_ext = blender_ext or find_blender_ext(blender_python)
    pip_python = blender_python if _has_pip(blender_python) else sys.executable
    ensure_wheels(source_dir, manifest.get("wheels") or [], pip_python)

    # Blender 4.2's CLI does not create the output directory itself.
    output_dir.mkdir(parents=True, exist_ok=True)
    run_cli(blender_python, blender_ext, "build", "--split-platforms",
            "--source-dir", str(source_dir), "--output-dir", str(output_dir))

    zips = [output_dir / f"{manifest['id']}-{manifest['version']}-{p.replace('-', '_')}.zip" for p in platforms]
    for zip_path in zips:
        if not zip_path.exists():
            raise BuildError(f"build reported success but {zip_path} is missing")
        run_cli(blender_python, blender_ext, "validate", str(zip_path))
    return zips


def _has_pip(python: str) -> bool:
    return subprocess.run([python, "-m", "pip", "--version"], capture_output=True).returncode == 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--blender-python", default=sys.executable,
                        help="Python interpreter with the bpy module installed (default: this one)")
    parser.add_argument("--output-dir", type=Path, default=REPO_ROOT / "dist")
    parser.add_argument("--source-dir", type=Path, default=REPO_ROOT,
                        help="extension root containing blender_manifest.toml (default: repo root)")
    parser.add_argument("--blender-ext", type=Path, default=None,
                        help="explicit path to bl_pkg/cli/blender_ext.py (default: found via bpy)")
    parser.add_argument("--mujoco", default=None, metavar="VERSION",
                        help="bundle this pinned mujoco-core release instead of the manifest's (e.g. 4.0.1)")
    args = parser.parse_args(argv)
    try:
        zips = build(args.source_dir.resolve(), args.output_dir.resolve(), args.blender_python, args.blender_ext,
                     args.mujoco)
    except BuildError as ex:
        print(f"build_extension: error: {ex}", file=sys.stderr)
        return 1
    for zip_path in zips:
        print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
