"""make bench: speed ratios on every engine, side by side, from interleaved runs (no absolute timing claims).

Each ``--dist`` is an extension build bundling one mujoco-core release (``make bench`` passes the
4.1 and the 4.0.1 builds). Every build gets its own worker process, since one Python can load only one
MuJoCo; the coordinator asks them for one sample at a time, in turn, so a change in the machine's load
falls on every engine alike. Each line gives the median and the minimum over the samples.

- simulate / its own mj_step: the controlled simulation's stepping loop against the mj_step calls inside
  it (timed in the same run): what the controller adds to the physics of that very motion; fixed gains
  (MANUAL) the same for a fixed-gain run, and MRAC adds: the adaptive run's ratio less the fixed-gain run's;
- bare numpy servo loop / its own mj_step: the same model stepped by a loop that does only what every
  tracking step must (spring targets and their error, joint feedforward, root targets, the torque-limit
  test, recording) and nothing state-dependent: the floor of a controller written in numpy;
- simulate / replayed mj_step: the same against mj_step from each state the run recorded, stepped again
  with no controller (the same motion with its own contacts);
- simulate / mj_step, held pose: against plain mj_step from the first state with the servos holding their
  first targets. A double whose feet carry its weight has contacts a held, hovering pose has not, so the
  physics of the run costs more than this (the two rows above are the like-for-like ones);
- Simulate Range operator / its mj_step: the whole wait, from the operator call to the baked NLA (wall
  time), against the mj_step calls inside it;
- (sampling + bake) / simulate: Blender-side cost against the physics;
- real-time factor: simulated seconds per second;
- raw mj_step / first engine's: how much longer an engine takes than the first to step the same model.

Times are the main thread's CPU time (``time.thread_time``): the simulation is single-threaded, and
other processes on a shared machine then only add noise, not time. The Blender-side ratios (sampling,
bake, build) are wall times against the loop's wall time, as the job records them.
"""
from __future__ import annotations

import argparse
import importlib
import json
import statistics
import subprocess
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

MARK = "@@bench "  # a worker's answer line; anything else on its stdout is Blender's chatter
CMU_SCALE = 0.056444


def raw_step_time(sim) -> float:
    """Plain mj_step on the same model for the same number of steps, no controller in the loop.

    It starts from the run's first state with the servos holding their first
    targets (MuJoCo's springs and actuators, no Python), so the figure stands
    on the floor with contacts much like the controlled run's.
    """
    import mujoco
    sim._set_targets(0)  # springs, gains and the root target of the first step, then hands off
    model, data = sim.model, sim.data
    t = time.thread_time()
    for _ in range(sim.ref.steps):
        mujoco.mj_step(model, data, sim.h.substeps)
    return time.thread_time() - t


