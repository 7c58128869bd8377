"""make bench: speed ratios measured in one run (no absolute timing claims).

- simulate / raw mj_step: the controlled simulation's wall time against plain
  mj_step calls on the same model for the same number of steps;
- (sampling + bake) / simulate: Blender-side cost against the physics;
- real-time factor: simulated seconds per wall second.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "tools"))

import blender_env  # noqa: E402
import synth_bvh  # noqa: E402


def raw_step_time(model, qpos, qvel, substeps: int) -> float:
    """Plain mj_step on the same model, the same number of steps, from the states the run went through.

    Restarting each control step from the recorded state keeps the contacts
    (the expensive part) the same as in the controlled run; the state copy
    is timed too, which only favours the controller.
    """
    import mujoco
    data = mujoco.MjData(model)
    t = time.perf_counter()
    for k in range(len(qpos) - 1):
        data.qpos[:] = qpos[k]
        data.qvel[:] = qvel[k]
        mujoco.mj_step(model, data, substeps)
    return time.perf_counter() - t


def bench_clip(bpy, mod, label: str, bvh: Path, scale: float, seconds: float, fps: float | None = None) -> None:
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(bvh), global_scale=scale, update_scene_fps=True, update_scene_duration=True)
    obj = bpy.context.object
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    lo, hi = (int(v) for v in obj.animation_data.action.frame_range)
    start = lo + 1
    end = min(hi, start + int(round(seconds * fps)))
    runner = importlib.import_module(mod + ".addon.runner")
    settings = runner.settings_from_props(obj.stunt_double)
    job = runner.SimulationJob(scene, obj, start, end, settings)
    sim = job.sim
    summary = job.finish(obj)
    t = job.timings
    raw = raw_step_time(sim.model, sim.qpos, sim.qvel, sim.h.substeps)
    duration = (end - start) / fps
    print(f"{label}: {end - start} frames at {fps:g} fps = {duration:.2f} s, {sim.ref.steps} control steps x "
          f"{sim.h.substeps} substeps, {len(sim.h.skeleton)} bodies")
    print(f"  simulate / raw mj_step          {t['simulate'] / raw:6.2f}   (target <= 1.5)")
    print(f"  (sample + bake) / simulate      {(t['sample'] + t['bake']) / t['simulate']:6.2f}   (target <= 0.25)")
    print(f"  real-time factor                {duration / t['simulate']:6.1f} x")
    print(f"  build / simulate                {t['build'] / t['simulate']:6.2f}")
    print(f"  {summary.report}")
    print("  seconds: " + ", ".join(f"{k} {v:.3f}" for k, v in t.items()) + f", raw {raw:.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--dist", type=Path, default=REPO / "dist")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    args = ap.parse_args(argv)
    profile = tempfile.TemporaryDirectory(prefix="stunt_double_bench_")
    blender_env.prepare_user_dirs(Path(profile.name))
    import bpy
    mod = blender_env.install_extension(blender_env.find_extension_zip(args.dist))
    work = Path(profile.name)
    for fps in (30, 60):
        clip = work / f"walk{fps}.bvh"
        synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=10.5, fps=fps, naming="mixamo"), clip)
        bench_clip(bpy, mod, f"generated 10 s walk @ {fps} fps", clip, 1.0, 10.0)
    real = args.data / "bvh" / "cmu_cgspeed_motionbuilder" / "01_14.bvh"
    if real.is_file():
        bench_clip(bpy, mod, "CMU 01_14 (first 10 s, 120 fps)", real, 0.056444, 10.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
