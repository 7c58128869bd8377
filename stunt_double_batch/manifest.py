"""The batch manifest (TOML) and its expansion into jobs.

A manifest lists shots and libraries; ``[defaults]`` gives values every job
starts from::

    [defaults]
    settling_time = 0.1
    blend_in = 5

    [[shot]]
    name = "hero_push"            # optional, default: the .blend's stem
    blend = "shots/hero.blend"    # relative to the manifest
    armatures = ["Hero"]          # optional when the file has exactly one armature
    start = 100                   # optional, as the single-shot CLI
    end = 220
    joint_strength = 0.6          # any Stunt Double setting
    # output = "baked/hero.blend" # default: under --out, else beside the input
    # overwrite = true            # only then may the input itself be written

    [[library]]
    name = "bandai"
    clips = "/data/bandai/*.bvh"  # a folder (every BVH/FBX/glTF in it) or a glob
    scale = 0.01                  # import settings: scale, up_axis, forward_axis, fps
    save_blend = false            # also keep the baked .blend

Each library clip becomes its own job. Nothing here imports Blender.
"""
from __future__ import annotations

import glob
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

# Manifest key -> option of ``blender -c stunt_double simulate`` (see addon/cli.py).
SETTINGS = {
    "body_mass": "--body-mass",
    "gain_mode": "--gain-mode",
    "settling_time": "--settling-time",
    "root_settling_time": "--root-settling-time",
    "joint_stiffness": "--joint-stiffness",
    "root_stiffness": "--root-stiffness",
    "root_strength": "--root-strength",
    "recover_frames": "--recover-frames",
    "joint_strength": "--joint-strength",
    "blend_in": "--blend-in",
    "blend_out": "--blend-out",
    "next_action": "--next-action",
    "next_frame": "--next-frame",
    "use_root_actuator": None,  # false -> --no-root-actuator
}
IMPORT = {"scale": float, "up_axis": str, "forward_axis": str, "fps": float}
RANGE = {"start": int, "end": int}
# Job options that are neither settings nor import settings.
OPTIONS = {"preview_frames": int, "preview_size": list, "timeout": float, "save_blend": bool,
           "overwrite": bool}
SHOT_KEYS = {"name", "blend", "armatures", "armature", "output"}
LIBRARY_KEYS = {"name", "clips"}
CLIP_FORMATS = {".bvh": "bvh", ".fbx": "fbx", ".glb": "gltf", ".gltf": "gltf"}
AXES = {"X", "Y", "Z", "-X", "-Y", "-Z"}
DEFAULTS = {"preview_frames": 4, "preview_size": [320, 240], "timeout": 0.0, "save_blend": False,
            "overwrite": False}


class ManifestError(ValueError):
    """A manifest that cannot be run; the message names the job and the key."""


@dataclass
class Job:
    """One unit of work: a shot (.blend) or one clip of a library. Plain data, picklable."""

    id: str
    kind: str                 # "shot" or "clip"
    input: str                # absolute path
    settings: dict            # Stunt Double settings (manifest keys)
    armatures: list = field(default_factory=list)
    start: int | None = None
    end: int | None = None
    output: str | None = None  # baked .blend (shots; clips when save_blend)
    clip_output: str | None = None
    clip_format: str | None = None
    import_settings: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)

    def simulate_args(self) -> list[str]:
        """The settings as options of ``-c stunt_double simulate``."""
        args = []
        if self.start is not None:
            args += ["--start", str(self.start)]
        if self.end is not None:
            args += ["--end", str(self.end)]
        for key in sorted(self.settings):
            value = self.settings[key]
            if key == "use_root_actuator":
                if not value:
                    args.append("--no-root-actuator")
                continue
            args += [SETTINGS[key], value if isinstance(value, str) else repr(value)]
        return args


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "job"


def _check(where: str, table: dict, allowed: set) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ManifestError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(allowed))})")


def _typed(where: str, key: str, value, kind):
    if kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind in (str, bool, list) and isinstance(value, kind):
        return value
    raise ManifestError(f"{where}: {key} = {value!r} should be a {kind.__name__}")


def _split(where: str, table: dict) -> tuple[dict, dict, dict, dict]:
    """(settings, import settings, range, options) of one table."""
    settings, imp, rng, opts = {}, {}, {}, {}
    for key, value in table.items():
        if key in SETTINGS:
            if isinstance(value, (dict, list)):
                raise ManifestError(f"{where}: {key} should be a number, string or boolean")
            if key == "use_root_actuator" and not isinstance(value, bool):
                raise ManifestError(f"{where}: use_root_actuator should be true or false")
            settings[key] = value
        elif key in IMPORT:
            imp[key] = _typed(where, key, value, IMPORT[key])
        elif key in RANGE:
            rng[key] = _typed(where, key, value, RANGE[key])
        elif key in OPTIONS:
            opts[key] = _typed(where, key, value, OPTIONS[key])
    for axis in ("up_axis", "forward_axis"):
        if axis in imp and imp[axis].upper() not in AXES:
            raise ManifestError(f"{where}: {axis} = {imp[axis]!r} should be one of {', '.join(sorted(AXES))}")
    return settings, imp, rng, opts