def minimal_loop_times(sim) -> tuple[float, float]:
    """A bare servo loop in numpy on the same model: the least Python per step this design can have.

    From the run's first state, each control step writes the capture's spring targets and differences
    the pose against them (one MuJoCo call), forms the joint feedforward M qacc + bias into the applied
    force, sets the root actuator's targets and lead, scales the joint torques into their limits and tests
    them, steps, and records the pose: what every tracking step of the real loop has to do. No contacts,
    release, bracing, adaptation or support. Returns CPU seconds of the loop and of its mj_step calls.
    """
    import mujoco
    sim._set_targets(0)  # springs, gains and the root target of the first step
    m, d, h, t = sim.model, sim.data, sim.h, sim.targets
    nj = len(h.joint_ids)
    q0, v0, rq, rd, a0 = (int(h.joint_qpos[0, 0]), int(h.joint_dofs[0, 0]), int(h.root_qpos[0]),
                          int(h.root_dofs[0]), int(h.root_actuators[0]))
    spring, qpos, qvel = m.qpos_spring[q0:q0 + 4 * nj], d.qpos, d.qvel[v0:v0 + 3 * nj]
    applied, root_force = d.qfrc_applied[v0:v0 + 3 * nj], d.qfrc_applied[rd:rd + 6]
    err_all, mq = np.zeros(m.nv), np.zeros(m.nv)
    err, mq_joint, mq_root = err_all[v0:v0 + 3 * nj], mq[v0:v0 + 3 * nj], mq[rd:rd + 6]
    kp, kv = m.jnt_stiffness[h.joint_ids].repeat(3), m.dof_damping[v0:v0 + 3 * nj].copy()
    inv_limit = (1.0 / sim.gains.torque_limit).repeat(3)
    lead, ctrl = sim._lead6.copy(), d.ctrl[a0:a0 + 6]
    mocap_pos, mocap_quat = d.mocap_pos[h.mocap_id], d.mocap_quat[h.mocap_id]
    own_q, own_v = d.qpos[rq:], d.qvel[rd:]
    ids = h.body_ids
    xpos, xquat = d.xpos[int(ids[0]):int(ids[0]) + len(ids)], d.xquat[int(ids[0]):int(ids[0]) + len(ids)]
    rows = sim.ref.steps
    rec_q, rec_v = np.zeros((rows + 1, len(own_q))), np.zeros((rows + 1, len(own_v)))
    rec_x, rec_r = np.zeros((rows + 1, len(ids), 3)), np.zeros((rows + 1, len(ids), 4))
    tau, scratch = np.zeros(3 * nj), np.zeros(3 * nj)
    inside = 0.0
    clock, step, sub = time.thread_time, mujoco.mj_step, h.substeps
    start = clock()
    for k in range(rows):
        spring[:] = t.joint_quats_flat[k]
        mujoco.mj_differentiatePos(m, err_all, 1.0, qpos, m.qpos_spring)
        np.multiply(kv, t.joint_angvel_flat[k], applied)
        mujoco.mj_mulM(m, d, mq, t.qacc[k])
        mq += d.qfrc_bias
        applied += mq_joint
        mocap_pos[:] = t.root_pos[k]
        mocap_quat[:] = t.root_quat[k]
        np.multiply(t.root_vel_local[k], lead, ctrl)
        root_force[:] = mq_root
        np.multiply(kp, err, tau)
        tau += applied
        tau -= np.multiply(kv, qvel, scratch)
        tau *= inv_limit
        if tau.dot(tau) > 1e9:
            break
        t0 = clock()
        step(m, d, sub)
        inside += clock() - t0
        rec_q[k + 1], rec_v[k + 1], rec_x[k + 1], rec_r[k + 1] = own_q, own_v, xpos, xquat
    return clock() - start, inside


def replay_step_time(sim) -> float:
    """Plain mj_step from every recorded state of a finished run: the same motion, the same contacts.

    A double standing on its feet has contacts a held, hovering pose does not; stepping the run's own
    states (and its floor's height) gives the physics' cost of that very motion, without the controller.
    """
    import mujoco
    model, data = sim.model, sim.data
    q, v = sim.qpos, sim.qvel
    floor = getattr(sim, "_floor_path", None)
    mocap = sim.h.floor_mocap
    t = time.thread_time()
    for k in range(sim.ref.steps):
        data.qpos[:] = q[k]
        data.qvel[:] = v[k]
        if floor is not None and mocap >= 0:
            data.mocap_pos[mocap, 2] = floor[k]
        mujoco.mj_step(model, data, sim.h.substeps)
    return time.thread_time() - t


class TimedSteps:
    """While active, ``mujoco.mj_step`` is wrapped and its calls timed (here, not in the add-on).

    The wrapper's own cost (two clock reads a call) falls on the caller's side of a ratio.
    """

    def __init__(self, clock) -> None:
        self.clock, self.inside = clock, 0.0

    def __enter__(self) -> TimedSteps:
        import mujoco
        self._mujoco, self._step = mujoco, mujoco.mj_step

        def timed(m, d, nstep=1):
            t0 = self.clock()
            self._step(m, d, nstep)
            self.inside += self.clock() - t0
        mujoco.mj_step = timed
        return self

    def __exit__(self, *exc) -> None:
        self._mujoco.mj_step = self._step


def run_job(job) -> tuple[float, float]:
    """CPU seconds of the job's stepping loop, and of the mj_step calls inside it."""
    with TimedSteps(time.thread_time) as steps:
        t = time.thread_time()
        while job.step(1000):
            pass
        return time.thread_time() - t, steps.inside


def timed_operator(bpy, start: int, end: int) -> tuple[float, float]:
    """Wall seconds of one Simulate Range, from the operator call to the baked NLA, and of its mj_step calls."""
    with TimedSteps(time.perf_counter) as steps:
        t = time.perf_counter()
        if bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) != {'FINISHED'}:
            raise RuntimeError("Simulate Range did not finish")
        return time.perf_counter() - t, steps.inside


# ---------------------------------------------------------------------------------------------------- worker


