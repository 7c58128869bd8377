"""The extension's version, read once from blender_manifest.toml.

``bl_info`` (read by Blender without running the package) and pyproject.toml repeat it as literals;
tests/test_habits.py checks that they agree with the manifest.
"""
from __future__ import annotations

import re
from pathlib import Path

MANIFEST = Path(__file__).resolve().parent.parent / "blender_manifest.toml"


def read_version(path: Path = MANIFEST) -> str:
    text = path.read_text(encoding="utf-8")
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10 (official Blender 3.x builds): the one line is enough
        found = re.search(r'^version\s*=\s*"([^"]+)"', text, re.MULTILINE)
        if found is None:
            raise ValueError(f"no version in {path}") from None
        return found.group(1)
    return tomllib.loads(text)["version"]


VERSION = read_version()
