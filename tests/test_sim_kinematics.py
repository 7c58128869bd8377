"""sim/kinematics.py: forward kinematics agrees with the captured frames it was derived from."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from sim_fixtures import clip_capture, reference

kinematics = importlib.import_module("stunt_double.sim.kinematics")


@pytest.mark.parametrize("naming", ["unity", "cmu", "rigify"])
def test_forward_reproduces_the_capture(naming):
    cap = clip_capture("walk", naming, duration=2.0)
    ref = reference.Reference.from_samples(*cap.args())
    rot, heads = kinematics.forward(cap.skeleton, ref.root_pos, ref.root_quat, ref.joint_quats)
    # Control steps that fall on scene frames compare with the samples directly.
    k = np.arange(ref.steps + 1)
    frame_idx = np.round(ref.frame_of_step(k) - cap.frames[0]).astype(int)
    exact = np.isclose(ref.frame_of_step(k) - cap.frames[0], frame_idx)
    assert exact.sum() >= 10
    np.testing.assert_allclose(heads[exact], cap.world_heads[frame_idx[exact]], atol=1e-6)
    np.testing.assert_allclose(rot[exact], cap.world_rot[frame_idx[exact]], atol=1e-6)
    # In between, the heads follow the interpolated pose closely.
    assert np.abs(heads - ref.heads).max() < 0.02


def test_forward_keeps_bone_lengths():
    cap = clip_capture("run", "mixamo", duration=1.0)
    ref = reference.Reference.from_samples(*cap.args())
    rng = np.random.default_rng(3)
    q = rng.normal(size=ref.joint_quats.shape)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    _, heads = kinematics.forward(cap.skeleton, ref.root_pos, ref.root_quat, q)
    sk = cap.skeleton
    for i in range(1, len(sk)):
        p = sk.parents[i]
        rest = np.linalg.norm(sk.heads[i] - sk.heads[p])
        np.testing.assert_allclose(np.linalg.norm(heads[:, i] - heads[:, p], axis=1), rest, atol=1e-9)