class Worker:
    """Runs inside one Blender (bpy) process with one extension build installed."""

    def __init__(self, bpy, mod: str, work: Path) -> None:
        self.bpy, self.mod, self.work = bpy, mod, work
        self.runner = importlib.import_module(mod + ".addon.runner")

    def clip(self, bvh: str, scale: float, seconds: float) -> dict:
        """One sample, in a fresh file: a fixed-gain run, an adaptive run (baked) and a raw run of the same model."""
        bpy = self.bpy
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.import_anim.bvh(filepath=bvh, global_scale=scale, update_scene_fps=True, update_scene_duration=True)
        obj = bpy.context.object
        scene = self.bpy.context.scene
        fps = scene.render.fps / scene.render.fps_base
        lo, hi = (int(v) for v in obj.animation_data.action.frame_range)
        start = lo + 1
        end = min(hi, start + int(round(seconds * fps)))
        out = {}
        for mode in ("MANUAL", "ADAPTIVE"):
            obj.stunt_double.gain_mode = mode
            settings = self.runner.settings_from_props(obj.stunt_double)
            job = self.runner.SimulationJob(scene, obj, start, end, settings)
            out[mode], out[mode + "_physics"] = run_job(job)
        sim = job.figure
        replay = replay_step_time(sim)
        summary = job.finish(obj)
        minimal, minimal_physics = minimal_loop_times(
            self.runner.SimulationJob(scene, obj, start, end, settings).figure)
        # Blender-side costs are wall times (job.timings), so they are set against the loop's wall time.
        whole, whole_physics = timed_operator(bpy, start, end)
        out.update(raw=raw_step_time(self.runner.SimulationJob(scene, obj, start, end, settings).figure), replay=replay,
                   operator=whole, operator_physics=whole_physics,
                   minimal=minimal, minimal_physics=minimal_physics,
                   sample=job.timings["sample"], bake=job.timings["bake"], build=job.timings["build"],
                   simulate_wall=job.timings["simulate"],
                   duration=(end - start) / fps,
                   title=f"{end - start} frames at {fps:g} fps = {(end - start) / fps:.2f} s, {sim.ref.steps} "
                         f"control steps x {sim.h.substeps} substeps, {len(sim.h.skeleton)} bodies; "
                         f"sampled by {job.rig.sampler}",
                   report=summary.report)
        return out

    def scene(self, seconds: float, boxes: int) -> dict:
        """Two walkers (one enabled beside the active one) and a stack of dynamic boxes in one world."""
        import demo_scenes
        import mujoco
        bpy = self.bpy
        clip = self.work / "scene_walk.bvh"
        if not clip.exists():
            synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=seconds + 0.5, fps=30, naming="mixamo"),
                                clip)
        bpy.ops.wm.read_homefile(use_empty=True)  # every sample in a fresh file
        for n, x in enumerate((0.0, 1.2)):
            bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=1.0, update_scene_fps=True,
                                    update_scene_duration=True)
            obj = bpy.context.object
            obj.name = f"Walker{n}"
            obj.location.x = x
            obj.stunt_double.enabled = True
        side = 0.3
        for n in range(boxes):
            col, row = n % 5, n // 5
            demo_scenes.add_box(f"Box{n:02d}", (side, side, side), (0.6 + (col - 2) * (side + 0.002), -2.0,
                                                                   side / 2 + row * (side + 0.002)),
                                role='DYNAMIC', mass=3.0, friction=0.6)
        first = bpy.data.objects["Walker0"]
        demo_scenes.select(first)
        scene = bpy.context.scene
        fps = scene.render.fps / scene.render.fps_base
        lo, hi = (int(v) for v in first.animation_data.action.frame_range)
        start, end = lo + 1, min(hi, lo + 1 + int(round(seconds * fps)))
        settings = self.runner.settings_from_props(first.stunt_double)
        job = self.runner.SimulationJob(scene, first, start, end, settings)
        sim = job.sim
        data0 = mujoco.MjData(sim.model)
        data0.qpos[:], data0.qvel[:] = sim.data.qpos, sim.data.qvel
        simulate, physics = run_job(job)
        sub = sim.characters[0].h.substeps
        t = time.thread_time()
        for _ in range(sim.ref.steps):
            mujoco.mj_step(sim.model, data0, sub)
        raw = time.thread_time() - t
        summary = job.finish(first)
        return dict(simulate=simulate, physics=physics, raw=raw, duration=(end - start) / fps,
                    title=f"2 walkers + {boxes} dynamic boxes, {end - start} frames = {(end - start) / fps:.2f} s, "
                          f"{sim.ref.steps} control steps x {sub} substeps, nbody {sim.model.nbody}",
                    report=summary.report)

    def knob(self, clips: list[str]) -> dict:
        return {"lines": one_knob(self.bpy, self.mod, [Path(c) for c in clips])}


