"""make bench-batch: batch throughput with 1 and 2 workers, and the batch's overhead per job (issue 14).

A 12-job manifest (10 library clips cut from the shared Bandai and CMU clips, 2 shot .blend files made
here) is baked three ways, every job in a fresh Blender process as the batch runs it:

- single: each job's own process started by hand, one after the other, exactly the command the batch
  task starts (``blender_task.py SPEC``, the single-shot ``simulate`` code on the pip ``bpy`` module), with
  the same environment (one BLAS thread): what a shell loop of single-shot commands costs;
- ``stunt-double batch --workers 1`` and ``--workers 2`` (``--force``, so nothing is skipped).

The three are interleaved, ``--rounds`` times (default 3) in a rotating order, so load from other
processes on the machine falls on all of them alike; the figures are medians over the rounds. Each run
also records the CPU time it used (its processes and their children) and the CPU time every other
process on the machine used meanwhile (``/proc/stat`` minus ours), printed as "other load" in cores.
At the end the 2-worker batch runs once more without ``--force``: every job is unchanged and skipped.
Where the kernel shares the CPU between sessions (Linux ``sched_autogroup``), a busy other session caps
this one at one core; the bench says so when it sees both.

overhead = (batch with 1 worker - single) / single, wall time, whole batch (cluster start and stop,
hashing, records, summary and the tasks); the CPU-time overhead is printed beside it.
The last line printed is ``batch: throughput 2 workers / 1 worker = X.XX, overhead Y %`` (medians).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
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


class Meter:
    """Wall time, our CPU time (children included) and the other processes' CPU time over a run."""

    def __enter__(self):
        self.wall0, self.cpu0, self.busy0 = time.perf_counter(), _our_cpu(), _machine_busy()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall0
        self.cpu = _our_cpu() - self.cpu0
        busy = _machine_busy() - self.busy0
        self.other = max(busy - self.cpu, 0.0) / self.wall if self.wall > 0 else 0.0  # cores
        return False


