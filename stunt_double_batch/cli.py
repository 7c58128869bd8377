"""``stunt-double batch MANIFEST [--workers N] [--scheduler tcp://host:8786] [--out DIR] [--blender PATH]``.

Exit codes: 0 every job baked or unchanged, 1 some job failed (the others
still ran), 2 a bad manifest or bad arguments.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys

from . import manifest

PROG = "stunt-double"
# Shots run `blender -b FILE -c stunt_double simulate`: command-line commands (-c) came with Blender 4.2,
# as did the extension platform and the exporters' options the clip tasks use.
MIN_BLENDER = (4, 2)


def blender_version(path: str) -> tuple[int, int] | None:
    """(major, minor) from ``blender --version``, or None when it does not say."""
    try:
        out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=120,
                             stdin=subprocess.DEVNULL).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    found = re.search(r"^Blender (\d+)\.(\d+)", out, re.MULTILINE)
    return (int(found[1]), int(found[2])) if found else None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Stunt Double batch bakes of shots and mocap libraries on Dask.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    batch = sub.add_parser(
        "batch", help="bake every shot and library clip a TOML manifest lists",
        description="Bake every job of MANIFEST, each in its own Blender process, on a local Dask cluster (one "
                    "worker per core) or an existing scheduler. Unchanged jobs (same inputs, settings and "
                    "Stunt Double) are skipped; a failed job is reported and the others go on.")
    batch.add_argument("manifest", metavar="MANIFEST", help="the batch manifest (.toml)")
    batch.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local cluster (default: one per core)")
    batch.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on an existing Dask scheduler, e.g. tcp://host:8786, instead of a local cluster; "
                            "the workers need this package, the inputs and the output folder at the same paths")
    batch.add_argument("--out", metavar="DIR",
                       help="output folder: records, summary.csv, summary.html, library clips and, when given, "
                            "the baked shots (default: MANIFEST_batch beside the manifest; shots beside their "
                            "input as NAME_stunt_double.blend)")
    batch.add_argument("--blender", metavar="PATH",
                       help="Blender binary with Stunt Double installed (default: the pip bpy module)")
    batch.add_argument("--python", metavar="PATH",
                       help="without --blender: the Python with the bpy module on the workers "
                            "(default: the worker's own)")
    batch.add_argument("--force", action="store_true", help="bake every job, changed or not")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "batch":
        parser.print_help(sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be at least 1")
    if args.workers is not None and args.scheduler:
        parser.error("--workers is for the local cluster; an existing scheduler has its own workers")
    blender = None
    if args.blender:
        blender = shutil.which(args.blender) or args.blender
        if not (os.path.isfile(blender) and os.access(blender, os.X_OK)):
            print(f"{PROG}: error: --blender {args.blender}: not an executable", file=sys.stderr)
            return 2
        version = blender_version(blender)
        if version is None:
            print(f"{PROG}: error: --blender {args.blender}: `{blender} --version` does not name a Blender version",
                  file=sys.stderr)
            return 2
        if version < MIN_BLENDER:
            print(f"{PROG}: error: --blender {args.blender} is Blender {version[0]}.{version[1]}; the batch needs "
                  f"Blender {MIN_BLENDER[0]}.{MIN_BLENDER[1]} or later (`blender -c stunt_double`)", file=sys.stderr)
            return 2
    try:
        jobs, out = manifest.load(args.manifest, args.out)
    except manifest.ManifestError as ex:
        print(f"{PROG}: error: {ex}", file=sys.stderr)
        return 2
    try:
        from . import engine
    except ImportError as ex:
        print(f"{PROG}: error: {ex}; install the batch extra: pip install 'stunt-double[batch]'", file=sys.stderr)
        return 2
    try:
        result = engine.run(jobs, out, workers=args.workers, scheduler=args.scheduler, blender=blender,
                            python=args.python, force=args.force,
                            title=f"Stunt Double batch: {os.path.basename(args.manifest)}")
    except engine.BatchError as ex:
        print(f"{PROG}: error: {ex}", file=sys.stderr)
        return 2
    return 1 if result["failed"] else 0
