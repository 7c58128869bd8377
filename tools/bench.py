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
import numpy as np  # noqa: E402
import synth_bvh  # noqa: E402


def raw_step_time(sim) -> float:
    """Plain mj_step on the same model for the same number of steps, no controller in the loop.

    It starts from the run's first state with the servos holding their first
    targets (MuJoCo's springs and actuators, no Python), so the figure stands
    on the floor with contacts much like the controlled run's.
    """
    import mujoco
    sim._set_targets(0)  # springs, gains and the root target of the first step, then hands off
    model, data = sim.model, sim.data
    t = time.perf_counter()
    for _ in range(sim.ref.steps):
        mujoco.mj_step(model, data, sim.h.substeps)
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
    ratios = {}
    for mode in ("MANUAL", "ADAPTIVE"):
        obj.stunt_double.gain_mode = mode
        settings = runner.settings_from_props(obj.stunt_double)
        # Best of REPEATS for each side: a short run on a shared machine is noisy.
        sims, raws = [], []
        for _ in range(REPEATS):
            job = runner.SimulationJob(scene, obj, start, end, settings)
            while job.step(1000):
                pass
            sims.append(job.sim.wall_time)
            raws.append(raw_step_time(runner.SimulationJob(scene, obj, start, end, settings).sim))
        ratios[mode] = min(sims) / min(raws)
    sim = job.sim
    summary = job.finish(obj)
    t = dict(job.timings, simulate=min(sims))
    raw = min(raws)
    duration = (end - start) / fps
    print(f"{label}: {end - start} frames at {fps:g} fps = {duration:.2f} s, {sim.ref.steps} control steps x "
          f"{sim.h.substeps} substeps, {len(sim.h.skeleton)} bodies")
    print(f"  simulate / raw mj_step          {ratios['ADAPTIVE']:6.2f}   (target <= 1.5; MANUAL gains "
          f"{ratios['MANUAL']:.2f}, so MRAC adds {ratios['ADAPTIVE'] - ratios['MANUAL']:+.2f}, target <= 0.2)")
    print(f"  (sample + bake) / simulate      {(t['sample'] + t['bake']) / t['simulate']:6.2f}   (target <= 0.25)")
    print(f"  real-time factor                {duration / t['simulate']:6.1f} x")
    print(f"  build / simulate                {t['build'] / t['simulate']:6.2f}")
    print(f"  {summary.report}")
    print("  seconds: " + ", ".join(f"{k} {v:.3f}" for k, v in t.items()) + f", raw {raw:.3f}"
          + f"; sampled by {job.rig.sampler}")


def bench_scene(bpy, mod, work: Path, seconds: float = 10.0, boxes: int = 20) -> None:
    """Two walkers (one enabled beside the active one) and a stack of dynamic boxes in one world."""
    import mujoco
    import demo_scenes
    runner = importlib.import_module(mod + ".addon.runner")
    clip = work / "scene_walk.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=seconds + 0.5, fps=30, naming="mixamo"), clip)
    bpy.ops.wm.read_homefile(use_empty=True)
    objs = []
    for n, x in enumerate((0.0, 1.2)):
        bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=1.0, update_scene_fps=True,
                                update_scene_duration=True)
        obj = bpy.context.object
        obj.name = f"Walker{n}"
        obj.location.x = x
        obj.stunt_double.enabled = True
        objs.append(obj)
    side = 0.3
    for n in range(boxes):
        col, row = n % 5, n // 5
        demo_scenes.add_box(f"Box{n:02d}", (side, side, side), (0.6 + (col - 2) * (side + 0.002), -2.0,
                                                               side / 2 + row * (side + 0.002)),
                            role='DYNAMIC', mass=3.0, friction=0.6)
    demo_scenes.select(objs[0])
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    lo, hi = (int(v) for v in objs[0].animation_data.action.frame_range)
    start, end = lo + 1, min(hi, lo + 1 + int(round(seconds * fps)))
    settings = runner.settings_from_props(objs[0].stunt_double)
    sims, raws = [], []
    for _ in range(REPEATS):
        job = runner.SimulationJob(scene, objs[0], start, end, settings)
        sim = job.sim
        data0 = mujoco.MjData(sim.model)
        data0.qpos[:], data0.qvel[:] = sim.data.qpos, sim.data.qvel
        while job.step(1000):
            pass
        sims.append(sim.wall_time)
        sub = sim.characters[0].h.substeps
        t = time.perf_counter()
        for _ in range(sim.ref.steps):
            mujoco.mj_step(sim.model, data0, sub)
        raws.append(time.perf_counter() - t)
    summary = job.finish(objs[0])
    duration = (end - start) / fps
    print(f"scene: 2 walkers + {boxes} dynamic boxes, {end - start} frames = {duration:.2f} s, "
          f"{sim.ref.steps} control steps x {sub} substeps, nbody {sim.model.nbody}")
    print(f"  real-time factor                {duration / min(sims):6.1f} x   (target >= 10 on one core)")
    print(f"  simulate / raw mj_step          {min(sims) / min(raws):6.2f}")
    print("  seconds: " + ", ".join(f"{k} {v:.3f}" for k, v in job.timings.items()) + f", raw {min(raws):.3f}")
    print(f"  {summary.report}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--dist", type=Path, default=REPO / "dist")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--quick", action="store_true", help="skip the per-clip gain grid search")
    ap.add_argument("--scene-only", action="store_true", help="only the stunt-scene speed item")
    args = ap.parse_args(argv)
    profile = tempfile.TemporaryDirectory(prefix="stunt_double_bench_")
    blender_env.prepare_user_dirs(Path(profile.name))
    import bpy
    mod = blender_env.install_extension(blender_env.find_extension_zip(args.dist))
    work = Path(profile.name)
    bench_scene(bpy, mod, work)
    if args.scene_only:
        return 0
    for fps in (30, 60):
        clip = work / f"walk{fps}.bvh"
        synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=10.5, fps=fps, naming="mixamo"), clip)
        bench_clip(bpy, mod, f"generated 10 s walk @ {fps} fps", clip, 1.0, 10.0)
    real = args.data / "bvh" / "cmu_cgspeed_motionbuilder" / "01_14.bvh"
    if real.is_file():
        bench_clip(bpy, mod, "CMU 01_14 (first 10 s, 120 fps)", real, 0.056444, 10.0)
    if (args.data / "bvh").is_dir() and not args.quick:
        one_knob(bpy, mod, sorted((args.data / "bvh").glob("*/*.bvh")))
    return 0


