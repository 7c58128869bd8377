"""sim/simulation.py + pipeline.py: tracking, stability, determinism, physics sanity, errors, settings.

The stability matrix follows the MuJoCo Menagerie idea: every model (here every naming convention)
must run every motion with the default settings without diverging and track it closely.
"""
from __future__ import annotations

import importlib
import math

import mujoco
import numpy as np
import pytest

from sim_fixtures import MOTIONS, NAMINGS, clip_capture, errors, humanoid, pipeline, prepare, run, sim

DURATION = {"walk": 5.0, "run": 5.0, "idle": 4.0, "jump": 4.0}
TRACKING_MM = 10.0


def _finite_and_unit(result, s) -> None:
    assert np.all(np.isfinite(result.qpos)) and np.all(np.isfinite(result.body_pos))
    assert np.all(np.isfinite(result.body_quat))
    q = result.qpos[:, s.h.joint_qpos]
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(result.qpos[:, s.h.root_qpos[3:]], axis=-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("naming", NAMINGS)
def test_stability_and_tracking(naming, motion, record_property):
    cap = clip_capture(motion, naming, duration=DURATION[motion])
    s = prepare(cap)
    result = s.run()
    out = pipeline.finish(s)
    rep = out.report
    record_property("tracking_mean_mm", round(rep.mean_error * 1000, 2))
    record_property("tracking_max_mm", round(rep.max_error * 1000, 1))
    assert len(result.qpos) == s.ref.steps + 1
    assert s.k == s.ref.steps
    assert s.mj_steps == s.ref.steps * s.settings.substeps
    _finite_and_unit(result, s)
    assert np.abs(s.data.qvel).max() < 50.0
    assert rep.mean_error * 1000 < TRACKING_MM, f"{naming}/{motion}: tracking mean {rep.mean_error * 1000:.2f} mm"
    assert rep.max_error < 0.25, f"{naming}/{motion}: worst bone {rep.max_error * 1000:.0f} mm off"
    assert rep.foot_penetration < 0.02, f"{naming}/{motion}: feet {rep.foot_penetration * 1000:.1f} mm deep"
    # The double ends where the capture ends (a tracked figure, not a fallen one).
    ref_end = float(s.ref.heads[-1, 0, 2] - s.h.floor_height)
    assert abs(rep.root_height_end - ref_end) < 0.05


def test_report_window_and_sampling():
    cap = clip_capture("walk", "unity", duration=2.0)
    out = run(cap, blend_in=5.0, blend_out=3.0)
    rep, res = out.report, out.result
    steps_per_frame = 1.0 / (cap.fps * res.dt)
    assert rep.window == (math.ceil(5 * steps_per_frame), out.reference.steps - math.ceil(3 * steps_per_frame))
    assert rep.per_step.shape == (out.reference.steps + 1,)
    # Sampling the result at scene frames interpolates the recorded steps: at step-aligned frames it is exact.
    pos, rot = res.sample(cap.frames[::3])
    np.testing.assert_allclose(pos, res.body_pos[::10][: len(pos)], atol=1e-12)
    assert rot.shape == (len(pos), len(cap.skeleton), 3, 3)
    assert "tracking error mean" in rep.summary()


def test_deterministic():
    cap = clip_capture("run", "mixamo", duration=3.0)
    a = run(cap).result.qpos
    b = run(cap).result.qpos
    assert a.shape == b.shape
    assert np.array_equal(a, b), "the same inputs must give bit-identical states"


@pytest.mark.parametrize("motion", ["walk", "run"])
def test_without_root_actuator_the_figure_falls(motion):
    """Joint servos alone cannot balance a walking figure: physics, not playback."""
    cap = clip_capture(motion, "unity", duration=DURATION[motion])
    out = run(cap, use_root_actuator=False)
    rep = out.report
    assert np.all(np.isfinite(out.result.qpos))
    assert rep.root_height_end < 0.5 * rep.root_height_start, (rep.root_height_start, rep.root_height_end)


def test_zero_joint_strength_collapses():
    cap = clip_capture("walk", "unity", duration=3.0)
    out = run(cap, joint_strength=0.0)
    rep = out.report
    assert rep.root_height_end < 0.5 * rep.root_height_start, (rep.root_height_start, rep.root_height_end)
    assert rep.mean_error > 0.1


def test_limp_ragdoll_settles_on_the_floor():
    cap = clip_capture("idle", "unity", duration=3.0)
    s = prepare(cap, joint_strength=0.0, use_root_actuator=False)
    heights = []
    while s.advance(10):
        heights.append(s.data.qpos[s.h.root_qpos[2]] - s.h.floor_height)
    m, d = s.model, s.data
    assert np.all(np.isfinite(s.qpos))
    start = s.ref.heads[0, 0, 2] - s.h.floor_height
    end = d.qpos[s.h.root_qpos[2]] - s.h.floor_height
    assert end < 0.3 * start, "a limp body lies on the floor"
    # At rest: the pelvis has stopped and the whole body has (almost) no kinetic energy left.
    assert np.linalg.norm(d.qvel[s.h.root_dofs[:3]]) < 0.05
    mujoco.mj_energyVel(m, d)
    assert d.energy[1] < 0.5, f"kinetic energy {d.energy[1]:.3f} J"
    # The last second barely moves the pelvis.
    assert np.ptp(heights[-10:]) < 0.01
    # Lying on the floor, not sunk into it.
    floor = s.h.floor_geom
    bottoms = sim.stance.geom_bottoms(m, d, np.array([g for g in range(m.ngeom) if g != floor]))
    assert bottoms.min() > s.h.floor_height - 0.02
    assert bottoms.min() < s.h.floor_height + 0.01
    assert any(floor in (c.geom1, c.geom2) for c in d.contact[: d.ncon])


def test_nan_injection_raises_diverged_naming_the_frame():
    cap = clip_capture("walk", "unity", duration=2.0)
    s = prepare(cap)
    k_bad = 37
    s.targets.joint_quats[k_bad, 3] = np.nan   # the target held over interval 37 -> 38
    with pytest.raises(errors.SimulationDiverged) as info:
        s.run()
    expected = float(s.ref.frame_of_step(k_bad + 1))
    assert info.value.frame == pytest.approx(expected)
    assert f"frame {expected:g}" in str(info.value)
    assert info.value.reason
    assert s.k == k_bad + 1


def test_absurd_gains_raise_diverged():
    """Stiff undamped servos at a 10 Hz control rate with one substep blow up: reported, not baked."""
    cap = clip_capture("walk", "unity", duration=2.0)
    with pytest.raises(errors.SimulationDiverged) as info:
        run(cap, gain_mode="MANUAL", joint_stiffness=40.0, joint_damping=0.0, control_rate=10.0, substeps=1)
    assert cap.frame_start < info.value.frame <= cap.frame_end
    assert "frame" in str(info.value)


def test_progress_false_cancels():
    cap = clip_capture("walk", "unity", duration=2.0)
    seen = []

    def progress(fraction):
        seen.append(fraction)
        return len(seen) < 2

    with pytest.raises(errors.SimulationCancelled):
        run(cap, progress=progress)
    assert len(seen) == 2
    assert 0.0 < seen[0] < seen[1] < 1.0


def test_progress_reports_increasing_fractions():
    cap = clip_capture("idle", "unity", duration=2.0)
    seen = []
    run(cap, progress=lambda f: seen.append(f) or True)
    assert seen and all(0 < a < b <= 1.0 for a, b in zip(seen, seen[1:]))


def test_root_actuator_holds_the_root_on_its_path():
    """With the virtual root force the pelvis follows the capture closely."""
    cap = clip_capture("walk", "unity", duration=3.0)
    out = run(cap)
    err = np.linalg.norm(out.result.body_pos[:, 0] - out.reference.heads[:, 0], axis=1)
    assert err.max() < 0.03


# -- settings -------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,value", [
    ("body_mass", 0.5), ("body_mass", 5000.0), ("joint_stiffness", -1.0), ("joint_stiffness", 41.0),
    ("joint_damping", -0.1), ("root_stiffness", 100.0), ("root_damping", 11.0), ("joint_strength", -0.5),
    ("joint_strength", 10.5), ("friction", 6.0), ("control_rate", 5.0), ("control_rate", 2000.0),
    ("substeps", 0), ("substeps", 51), ("blend_in", -1.0), ("blend_out", 1e5), ("friction", float("nan")),
])
def test_settings_reject_out_of_range(name, value):
    low, high = sim.SimSettings._BOUNDS[name]
    with pytest.raises(errors.InvalidSetting) as info:
        sim.SimSettings(**{name: value})
    msg = str(info.value)
    assert name in msg and f"[{low}, {high}]" in msg