def _our_cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _machine_busy() -> float:
    """CPU seconds every process on the machine has used (user, nice, system, irq, softirq), from /proc/stat."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except OSError:
        return 0.0
    return sum(fields[i] for i in (0, 1, 2, 5, 6)) / os.sysconf("SC_CLK_TCK")


def run_single(manifest: Path, out: Path, env: dict) -> Meter:
    """Every job's process in turn, by hand: the single-shot baseline, in the batch task's environment."""
    jobs, _ = manifest_mod.load(manifest, out)
    ctx = {"out_dir": str(out), "blender": None, "python": sys.executable, "addon_path": str(REPO)}
    child_env = {**env, **task.THREAD_ENV}
    with Meter() as m:
        for job in jobs:
            job_dir = out / "jobs" / job.id
            job_dir.mkdir(parents=True, exist_ok=True)
            for target in (job.output, job.clip_output):
                if target:
                    Path(target).parent.mkdir(parents=True, exist_ok=True)
            cmds, spec = task.commands(job, ctx, job_dir, job_dir / "spec.json")
            (job_dir / "spec.json").write_text(json.dumps(spec))
            for cmd in cmds:
                proc = subprocess.run(cmd, env=child_env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
                if proc.returncode != 0:
                    sys.exit(f"bench_batch: single-shot run of {job.id} failed ({proc.returncode})")
    return m


def run_batch(manifest: Path, out: Path, env: dict, workers: int, force: bool = True) -> Meter:
    with Meter() as m:
        proc = subprocess.run([sys.executable, "-m", "stunt_double_batch", "batch", str(manifest), "--workers",
                               str(workers), "--out", str(out)] + (["--force"] if force else []), env=env,
                              capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"bench_batch: the batch with {workers} worker(s) failed:\n{proc.stdout}{proc.stderr}")
    records = [json.loads(p.read_text()) for p in (out / "jobs").rglob("record.json")]
    m.in_tasks = sum(r["wall_time_s"] for r in records)
    m.task_cpu = sum(r.get("cpu_time_s", 0.0) for r in records)  # the Blender processes' own
    return m


def _autogroup() -> bool:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def _median(values: list[float]) -> float:
    return statistics.median(values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="capture seconds per job (default 2)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the three runs (default 3)")
    args = parser.parse_args()
    env = batch_env()
    kinds = ("single", "1 worker", "2 workers")
    runs: dict[str, list[Meter]] = {k: [] for k in kinds}
    with tempfile.TemporaryDirectory(prefix="stunt_double_bench_batch_") as tmp:
        root = Path(tmp)
        manifest = build(root, args.seconds)
        jobs, _ = manifest_mod.load(manifest, root / "single")
        n = len(jobs)
        print(f"bench-batch: {n} jobs ({sum(j.kind == 'shot' for j in jobs)} shots, "
              f"{sum(j.kind == 'clip' for j in jobs)} library clips), {args.seconds:g} s of capture each, "
              f"{args.rounds} interleaved round(s) on {os.cpu_count()} cores")
        for r in range(args.rounds):
            order = kinds[r % 3:] + kinds[:r % 3]
            for kind in order:
                if kind == "single":
                    m = run_single(manifest, root / "single", env)
                else:
                    workers = 1 if kind == "1 worker" else 2
                    m = run_batch(manifest, root / f"w{workers}", env, workers)
                runs[kind].append(m)
                extra = (f" ({m.task_cpu:.1f} s in Blender), {m.in_tasks:.1f} s wall in the tasks"
                         if kind != "single" else "")
                print(f"  round {r + 1} {kind:>9}: {m.wall:5.1f} s wall ({n / m.wall * 60:4.1f} jobs/min), "
                      f"{m.cpu:5.1f} s CPU{extra}; cores used {m.cpu / m.wall:.2f}, other load {m.other:.2f} "
                      "cores", flush=True)
        again = run_batch(manifest, root / "w2", env, 2, force=False)
    wall = {k: _median([m.wall for m in v]) for k, v in runs.items()}
    cpu = {k: _median([m.cpu for m in v]) for k, v in runs.items()}
    other = _median([m.other for v in runs.values() for m in v])
    ratios = [a.wall / b.wall for a, b in zip(runs["1 worker"], runs["2 workers"])]
    overheads = [(a.wall - s.wall) / s.wall * 100 for a, s in zip(runs["1 worker"], runs["single"])]
    in_tasks = _median([m.in_tasks for m in runs["1 worker"]])
    print(f"single-shot processes in turn: {wall['single']:.1f} s ({n / wall['single'] * 60:.1f} jobs/min, "
          f"{wall['single'] / n:.2f} s per job), {cpu['single']:.1f} s CPU")
    print(f"batch, 1 worker:  {wall['1 worker']:.1f} s ({n / wall['1 worker'] * 60:.1f} jobs/min), "
          f"{cpu['1 worker']:.1f} s CPU; {in_tasks:.1f} s in the tasks, "
          f"{wall['1 worker'] - in_tasks:.1f} s for the cluster's start and stop, hashing and the summary")
    print(f"batch, 2 workers: {wall['2 workers']:.1f} s ({n / wall['2 workers'] * 60:.1f} jobs/min), "
          f"{cpu['2 workers']:.1f} s CPU")
    print(f"per round: ratio {', '.join(f'{x:.2f}' for x in ratios)}; overhead "
          f"{', '.join(f'{x:+.0f} %' for x in overheads)}; other processes' load (median) {other:.2f} cores")
    cpu_overhead = (cpu["1 worker"] - cpu["single"]) / cpu["single"] * 100
    task_cpu = _median([m.task_cpu for m in runs["1 worker"]])
    print(f"CPU-time overhead, 1 worker against single: {cpu_overhead:+.0f} % (Blender processes "
          f"{task_cpu:.1f} s against {cpu['single']:.1f} s, Dask and the batch's own work "
          f"{cpu['1 worker'] - task_cpu:.1f} s)")
    if other > 0.3 and _autogroup():
        print(f"note: the kernel shares the CPU between sessions (sched_autogroup_enabled = 1): while another "
              f"session keeps a core busy (here {other:.2f} cores), this one gets one core at most, so the "
              f"2-worker batch used {_median([m.cpu / m.wall for m in runs['2 workers']]):.2f} cores and the ratio "
              "stays near 1; it needs an otherwise idle machine")
    print(f"rerun, nothing changed: {again.wall:.1f} s ({again.wall / wall['2 workers'] * 100:.0f} % of the "
          "2-worker run)")
    print(f"batch: throughput 2 workers / 1 worker = {_median(ratios):.2f}, overhead {_median(overheads):.0f} %")


if __name__ == "__main__":
    main()
