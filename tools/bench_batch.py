"""make bench-batch: batch throughput with 1 and 2 workers, and the batch's overhead per job (issue 14).

A 12-job manifest (10 library clips cut from the shared Bandai and CMU clips, 2 shot .blend files made
here) is baked three ways, every job in a fresh Blender process as the batch runs it:

- single: each job's Blender process started by hand, one after the other (what a shell loop of
  single-shot commands costs);
- ``stunt-double batch --workers 1`` and ``--workers 2`` (``--force``, so nothing is skipped);
- the 2-worker batch once more without ``--force``: every job is unchanged and skipped.

overhead = (batch with 1 worker - single) / single: the cost of Dask, hashing and the records per job.
The last line printed is ``batch: throughput 2 workers / 1 worker = X.XX, overhead Y %``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("STUNT_DOUBLE_DATA", REPO.parent / "shared" / "data"))
sys.path.insert(0, str(REPO))

from stunt_double_batch import manifest as manifest_mod  # noqa: E402
from stunt_double_batch import task  # noqa: E402

SCALE = {"bandai_namco_dataset1": 0.01, "cmu_cgspeed_motionbuilder": 0.056444, "cmu_cgspeed_3dsmax": 0.056444}


def cut_bvh(src: Path, dst: Path, first: int, frames: int) -> None:
    head, motion = src.read_text().split("MOTION", 1)
    lines = motion.strip().splitlines()
    frame_time = next(ln for ln in lines[:3] if ln.startswith("Frame Time"))
    data = [ln for ln in lines if ln and ln[0] in "-0123456789."][first:first + frames]
    dst.write_text(f"{head}MOTION\nFrames: {len(data)}\n{frame_time}\n" + "\n".join(data) + "\n")


def build(root: Path, seconds: float) -> Path:
    """Clips and shots under ``root``; returns the manifest."""
    clips = sorted((DATA / "bvh").glob("*/*.bvh"))
    if not clips:
        sys.exit(f"bench_batch: no BVH clips under {DATA / 'bvh'} (set STUNT_DOUBLE_DATA)")
    libs = []
    n = 0
    for window in range(2):
        for clip in clips:
            if n == 10:
                break
            fps = round(1.0 / float(next(ln for ln in clip.read_text().splitlines()[:400]
                                         if ln.startswith("Frame Time")).split()[-1]))
            frames = int(seconds * fps)
            folder = root / "clips" / clip.parent.name
            folder.mkdir(parents=True, exist_ok=True)
            cut_bvh(clip, folder / f"{clip.stem}_w{window}.bvh", 1 + window * frames, frames)
            n += 1
    for folder in sorted((root / "clips").iterdir()):
        libs.append(f'[[library]]\nname = "{folder.name}"\nclips = "clips/{folder.name}/*.bvh"\n'
                    f"scale = {SCALE.get(folder.name, 1.0)}\n")
    script = (
        "import bpy, sys\n"
        "for n, (clip, out) in enumerate(zip(sys.argv[1::2], sys.argv[2::2])):\n"
        "    bpy.ops.wm.read_homefile(use_empty=True)\n"
        "    bpy.ops.import_anim.bvh(filepath=clip, global_scale=0.01, update_scene_fps=True,"
        " update_scene_duration=True)\n"
        "    bpy.context.object.name = 'Hero'\n"
        "    bpy.ops.wm.save_as_mainfile(filepath=out)\n")
    bandai = DATA / "bvh" / "bandai_namco_dataset1"
    shots = [(bandai / "dataset-1_kick_normal_001.bvh", root / "kick.blend"),
             (bandai / "dataset-1_punch_normal_001.bvh", root / "punch.blend")]
    subprocess.run([sys.executable, "-c", script, *[str(p) for pair in shots for p in pair]], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = 1 + int(seconds * 30)
    shot_tables = "".join(f'[[shot]]\nname = "{b.stem}"\nblend = "{b.name}"\narmatures = ["Hero"]\n'
                          f"start = 2\nend = {end}\n" for _, b in shots)
    path = root / "bench.toml"
    path.write_text("[defaults]\npreview_frames = 4\n\n" + shot_tables + "".join(libs))
    return path


def batch_env() -> dict:
    site = os.environ.get("STUNT_DOUBLE_BATCH_SITE")
    if not site:
        found = sorted((REPO / ".venv" / "batch" / "lib").glob("python*/site-packages"))
        if not found:
            sys.exit("bench_batch: .venv/batch (dask) is missing: make .venv/batch/.ready")
        site = str(found[-1])
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), site])}


def run_single(manifest: Path, out: Path, env: dict) -> float:
    """Every job's Blender process in turn, by hand: the single-shot baseline."""
    jobs, _ = manifest_mod.load(manifest, out)
    ctx = {"out_dir": str(out), "blender": None, "python": sys.executable, "addon_path": str(REPO)}
    t = time.perf_counter()
    for job in jobs:
        job_dir = out / "jobs" / job.id
        job_dir.mkdir(parents=True, exist_ok=True)
        for target in (job.output, job.clip_output):
            if target:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
        cmds, spec = task.commands(job, ctx, job_dir, job_dir / "spec.json")
        (job_dir / "spec.json").write_text(json.dumps(spec))
        for cmd in cmds:
            proc = subprocess.run(cmd, env={**env, **task.THREAD_ENV}, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.STDOUT)
            if proc.returncode != 0:
                sys.exit(f"bench_batch: single-shot run of {job.id} failed ({proc.returncode})")
    return time.perf_counter() - t