@pytest.mark.parametrize("name", sorted(sim.SimSettings._BOUNDS))
def test_settings_accept_bounds(name):
    low, high = sim.SimSettings._BOUNDS[name]
    sim.SimSettings(**{name: low})
    sim.SimSettings(**{name: high})


def test_settings_defaults_and_control_dt():
    s = sim.SimSettings()
    assert s.control_dt == pytest.approx(0.01)
    assert sim.SimSettings(control_rate=200.0).control_dt == pytest.approx(0.005)
    with pytest.raises(Exception):
        s.body_mass = 80.0  # frozen


def test_run_starts_names_the_first_row_of_each_run_of_equal_rows():
    rng = np.random.default_rng(7)
    rows = rng.integers(0, 2, size=(200, 3)).astype(float)
    rows[50:80] = rows[50]  # a long run
    simulation = importlib.import_module("stunt_double.sim.simulation")
    starts = simulation._run_starts(rows)
    for k in range(len(rows)):
        first = k
        while first > 0 and (rows[first - 1] == rows[k]).all():
            first -= 1
        assert starts[k] == first
    assert simulation._run_starts(np.zeros((0, 2))).shape == (0,)


def test_a_run_keeps_few_objects_for_the_garbage_collector():
    """Per-step tables are flat lists: a list per step would be thousands of objects for every collection to
    count (and, in Blender's large heap, a full collection every few runs)."""
    import gc
    cap = clip_capture("walk", "unity", duration=10.0)
    gc.collect()
    before = len(gc.get_objects())
    s = prepare(cap)
    s.run()
    gc.collect()
    added = len(gc.get_objects()) - before
    assert s.ref.steps > 900
    assert added < 500, f"{added} objects tracked by the garbage collector for {s.ref.steps} steps"