def worker_main(dist: Path) -> int:
    profile = tempfile.TemporaryDirectory(prefix="stunt_double_bench_")
    blender_env.prepare_user_dirs(Path(profile.name))
    import bpy
    mod = blender_env.install_extension(blender_env.find_extension_zip(dist))
    import mujoco
    worker = Worker(bpy, mod, Path(profile.name))

    def answer(value: dict) -> None:
        sys.stdout.write(MARK + json.dumps(value) + "\n")
        sys.stdout.flush()
    answer({"mujoco": mujoco.__version__, "bpy": bpy.app.version_string})
    for line in sys.stdin:
        cmd = json.loads(line)
        answer(getattr(worker, cmd.pop("do"))(**cmd))
    return 0


# ------------------------------------------------------------------------------------------------ coordinator


class Engine:
    """A worker process for one extension build."""

    def __init__(self, dist: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", "--dist", str(dist)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        hello = self._read()
        self.name = f"mujoco {hello['mujoco']}"

    def _read(self) -> dict:
        for line in self.proc.stdout:
            if line.startswith(MARK):
                return json.loads(line[len(MARK):])
        raise RuntimeError(f"bench worker exited with {self.proc.wait()}")

    def ask(self, **cmd) -> dict:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def interleaved(engines: list[Engine], repeats: int, **cmd) -> list[list[dict]]:
    """``repeats`` samples from every engine, taken in turn; per engine, the list of its samples."""
    out = [[] for _ in engines]
    for _ in range(repeats):
        for i, e in enumerate(engines):
            out[i].append(e.ask(**cmd))
    return out


def table(engines: list[Engine], rows: list[tuple[str, list[list[float]], str]]) -> None:
    """One line per quantity: median and minimum on each engine."""
    width = max(len(label) for label, _, _ in rows)
    print(f"  {'':{width}s}" + "".join(f"{e.name:>22s}" for e in engines))
    print(f"  {'':{width}s}" + "".join(f"{'median':>12s}{'min':>10s}" for _ in engines))
    def cell(value: float, width: int, fmt: str) -> str:  # fmt such as ".2f" or "+.2f"
        sign = "+" if fmt.startswith("+") else ""
        return format(value, f">{sign}{width}{fmt.lstrip('+')}")
    for label, per_engine, fmt in rows:
        cells = "".join(cell(statistics.median(v), 12, fmt) + cell(min(v), 10, fmt) for v in per_engine)
        print(f"  {label:{width}s}{cells}")


def engine_rows(samples: list[list[dict]], key: str) -> list[tuple[str, list[list[float]], str]]:
    """Each engine's raw mj_step time against the first engine's, sample by sample."""
    base = [s[key] for s in samples[0]]
    return [("raw mj_step / first engine's", [[s[key] / b for b, s in zip(base, mine)] for mine in samples],
             ".2f")]


def report_clip(engines: list[Engine], label: str, samples: list[list[dict]]) -> None:
    print(f"\n{label}: {samples[0][0]['title']}")
    adaptive = [[s["ADAPTIVE"] / s["ADAPTIVE_physics"] for s in mine] for mine in samples]
    manual = [[s["MANUAL"] / s["MANUAL_physics"] for s in mine] for mine in samples]
    table(engines, [
        ("simulate / its own mj_step", adaptive, ".2f"),
        ("  fixed gains (MANUAL)", manual, ".2f"),
        ("  MRAC adds", [[a - m for a, m in zip(av, mv)] for av, mv in zip(adaptive, manual)], "+.2f"),
        ("  a bare numpy servo loop / its own mj_step", [[s["minimal"] / s["minimal_physics"] for s in mine]
                                                          for mine in samples], ".2f"),
        ("simulate / replayed mj_step", [[s["ADAPTIVE"] / s["replay"] for s in mine] for mine in samples], ".2f"),
        ("simulate / mj_step, held pose", [[s["ADAPTIVE"] / s["raw"] for s in mine] for mine in samples], ".2f"),
        ("Simulate Range operator / its mj_step, wall", [[s["operator"] / s["operator_physics"] for s in mine]
                                                         for mine in samples], ".2f"),
        ("(sample + bake) / simulate, wall", [[(s["sample"] + s["bake"]) / s["simulate_wall"] for s in mine]
                                              for mine in samples], ".2f"),
        ("build / simulate, wall", [[s["build"] / s["simulate_wall"] for s in mine] for mine in samples], ".2f"),
        ("real-time factor", [[s["duration"] / s["ADAPTIVE"] for s in mine] for mine in samples], ".1f"),
        *engine_rows(samples, "raw"),
    ])
    for e, mine in zip(engines, samples):
        print(f"  {e.name}: {mine[-1]['report']}")


def report_scene(engines: list[Engine], samples: list[list[dict]]) -> None:
    print(f"\nscene: {samples[0][0]['title']}")
    table(engines, [
        ("real-time factor", [[s["duration"] / s["simulate"] for s in mine] for mine in samples], ".1f"),
        ("simulate / its own mj_step", [[s["simulate"] / s["physics"] for s in mine] for mine in samples], ".2f"),
        ("simulate / mj_step, no control", [[s["simulate"] / s["raw"] for s in mine] for mine in samples], ".2f"),
        *engine_rows(samples, "raw"),
    ])
    for e, mine in zip(engines, samples):
        print(f"  {e.name}: {mine[-1]['report']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dist", type=Path, action="append",
                    help="an extension build (repeat for each engine; default: dist)")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--repeats", type=int, default=REPEATS, help="samples per engine and item")
    ap.add_argument("--quick", action="store_true", help="skip the per-clip gain grid search")
    ap.add_argument("--scene-only", action="store_true", help="only the stunt-scene speed item")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    dists = args.dist or [REPO / "dist"]
    if args.worker:
        return worker_main(dists[0])
    engines = [Engine(d) for d in dists]
    try:
        print(f"{args.repeats} interleaved samples per engine and item; CPU time of the main thread")
        report_scene(engines, interleaved(engines, args.repeats, do="scene", seconds=10.0, boxes=20))
        if args.scene_only:
            return 0
        work = tempfile.TemporaryDirectory(prefix="stunt_double_bench_clips_")
        for fps in (30, 60):
            clip = Path(work.name) / f"walk{fps}.bvh"
            synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=10.5, fps=fps, naming="mixamo"), clip)
            report_clip(engines, f"generated 10 s walk @ {fps} fps",
                        interleaved(engines, args.repeats, do="clip", bvh=str(clip), scale=1.0, seconds=10.0))
        real = args.data / "bvh" / "cmu_cgspeed_motionbuilder" / "01_14.bvh"
        if real.is_file():
            report_clip(engines, "CMU 01_14 (first 10 s, 120 fps)",
                        interleaved(engines, args.repeats, do="clip", bvh=str(real), scale=CMU_SCALE, seconds=10.0))
        if (args.data / "bvh").is_dir() and not args.quick:
            clips = [str(c) for c in sorted((args.data / "bvh").glob("*/*.bvh"))]
            print(f"\n{engines[0].name}:")
            print("\n".join(engines[0].ask(do="knob", clips=clips)["lines"]))
    finally:
        for e in engines:
            e.close()
    return 0