def run_batch(manifest: Path, out: Path, env: dict, workers: int, force: bool = True) -> float:
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "stunt_double_batch", "batch", str(manifest), "--workers",
                           str(workers), "--out", str(out)] + (["--force"] if force else []), env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"bench_batch: the batch with {workers} worker(s) failed:\n{proc.stdout}{proc.stderr}")
    print("   " + proc.stdout.strip().splitlines()[-2])
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="capture seconds per job (default 2)")
    args = parser.parse_args()
    env = batch_env()
    with tempfile.TemporaryDirectory(prefix="stunt_double_bench_batch_") as tmp:
        root = Path(tmp)
        manifest = build(root, args.seconds)
        jobs, _ = manifest_mod.load(manifest, root / "single")
        print(f"bench-batch: {len(jobs)} jobs ({sum(j.kind == 'shot' for j in jobs)} shots, "
              f"{sum(j.kind == 'clip' for j in jobs)} library clips), {args.seconds:g} s of capture each")
        single = run_single(manifest, root / "single", env)
        print(f"single-shot processes in turn: {single:.1f} s ({len(jobs) / single * 60:.1f} jobs/min)")
        one = run_batch(manifest, root / "w1", env, 1)
        in_tasks = sum(json.loads(p.read_text())["wall_time_s"] for p in (root / "w1" / "jobs").rglob("record.json"))
        print(f"batch, 1 worker:  {one:.1f} s ({len(jobs) / one * 60:.1f} jobs/min): {in_tasks:.1f} s in the "
              f"tasks ({(in_tasks - single) / single * 100:+.0f} % against single), {one - in_tasks:.1f} s for "
              "the cluster's start and stop, hashing and the summary")
        two = run_batch(manifest, root / "w2", env, 2)
        print(f"batch, 2 workers: {two:.1f} s ({len(jobs) / two * 60:.1f} jobs/min)")
        again = run_batch(manifest, root / "w2", env, 2, force=False)
        print(f"rerun, nothing changed: {again:.1f} s ({again / two * 100:.0f} % of the first run)")
    print(f"batch: throughput 2 workers / 1 worker = {one / two:.2f}, overhead {(one - single) / single * 100:.0f} %")


if __name__ == "__main__":
    main()
