"""sim/layers.py: controller layers mix targets and gains per joint and per step."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from sim_fixtures import body_parts, clip_capture, errors, pipeline, quat, reference, sim

layers = importlib.import_module("stunt_double.sim.layers")


def _ref(motion: str, naming: str = "unity", duration: float = 3.0, seed: int = 0):
    cap = clip_capture(motion, naming, duration=duration, seed=seed)
    return cap, reference.Reference.from_samples(*cap.args())


def _layer(name, ref, weight=1.0, mask=None, root=True, gain=1.0):
    n = ref.joint_quats.shape[1]
    w = np.full(ref.steps + 1, float(weight)) if np.ndim(weight) == 0 else np.asarray(weight, dtype=float)
    return layers.ControllerLayer(name, ref, w, np.ones(n, bool) if mask is None else mask, root, gain)


def _groups(cap):
    names = cap.skeleton.names
    return body_parts.bone_groups(body_parts.recognise(names, cap.skeleton.parents, cap.world_heads[0]), names)


def test_two_layers_at_half_weight_give_the_slerp_midpoint():
    cap, walk = _ref("walk")
    _, run = _ref("run")
    mixed = layers.mix_layers(cap.skeleton, [_layer("walk", walk, 0.5), _layer("run", run, 0.5)]).reference
    mid = quat.slerp(walk.joint_quats, run.joint_quats, 0.5)
    dot = np.abs(np.sum(mixed.joint_quats * mid, axis=-1))
    np.testing.assert_allclose(dot, 1.0, atol=1e-12)
    root_mid = quat.slerp(walk.root_quat, run.root_quat, 0.5)
    np.testing.assert_allclose(np.abs(np.sum(mixed.root_quat * root_mid, axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(mixed.root_pos, 0.5 * (walk.root_pos + run.root_pos), atol=1e-12)
    # Unequal weights are the slerp at the weight's share, not at the raw weight.
    mixed = layers.mix_layers(cap.skeleton, [_layer("walk", walk, 3.0), _layer("run", run, 1.0)]).reference
    quarter = quat.slerp(walk.joint_quats, run.joint_quats, 0.25)
    np.testing.assert_allclose(np.abs(np.sum(mixed.joint_quats * quarter, axis=-1)), 1.0, atol=1e-12)


def test_a_single_layer_is_the_reference_itself():
    cap, walk = _ref("walk")
    out = layers.mix_layers(cap.skeleton, [_layer("walk", walk, 0.3)])
    assert out.reference is walk and out.joint_gain is None and out.root_gain is None


def test_three_layers_take_the_eigenvector_mean():
    cap, a = _ref("walk")
    _, b = _ref("run")
    _, c = _ref("idle")
    w = np.array([0.5, 0.3, 0.2])
    mixed = layers.mix_layers(cap.skeleton, [_layer("a", a, w[0]), _layer("b", b, w[1]),
                                             _layer("c", c, w[2])]).reference
    qs = np.stack([a.joint_quats, b.joint_quats, c.joint_quats])
    m = np.einsum("l,l...i,l...j->...ij", w, qs, qs)
    vals, vecs = np.linalg.eigh(m)
    np.testing.assert_allclose(np.abs(np.sum(mixed.joint_quats * vecs[..., -1], axis=-1)), 1.0, atol=1e-9)
    # The mean of one rotation three times is that rotation.
    same = layers.weighted_mean(np.stack([a.joint_quats] * 3), np.full((3,) + a.joint_quats.shape[:-1], 1 / 3))
    np.testing.assert_allclose(np.abs(np.sum(same * a.joint_quats, axis=-1)), 1.0, atol=1e-9)


def test_masks_pick_body_parts_and_uncovered_joints_follow_every_layer():
    cap, walk = _ref("walk")
    _, run = _ref("run")
    groups = _groups(cap)
    legs = layers.joint_mask_from_groups(groups, {"leg_l", "leg_r"})
    arms = layers.joint_mask_from_groups(groups, {"arm_l", "arm_r"})
    assert legs.sum() >= 4 and arms.sum() >= 4 and not (legs & arms).any()
    mixed = layers.mix_layers(cap.skeleton, [_layer("walk", walk, 1.0, legs, root=True),
                                             _layer("run", run, 1.0, arms, root=False)]).reference
    np.testing.assert_allclose(np.abs(np.sum(mixed.joint_quats[:, legs] * walk.joint_quats[:, legs], -1)), 1, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(mixed.joint_quats[:, arms] * run.joint_quats[:, arms], -1)), 1, atol=1e-12)
    np.testing.assert_array_equal(mixed.root_pos, walk.root_pos)
    rest = ~(legs | arms)
    mid = quat.slerp(walk.joint_quats[:, rest], run.joint_quats[:, rest], 0.5)
    np.testing.assert_allclose(np.abs(np.sum(mixed.joint_quats[:, rest] * mid, -1)), 1, atol=1e-12)


def test_animated_weights_and_gains_mix_per_step():
    cap, walk = _ref("walk")
    _, run = _ref("run")
    K = walk.steps
    ramp = np.linspace(0.0, 1.0, K + 1)
    out = layers.mix_layers(cap.skeleton, [_layer("walk", walk, 1.0 - ramp, gain=2.0),
                                           _layer("run", run, ramp, gain=1.0)])
    np.testing.assert_allclose(out.joint_gain[:, 0], 2.0 - ramp, atol=1e-12)
    np.testing.assert_allclose(out.root_gain, 2.0 - ramp, atol=1e-12)
    r = out.reference
    np.testing.assert_allclose(r.root_pos[0], walk.root_pos[0], atol=1e-12)
    np.testing.assert_allclose(r.root_pos[-1], run.root_pos[-1], atol=1e-12)
    # Velocities are the mixture's own: differences of its positions.
    np.testing.assert_allclose(r.root_linvel[1:-1], (r.root_pos[2:] - r.root_pos[:-2]) / (2 * r.dt), atol=1e-9)


def test_weights_all_zero_name_the_frame():
    cap, walk = _ref("walk")
    _, run = _ref("run")
    w = np.ones(walk.steps + 1)
    w[40:] = 0.0
    with pytest.raises(errors.InvalidSetting, match=r"weight 0 at frame .*'walk', 'run'"):
        layers.mix_layers(cap.skeleton, [_layer("walk", walk, w), _layer("run", run, w)])
    with pytest.raises(errors.InvalidSetting, match="gain scale"):
        layers.mix_layers(cap.skeleton, [_layer("walk", walk, gain=-1.0)])
    _, short = _ref("run", duration=2.0)
    with pytest.raises(errors.InvalidSetting, match="control steps"):
        layers.mix_layers(cap.skeleton, [_layer("walk", walk), _layer("run", short)])


def test_one_layer_simulates_exactly_like_the_core():
    cap, walk = _ref("walk")
    s = sim.SimSettings()
    plain = pipeline.simulate(*cap.args(), s)
    targets, _ = pipeline.controller_targets(cap.skeleton, [_layer("walk", walk)], s)
    layered = pipeline.prepare(*cap.args(), s, targets=targets)
    layered.run()
    np.testing.assert_array_equal(layered.result().qpos, plain.result.qpos)


def test_gain_scale_reaches_the_joints():
    cap, walk = _ref("walk")
    s = sim.SimSettings()
    targets, _ = pipeline.controller_targets(cap.skeleton, [_layer("walk", walk, gain=0.0)], s)
    limp = pipeline.prepare(*cap.args(), s, targets=targets)
    assert np.all(limp._s_joint == 0.0)
    limp.run()
    report = pipeline.finish(limp).report
    assert report.mean_error > 0.1  # a limp double does not track


def test_legs_from_one_clip_arms_from_another_track_each():
    """Legs from a walk, arms from a run (generated), simulated: each part follows its own layer."""
    cap, walk = _ref("walk", duration=4.0)
    _, run = _ref("run", duration=4.0)
    groups = _groups(cap)
    legs = layers.joint_mask_from_groups(groups, {"leg_l", "leg_r"})
    arms = layers.joint_mask_from_groups(groups, {"arm_l", "arm_r"})
    s = sim.SimSettings()
    targets, _ = pipeline.controller_targets(
        cap.skeleton, [_layer("walk", walk, 1.0, legs), _layer("run", run, 1.0, arms, root=False)], s)
    job = pipeline.prepare(*cap.args(), s, targets=targets)
    job.run()
    q = job.result().qpos[:, job.h.joint_qpos]
    zero = job.h.joint_zero
    sim_rest = quat.mul(zero[None], q)  # back to rest-relative rotations

    def mean_deg(target, mask):
        return float(np.degrees(quat.angle_between(sim_rest[:, mask], target[:, mask])).mean())
    assert mean_deg(walk.joint_quats, legs) < 5.0 and mean_deg(run.joint_quats, arms) < 5.0
    assert mean_deg(run.joint_quats, legs) > 2 * mean_deg(walk.joint_quats, legs)
    assert mean_deg(walk.joint_quats, arms) > 2 * mean_deg(run.joint_quats, arms)