def _clips(where: str, pattern: str, base: Path) -> list[Path]:
    path = Path(os.path.expanduser(pattern))
    if not path.is_absolute():
        path = base / path
    if path.is_dir():
        found = [p for p in path.iterdir() if p.suffix.lower() in CLIP_FORMATS]
    else:
        found = [Path(p) for p in glob.glob(str(path), recursive=True)]
        found = [p for p in found if p.is_file() and p.suffix.lower() in CLIP_FORMATS]
    if not found:
        raise ManifestError(f"{where}: clips = {pattern!r} matches no BVH, FBX or glTF file")
    return sorted(p.resolve() for p in found)


def load(path: str | os.PathLike, out_dir: str | os.PathLike | None = None) -> tuple[list[Job], Path]:
    """The manifest's jobs and the output folder (``out_dir``, else ``<manifest>_batch`` beside it).

    Shots are saved under ``out_dir`` when it is given, else beside their
    input as ``<stem>_stunt_double.blend``; library clips always go under the
    output folder.
    """
    path = Path(path).resolve()
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as ex:
        raise ManifestError(f"cannot read the manifest {path}: {ex.strerror}") from None
    except tomllib.TOMLDecodeError as ex:
        raise ManifestError(f"{path}: not valid TOML: {ex}") from None
    _check("manifest", data, {"defaults", "shot", "library"})
    base = path.parent
    explicit_out = out_dir is not None
    out = Path(out_dir).resolve() if explicit_out else base / f"{path.stem}_batch"
    every = set(SETTINGS) | set(IMPORT) | set(RANGE) | set(OPTIONS)
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ManifestError("[defaults] should be a table")
    _check("[defaults]", defaults, every)
    jobs: list[Job] = []

    def merged(where: str, table: dict):
        d = _split("[defaults]", defaults)
        t = _split(where, table)
        return tuple({**a, **b} for a, b in zip(d, t))

    for n, shot in enumerate(_tables(data, "shot"), 1):
        where = f"[[shot]] {n}"
        _check(where, shot, SHOT_KEYS | every)
        if "blend" not in shot:
            raise ManifestError(f"{where}: 'blend' (the shot's .blend file) is required")
        blend = Path(os.path.expanduser(shot["blend"]))
        blend = (blend if blend.is_absolute() else base / blend).resolve()
        name = _safe(shot.get("name", blend.stem))
        where = f"shot {name!r}"
        settings, imp, rng, opts = merged(where, shot)
        if imp:
            raise ManifestError(f"{where}: import settings ({', '.join(sorted(imp))}) only apply to libraries")
        armatures = shot.get("armatures", [shot["armature"]] if "armature" in shot else [])
        if isinstance(armatures, str):
            armatures = [armatures]
        if not isinstance(armatures, list) or not all(isinstance(a, str) for a in armatures):
            raise ManifestError(f"{where}: armatures should be a list of object names")
        opts = {**DEFAULTS, **opts}
        if "output" in shot:
            output = Path(os.path.expanduser(shot["output"]))
            output = (output if output.is_absolute() else base / output).resolve()
        elif opts["overwrite"]:
            output = blend
        elif explicit_out:
            output = out / "jobs" / name / f"{blend.stem}.blend"
        else:
            output = blend.with_name(f"{blend.stem}_stunt_double.blend")
        if output == blend and not opts["overwrite"]:
            raise ManifestError(f"{where}: the output is the input {blend}; set overwrite = true to allow it")
        jobs.append(Job(id=name, kind="shot", input=str(blend), settings=settings, armatures=armatures,
                        start=rng.get("start"), end=rng.get("end"), output=str(output), options=opts))

    for n, lib in enumerate(_tables(data, "library"), 1):
        where = f"[[library]] {n}"
        _check(where, lib, LIBRARY_KEYS | every)
        if "clips" not in lib or not isinstance(lib["clips"], str):
            raise ManifestError(f"{where}: 'clips' (a folder or a glob of BVH/FBX/glTF files) is required")
        name = _safe(lib.get("name", Path(lib["clips"]).stem))
        where = f"library {name!r}"
        settings, imp, rng, opts = merged(where, lib)
        opts = {**DEFAULTS, **opts}
        for clip in _clips(where, lib["clips"], base):
            fmt = CLIP_FORMATS[clip.suffix.lower()]
            folder = out / "jobs" / name / _safe(clip.stem)
            jobs.append(Job(id=f"{name}/{_safe(clip.stem)}", kind="clip", input=str(clip), settings=settings,
                            start=rng.get("start"), end=rng.get("end"),
                            output=str(folder / f"{clip.stem}.blend") if opts["save_blend"] else None,
                            clip_output=str(folder / clip.name), clip_format=fmt, import_settings=imp,
                            options=opts))

    seen: dict[str, int] = {}
    for job in jobs:
        seen[job.id] = seen.get(job.id, 0) + 1
    dupes = sorted(k for k, v in seen.items() if v > 1)
    if dupes:
        raise ManifestError(f"job names must be unique; repeated: {', '.join(dupes)} (give each a 'name')")
    outputs: dict[str, str] = {}
    for job in jobs:
        for target in (job.output, job.clip_output):
            if target and outputs.setdefault(target, job.id) != job.id:
                raise ManifestError(f"jobs {outputs[target]!r} and {job.id!r} would both write {target}: "
                                    "give one an 'output' or run with --out")
    if not jobs:
        raise ManifestError(f"{path}: the manifest lists no [[shot]] or [[library]]")
    return jobs, out


def _tables(data: dict, key: str) -> list[dict]:
    tables = data.get(key, [])
    if isinstance(tables, dict):
        tables = [tables]
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ManifestError(f"{key} should be written [[{key}]] (an array of tables)")
    return tables
