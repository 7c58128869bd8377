"""Adaptive gains (MRAC): the settling-time knob means what it says."""
from __future__ import annotations

import numpy as np
import pytest
from sim_fixtures import clip_capture, sim

from stunt_double.sim import mrac, pipeline, quat
from stunt_double.sim.schedule import Impulse, StrengthSchedule

STEP = 1.0  # rad


def two_bone_capture(arm_length: float, frames: int = 120, fps: float = 60.0):
    """A trunk bone standing up with one arm bone sideways, held still for the whole clip."""
    up = np.column_stack([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).astype(float)
    side = np.column_stack([[0, -1, 0], [1, 0, 0], [0, 0, 1]]).astype(float)
    heads = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.4]])
    tails = np.array([[0.0, 0.0, 1.4], [arm_length, 0.0, 1.4]])
    skel = sim.Skeleton(names=("Hips", "UpperArm_L"), parents=np.array([-1, 0]), heads=heads, tails=tails,
                        rest_rotations=np.stack([up, side]))
    world_rot = np.broadcast_to(np.stack([up, side]), (frames, 2, 3, 3)).copy()
    world_heads = np.broadcast_to(heads, (frames, 2, 3)).copy()
    f = np.arange(frames, dtype=float) + 1
    return skel, f, fps, world_rot, world_heads, f[0], f[-1]


def step_response(settling_time: float, body_mass: float, arm_length: float, load: float = 1.0, **kw):
    args = two_bone_capture(arm_length)
    settings = sim.SimSettings(settling_time=settling_time, body_mass=body_mass, recover_frames=0, **kw)
    s = pipeline.prepare(*args, settings)
    s.model.opt.gravity[:] = 0.0
    # The servo, not the muscle: a 1 rad step in 50 ms needs more torque than any arm has.
    s.gains.torque_limit = s.gains.torque_limit * 1e4
    s.gains.torque_limit2 = s.gains.torque_limit ** 2
    arm = int(s.h.body_ids[1])
    # A load the controller was not told about: the arm is heavier than its nominal inertia says.
    s.model.body_mass[arm] *= load
    s.model.body_inertia[arm] *= load
    axis = np.array([0.0, 0.0, 1.0])
    s.set_plant_state(joint_quats=quat.exp(STEP * axis)[None])
    s.peak_estimate = 1.0
    while s.advance(1):
        s.peak_estimate = max(s.peak_estimate, float(s.servo.inertia[0] / s.servo.nominal[0]))
    r = s.result()
    q = r.qpos[:, s.h.joint_qpos[0]]
    signed = np.einsum("ki,i->k", quat.log(q), axis) / STEP
    t = np.arange(len(signed)) * s.ref.dt
    outside = np.flatnonzero(np.abs(signed) > 0.02)
    settle = t[outside[-1] + 1] if len(outside) else 0.0
    overshoot = max(0.0, -signed.min())
    nominal = float(s.servo.nominal[0])
    return settle, overshoot, nominal, s


@pytest.mark.parametrize("settling_time", [0.05, 0.1, 0.2, 0.4])
def test_step_response_settles_on_time_for_10x_inertias(settling_time):
    inertias = []
    for body_mass, arm_length in [(20.0, 0.3), (63.0, 0.3), (100.0, 0.47)]:
        settle, overshoot, nominal, _ = step_response(settling_time, body_mass, arm_length)
        inertias.append(nominal)
        print(f"t_s {settling_time}: inertia {nominal:.4f} kg m^2 settles (2 %) in {settle:.3f} s "
              f"= {settle / settling_time:.2f} t_s, overshoot {overshoot * 100:.1f} %")
        assert settle <= 1.25 * settling_time
        assert overshoot <= 0.05
    assert max(inertias) / min(inertias) >= 10.0


def test_adaptation_recovers_an_unknown_load():
    """A 2.5x heavier arm than the controller assumes: the estimate rises and the response improves."""
    adaptive, overshoot_a, _, s = step_response(0.2, 70.0, 0.3, load=2.5)
    saved = mrac.ADAPT_RATE, mrac.LOAD_RATE
    try:
        mrac.ADAPT_RATE = mrac.LOAD_RATE = 0.0
        fixed, overshoot_f, _, _ = step_response(0.2, 70.0, 0.3, load=2.5)
    finally:
        mrac.ADAPT_RATE, mrac.LOAD_RATE = saved
    ratio = s.peak_estimate
    print(f"2.5x load: settle {adaptive:.3f} s adaptive vs {fixed:.3f} s fixed; overshoot "
          f"{overshoot_a * 100:.1f} % vs {overshoot_f * 100:.1f} %; estimate peaks at {ratio:.2f} x nominal")
    assert ratio > 1.05
    assert adaptive < fixed and overshoot_a < overshoot_f