REPEATS = 5
SCALES = {"bandai_namco_dataset1": 0.01, "cmu_cgspeed_motionbuilder": CMU_SCALE, "cmu_cgspeed_3dsmax": CMU_SCALE}
GRID_JOINT_HZ = (4.0, 6.0, 8.0, 10.0, 13.0, 16.0)
GRID_ROOT_HZ = (3.0, 5.0, 8.0)


def one_knob(bpy, mod, clips) -> list[str]:
    """MRAC with one settling time for every clip against fixed gains grid-searched per clip."""
    rig = importlib.import_module(mod + ".addon.rig")
    sim = importlib.import_module(mod + ".sim")
    pipeline = importlib.import_module(mod + ".sim.pipeline")
    grid = [(j, r) for j in GRID_JOINT_HZ for r in GRID_ROOT_HZ]
    table = {}
    lines = []
    lines.append(f"\nOne knob across clips: MRAC t_s = {sim.SimSettings().settling_time} s (root "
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
        lines.append(f"  {clip.name:32s} MRAC {adaptive:5.2f}   best fixed {fixed[best]:5.2f} at {best[0]:g}/{best[1]:g} Hz"
                     f"   ratio {adaptive / fixed[best]:.2f} (target <= 1.2)")
    overall = min(grid, key=lambda g: sum(v[1][g] for v in table.values()))
    lines.append(f"  single best fixed setting for all clips: {overall[0]:g}/{overall[1]:g} Hz, mean "
                 f"{np.mean([v[1][overall] for v in table.values()]):.2f} mm; MRAC mean "
                 f"{np.mean([v[0] for v in table.values()]):.2f} mm")
    return lines


if __name__ == "__main__":
    sys.exit(main())
