"""make bench-memory: peak memory of Simulate Range against figures, frames and repeated runs.

Every case runs in a fresh Blender (bpy) process with the built extension installed, so its peak
resident set (``ru_maxrss``) is its own: walkers (a generated walk, 1.2 m apart) and a wall of dynamic
0.3 m boxes across their path, Simulate Range through the operator ``--runs`` times in the same file.
Per case it prints the resident set before the first run (Blender, the add-on, the scene), the peak
after the first run and after the last, and the growth of the peak over the first run's.

    .venv/bpy50/bin/python tools/bench_memory.py [--dist dist] [--quick]

A case by hand: ``--case FIGURES BOXES SECONDS RUNS`` (prints one JSON line).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "tools"))

MARK = "@@memory "
SPACING = 1.2  # m between walkers, side by side
BOX = 0.3      # m, the boxes' side
BOX_ROWS = 4   # boxes per column of the wall


def peak_mb() -> float:
    """This process's peak resident set so far, MB (Linux reports KiB)."""
    import resource  # POSIX only: tests import build() from here on every platform
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def current_mb() -> float:
    import resource
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


def build(work: Path, figures: int, boxes: int, seconds: float):
    """The scene in the open (empty) file; (first walker, start, end)."""
    import bpy
    import demo_scenes
    import synth_bvh
    clip = work / f"walk_{seconds:g}.bvh"
    if not clip.exists():
        synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=seconds + 0.5, fps=30, naming="mixamo"), clip)
    for n in range(figures):
        bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=1.0, update_scene_fps=True,
                                update_scene_duration=True)
        obj = bpy.context.object
        obj.name = f"Walker{n}"
        obj.location.x = (n - (figures - 1) / 2) * SPACING
        obj.stunt_double.enabled = True
    columns = -(-boxes // BOX_ROWS)
    for n in range(boxes):
        col, row = n // BOX_ROWS, n % BOX_ROWS
        demo_scenes.add_box(f"Box{n:03d}", (BOX, BOX, BOX),
                            ((col - (columns - 1) / 2) * (BOX + 0.002), -2.0, BOX / 2 + row * (BOX + 0.002)),
                            role='DYNAMIC', mass=3.0, friction=0.6)
    first = bpy.data.objects["Walker0"]
    demo_scenes.select(first)
    lo, hi = (int(v) for v in first.animation_data.action.frame_range)
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    return first, lo + 1, min(hi, lo + 1 + int(round(seconds * fps)))


def run_case(dist: Path, figures: int, boxes: int, seconds: float, runs: int) -> dict:
    import blender_env
    profile = tempfile.TemporaryDirectory(prefix="stunt_double_memory_")
    blender_env.prepare_user_dirs(Path(profile.name))
    import bpy
    blender_env.install_extension(blender_env.find_extension_zip(dist))
    bpy.ops.wm.read_homefile(use_empty=True)
    _, start, end = build(Path(profile.name), figures, boxes, seconds)
    before = peak_mb()
    peaks, after = [], []
    for _ in range(runs):
        if bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) != {'FINISHED'}:
            raise RuntimeError("Simulate Range did not finish")
        peaks.append(peak_mb())
        after.append(current_mb())
    return {"figures": figures, "boxes": boxes, "seconds": seconds, "frames": end - start, "runs": runs,
            "before": before, "peaks": peaks, "after": after}


def ask(dist: Path, figures: int, boxes: int, seconds: float, runs: int) -> dict:
    """One case in its own process."""
    out = subprocess.run([sys.executable, __file__, "--dist", str(dist), "--case", str(figures), str(boxes),
                          str(seconds), str(runs)], capture_output=True, text=True)
    for line in out.stdout.splitlines():
        if MARK in line:
            return json.loads(line[line.index(MARK) + len(MARK):])
    raise RuntimeError(f"case {figures} figures, {boxes} boxes, {seconds} s failed ({out.returncode}):\n"
                       f"{out.stderr[-3000:]}")


def line(label: str, r: dict) -> str:
    one, last = r["peaks"][0], r["peaks"][-1]
    text = (f"  {label:38s} before {r['before']:7.0f}   peak {one:7.0f}   +{one - r['before']:6.0f}")
    if r["runs"] > 1:
        text += f"   after {r['runs']} runs {last:7.0f} ({last / one:.3f}x)"
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dist", type=Path, default=REPO / "dist")
    ap.add_argument("--case", nargs=4, metavar=("FIGURES", "BOXES", "SECONDS", "RUNS"))
    ap.add_argument("--quick", action="store_true", help="shorter clips, no 8-figure scene")
    args = ap.parse_args(argv)
    if args.case:
        f, b, s, r = args.case
        result = run_case(args.dist, int(f), int(b), float(s), int(r))
        sys.stdout.flush()  # Blender's own report lines may still lack their newline: the mark starts its own
        sys.stdout.write("\n" + MARK + json.dumps(result) + "\n")
        sys.stdout.flush()
        return 0
    seconds = 2.0 if args.quick else 5.0
    print("peak resident set, MB (a fresh process per case; before = Blender, the add-on and the scene)")
    print(f"figures ({seconds:g} s, no boxes):")
    by_figures = {n: ask(args.dist, n, 0, seconds, 1) for n in (1, 2, 4) + (() if args.quick else (8,))}
    for n, r in by_figures.items():
        print(line(f"{n} figure(s)", r), flush=True)
    print("frames (2 figures):")
    by_frames = {s: ask(args.dist, 2, 0, s, 1) for s in (seconds / 2, seconds, 2 * seconds)}
    for s, r in by_frames.items():
        print(line(f"{s:g} s ({r['frames']} frames)", r), flush=True)
    print("repeated runs in one session:")
    big = (4, 40, seconds) if args.quick else (8, 100, 10.0)
    r = ask(args.dist, *big, 3)
    print(line(f"{big[0]} figures + {big[1]} boxes, {big[2]:g} s", r), flush=True)
    _growth("figure", by_figures)
    _growth("second of motion", by_frames)
    return 0


def _growth(unit: str, cases: dict) -> None:
    """The peak's increment over the run (peak - before) per ``unit``, case to case: flat if linear."""
    keys = list(cases)
    inc = [cases[k]["peaks"][0] - cases[k]["before"] for k in keys]
    steps = [f"{(inc[i + 1] - inc[i]) / (keys[i + 1] - keys[i]):.1f}" for i in range(len(keys) - 1)]
    print(f"  increment per {unit} from case to case ({', '.join(f'{k:g}' for k in keys)}): "
          + ", ".join(steps) + " MB")


if __name__ == "__main__":
    sys.exit(main())