def test_reference_model_is_exact_and_stable():
    e, de = np.array([[1.0]]), np.array([[0.0]])
    w = mrac.omega_for(0.1)
    t, ok = 0.0, True
    for _ in range(40):  # 0.4 s in 10 ms steps, w dt ~ 0.58
        e, de = mrac.propagate(e, de, np.array([w]), 0.01)
        t += 0.01
        ok &= abs(e[0, 0] - (1 + w * t) * np.exp(-w * t)) < 1e-12
    assert ok
    # The 2 % band is entered at exactly the settling time.
    ts = 0.1
    e1, _ = mrac.propagate(np.array([[1.0]]), np.array([[0.0]]), np.array([mrac.omega_for(ts)]), ts)
    assert abs(e1[0, 0] - 0.02) < 1e-4
    huge, _ = mrac.propagate(np.array([[1.0]]), np.array([[0.0]]), np.array([1e4]), 0.01)
    assert np.isfinite(huge).all() and abs(huge[0, 0]) < 1e-6


@pytest.mark.parametrize("naming,motion", [("unity", "walk"), ("cmu", "run")])
@pytest.mark.parametrize("settling_time", [0.03, 0.06, 0.1, 0.3, 1.0])
def test_no_divergence_across_settling_times(naming, motion, settling_time):
    cap = clip_capture(motion, naming, duration=3.0)
    run = pipeline.simulate(*cap.args(), sim.SimSettings(settling_time=settling_time,
                                                          root_settling_time=max(settling_time, 0.05)))
    assert np.isfinite(run.result.qpos).all()
    print(f"{naming} {motion} t_s {settling_time}: mean {run.report.mean_error * 1000:.1f} mm")


def test_impulse_recovers_onto_the_capture_at_frame_end():
    cap = clip_capture("walk", "unity", duration=4.0)
    mid = (cap.frame_start + cap.frame_end) / 2
    chest = cap.clip.roles["chest"]
    hit = Impulse(mid, chest, (200.0, 0.0, 0.0))
    shoved = pipeline.simulate(*cap.args(), sim.SimSettings(recover_frames=15), impulses=(hit,))
    calm = pipeline.simulate(*cap.args(), sim.SimSettings(recover_frames=15))
    err = np.linalg.norm(shoved.result.body_pos - shoved.reference.heads, axis=2).mean(axis=1)
    k_mid = int((mid - cap.frame_start) / cap.fps / shoved.reference.dt)
    stagger = err[k_mid:].max()
    print(f"200 N s chest hit: pose error peaks at {stagger * 1000:.0f} mm, "
          f"{err[-1] * 1000:.1f} mm at frame_end (unperturbed {calm.report.per_step[-1] * 1000:.1f} mm)")
    assert stagger > 0.05  # it visibly staggers
    assert err[-1] <= 0.02


def test_limp_then_recover():
    cap = clip_capture("walk", "unity", duration=4.0)
    probe = pipeline.prepare(*cap.args(), sim.SimSettings())
    K = probe.ref.steps
    frames = probe.ref.frame_of_step(np.arange(K + 1))
    mid = (cap.frame_start + cap.frame_end) / 2
    joint = np.where((frames >= mid - 10) & (frames < mid + 10), 0.0, 1.0)  # 20 frames limp
    schedule = StrengthSchedule(joint=joint, root=np.ones(K + 1), parts=np.ones((K + 1, 6)))
    # Keyed: the root holds as the schedule says (Auto lets a figure that sagged this far fall).
    run = pipeline.simulate(*cap.args(), sim.SimSettings(root_release="KEYED"), schedule=schedule)
    body_pos = run.result.body_pos[: K + 1]
    err = np.linalg.norm(body_pos - run.reference.heads, axis=2).mean(axis=1)
    limp = (frames >= mid - 10) & (frames < mid + 10)
    last10 = frames > cap.frame_end - 10
    sag = run.reference.heads[:, 0, 2] - body_pos[:, 0, 2]
    print(f"limp 20 frames: pose error {err[~limp & (frames < mid - 10)].mean() * 1000:.1f} mm before, "
          f"peak {err.max() * 1000:.0f} mm, root sags {sag.max() * 1000:.0f} mm, "
          f"last 10 frames {err[last10].mean() * 1000:.1f} mm")
    assert err[limp].max() > 5 * err[frames < mid - 10].mean()
    assert sag.max() > 0.05
    assert err[last10].mean() <= 0.02
