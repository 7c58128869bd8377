"""sim/handoff.py: ground alignment and the cross-fade into the next motion."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from sim_fixtures import clip_capture, errors, pipeline, quat, reference, sim

handoff = importlib.import_module("stunt_double.sim.handoff")


def _yaw(angle):
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def test_heading_difference_ignores_tilt():
    tilt = quat.exp(np.array([0.4, -0.2, 0.0]))
    for yaw in (-3.0, -1.0, 0.0, 0.7, 2.9):
        assert handoff.heading_difference(tilt, quat.mul(_yaw(yaw), tilt)) == pytest.approx(yaw, abs=1e-12)
    # Same heading, different tilt: a small turn at most (the tilt's own twist is not heading).
    assert abs(handoff.heading_difference(_yaw(1.0), quat.mul(_yaw(1.0), quat.exp(np.array([0.0, 0.3, 0.0]))))) < 1e-12


def test_ground_alignment_maps_root_onto_target_and_keeps_height():
    a = handoff.ground_alignment(np.array([1.0, 2.0, 0.9]), _yaw(0.3), np.array([-4.0, 0.5, 1.1]), _yaw(-1.2))
    np.testing.assert_allclose(a.points(np.array([1.0, 2.0, 0.9])), [-4.0, 0.5, 0.9], atol=1e-12)
    assert handoff.heading_difference(a.rotations(_yaw(0.3)), _yaw(-1.2)) == pytest.approx(0.0, abs=1e-12)
    m = a.matrix()
    p = np.array([0.3, -0.7, 2.0])
    np.testing.assert_allclose(m[:3, :3] @ p + m[:3, 3], a.points(p), atol=1e-12)


def _setup(seconds=3.0):
    cap = clip_capture("walk", "unity", duration=seconds)
    ref = reference.Reference.from_samples(*cap.args())
    nxt_cap = clip_capture("run", "unity", duration=seconds)
    nxt = reference.Reference.from_samples(*nxt_cap.args())
    # Put the next motion somewhere else, turned away: the hand-off must align it.
    away = handoff.GroundAlignment(2.0, np.zeros(3), np.array([5.0, -3.0, 0.0]))
    return cap, ref, handoff.aligned_reference(nxt, away)


def test_hand_off_keeps_the_range_before_the_window_and_ends_on_the_next_motion():
    cap, ref, nxt = _setup()
    window = 30
    out, align = handoff.hand_off(cap.skeleton, ref, nxt, window)
    K = ref.steps
    keep = K - window - 1
    np.testing.assert_array_equal(out.joint_quats[:keep], ref.joint_quats[:keep])
    np.testing.assert_array_equal(out.root_pos[:keep], ref.root_pos[:keep])
    moved = handoff.aligned_reference(nxt, align)
    np.testing.assert_allclose(np.abs(np.sum(out.joint_quats[K] * moved.joint_quats[K], -1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(out.root_pos[K], moved.root_pos[K], atol=1e-12)
    # Aligned on the capture's end: same ground position and heading, the next motion's own height.
    np.testing.assert_allclose(moved.root_pos[K, :2], ref.root_pos[K, :2], atol=1e-12)
    assert moved.root_pos[K, 2] == pytest.approx(nxt.root_pos[K, 2])
    assert abs(handoff.heading_difference(ref.root_quat[K], moved.root_quat[K])) < 1e-9
    # No step of the targets jumps further than either motion does in a step.
    own = max(np.abs(np.diff(ref.root_pos, axis=0)).max(), np.abs(np.diff(moved.root_pos, axis=0)).max())
    assert np.abs(np.diff(out.root_pos, axis=0)).max() <= 1.5 * own


def test_simulated_hand_off_reaches_the_next_motion():
    cap, ref, nxt = _setup(4.0)
    s = sim.SimSettings(recover_frames=15)
    targets, align = pipeline.controller_targets(
        cap.skeleton, [pipeline.ControllerLayer("walk", ref, np.ones(ref.steps + 1), np.ones(len(cap.skeleton) - 1, bool))],
        s, next_motion=nxt)
    job = pipeline.prepare(*cap.args(), s, targets=targets)
    job.run()
    res = job.result()
    goal = handoff.aligned_reference(nxt, align)
    K = ref.steps
    pos_gap = np.linalg.norm(res.body_pos[K, 0] - goal.root_pos[K])
    heading_gap = np.degrees(abs(handoff.heading_difference(res.body_quat[K, 0], goal.root_quat[K])))
    assert pos_gap < 0.02 and heading_gap < 3.0, (pos_gap, heading_gap)


def test_hand_off_needs_a_recover_window():
    cap, ref, nxt = _setup()
    layer = pipeline.ControllerLayer("walk", ref, np.ones(ref.steps + 1), np.ones(len(cap.skeleton) - 1, bool))
    with pytest.raises(errors.InvalidSetting, match="Recover to at least"):
        pipeline.controller_targets(cap.skeleton, [layer], sim.SimSettings(recover_frames=0), next_motion=nxt)


@pytest.mark.parametrize("end_target", ["CAPTURE", "NEXT_MOTION"])
def test_a_knocked_figure_hands_off_where_it_is(end_target):
    """Knocked 0.5 m sideways as the recover window opens: returning to the capture pulls it back onto
    the capture's path, handing off into a next motion leaves it where it is on the ground."""
    import mujoco
    cap, ref, nxt = _setup(4.0)
    s = sim.SimSettings(recover_frames=15, end_target=end_target)
    full = np.ones(len(cap.skeleton) - 1, bool)
    layer = pipeline.ControllerLayer("walk", ref, np.ones(ref.steps + 1), full)
    targets, _ = pipeline.controller_targets(cap.skeleton, [layer], s,
                                             next_motion=nxt if end_target == "NEXT_MOTION" else None)
    job = pipeline.prepare(*cap.args(), s, targets=targets)
    job.advance(job.recover_start)
    side = np.array([0.0, 0.5, 0.0])
    job.data.qpos[job.h.root_qpos[:3]] += side
    mujoco.mj_forward(job.model, job.data)
    job.run()
    K = ref.steps
    end = job.result().body_pos[K, 0]
    gap = end[:2] - targets.reference.root_pos[K, :2]
    if end_target == "CAPTURE":
        assert np.linalg.norm(gap) < 0.03, gap
    else:
        assert np.linalg.norm(gap - side[:2]) < 0.03, gap
