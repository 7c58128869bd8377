"""Content hashes for resuming: a job's inputs, settings and the Stunt Double that bakes it."""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import tomllib
from dataclasses import asdict
from pathlib import Path

from .manifest import Job

FORMAT = 1  # bump when the record or the outputs change meaning
PACKAGE_ROOT = Path(__file__).resolve().parent.parent


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def addon_source() -> Path | None:
    """The add-on source tree beside this package (a checkout or an sdist), if there is one."""
    if (PACKAGE_ROOT / "blender_manifest.toml").is_file() and (PACKAGE_ROOT / "addon" / "cli.py").is_file():
        return PACKAGE_ROOT
    try:
        import importlib.util

        spec = importlib.util.find_spec("stunt_double")  # pip install of the repository
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return None


def stunt_double_version(source: Path | None) -> str:
    if source is not None and (source / "blender_manifest.toml").is_file():
        with (source / "blender_manifest.toml").open("rb") as fh:
            return tomllib.load(fh)["version"]
    try:
        return importlib.metadata.version("stunt-double")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def source_digest(source: Path | None) -> str | None:
    """sha256 over the add-on's Python sources: a code change re-bakes even without a version bump."""
    if source is None:
        return None
    h = hashlib.sha256()
    files = [source / "__init__.py"] + sorted(p for d in ("addon", "sim", "operators", "panels")
                                              for p in (source / d).rglob("*.py"))
    for p in files:
        if p.is_file():
            h.update(p.relative_to(source).as_posix().encode() + b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()


def engine_identity(blender: str | None, python: str | None) -> dict:
    """What runs the bake: the Blender binary (path, size, mtime) or the bpy module's version."""
    if blender:
        st = os.stat(blender)
        return {"blender": os.path.realpath(blender), "size": st.st_size, "mtime": int(st.st_mtime)}
    try:
        bpy_version = importlib.metadata.version("bpy") if python is None else None
    except importlib.metadata.PackageNotFoundError:
        bpy_version = None
    return {"bpy": bpy_version, "python": python}


def job_hash(job: Job, identity: dict) -> str:
    """sha256 of the job (paths, settings, range, import settings, options), its input's bytes and ``identity``."""
    payload = {"format": FORMAT, "job": asdict(job), "input_sha256": file_sha256(job.input), "identity": identity}
    if job.clip_format == "gltf" and job.input.lower().endswith(".gltf"):
        for sib in sorted(Path(job.input).parent.glob(Path(job.input).stem + "*.bin")):
            payload.setdefault("buffers", {})[sib.name] = file_sha256(sib)
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()