REPEATS = 5
SCALES = {"bandai_namco_dataset1": 0.01, "cmu_cgspeed_motionbuilder": 0.056444, "cmu_cgspeed_3dsmax": 0.056444}
GRID_JOINT_HZ = (4.0, 6.0, 8.0, 10.0, 13.0, 16.0)
GRID_ROOT_HZ = (3.0, 5.0, 8.0)


def one_knob(bpy, mod, clips) -> None:
    """MRAC with one settling time for every clip against fixed gains grid-searched per clip."""
    rig = importlib.import_module(mod + ".addon.rig")
    sim = importlib.import_module(mod + ".sim")
    pipeline = importlib.import_module(mod + ".sim.pipeline")
    grid = [(j, r) for j in GRID_JOINT_HZ for r in GRID_ROOT_HZ]
    table = {}
    print(f"\nOne knob across clips: MRAC t_s = {sim.SimSettings().settling_time} s (root "
          f"{sim.SimSettings().root_settling_time} s) on every clip vs a {len(grid)}-point fixed-gain grid "
          f"(joint {GRID_JOINT_HZ} Hz x root {GRID_ROOT_HZ} Hz); mean bone error, mm")
    for clip in clips:
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=SCALES.get(clip.parent.name, 1.0),
                                update_scene_fps=True, update_scene_duration=True)
        obj = bpy.context.object
        lo, hi = (int(v) for v in obj.animation_data.action.frame_range)
        start, end = lo + 1, hi - 1
        samples = rig.sample_rig(bpy.context.scene, obj, start, end)
        args = (samples.skeleton, samples.frames, samples.fps, samples.world_rot, samples.world_heads, start, end)

        def mean_error(settings) -> float:
            try:
                return pipeline.simulate(*args, settings).report.mean_error * 1000
            except sim.StuntDoubleError:
                return float("inf")
        fixed = {g: mean_error(sim.SimSettings(gain_mode="MANUAL", joint_stiffness=g[0], root_stiffness=g[1]))
                 for g in grid}
        adaptive = mean_error(sim.SimSettings())
        best = min(fixed, key=fixed.get)
        table[clip.name] = (adaptive, fixed)
        print(f"  {clip.name:32s} MRAC {adaptive:5.2f}   best fixed {fixed[best]:5.2f} at {best[0]:g}/{best[1]:g} Hz"
              f"   ratio {adaptive / fixed[best]:.2f} (target <= 1.2)")
    overall = min(grid, key=lambda g: sum(v[1][g] for v in table.values()))
    print(f"  single best fixed setting for all clips: {overall[0]:g}/{overall[1]:g} Hz, mean "
          f"{np.mean([v[1][overall] for v in table.values()]):.2f} mm; MRAC mean "
          f"{np.mean([v[0] for v in table.values()]):.2f} mm")


if __name__ == "__main__":
    sys.exit(main())
