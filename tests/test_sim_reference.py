"""sim/reference.py: captured samples -> control-rate targets (resampling, velocities, validation)."""
from __future__ import annotations

import numpy as np
import pytest

from sim_fixtures import bone_matrix, clip_capture, errors, pipeline, quat, reference, sim

Reference = reference.Reference
InvalidReference = errors.InvalidReference

FPS = 30.0
W_ROOT = 4.0      # rad/s about the root bone's own Z: more than a full turn over the clip
W_JOINT = -2.5    # rad/s about the child's own X
V_ROOT = np.array([0.8, -0.3, 0.1])  # m/s


def rot(axis: int, angle) -> np.ndarray:
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    i, j, k = axis, (axis + 1) % 3, (axis + 2) % 3
    m[..., i, i] = 1
    m[..., j, j], m[..., k, k] = c, c
    m[..., j, k], m[..., k, j] = -s, s
    return m


def chain_skeleton():
    """Root, a child and a grandchild stacked along Z, each bone's +Y pointing up."""
    heads = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.3], [0.0, 0.0, 1.6]])
    tails = heads + [0.0, 0.0, 0.3]
    rest = np.stack([bone_matrix([0, 0, 1.0])] * 3)
    return sim.Skeleton(names=("root", "mid", "tip"), parents=np.array([-1, 0, 1]), heads=heads, tails=tails,
                        rest_rotations=rest)


R0 = rot(0, 0.7) @ rot(1, -0.4)  # a tilted start, so body and world angular velocity differ


def root_rot(t):
    return R0 @ rot(2, W_ROOT * np.asarray(t))


def joint_rel(t):
    return rot(0, W_JOINT * np.asarray(t))


def root_pos(t):
    return np.array([0.0, 0.0, 1.0]) + np.asarray(t)[..., None] * V_ROOT


def samples(skel, frames, fps=FPS, pos_fn=root_pos):
    """World bone frames for the analytic motion: each bone rest-relative rotation known exactly."""
    t = (np.asarray(frames, dtype=float) - 1.0) / fps
    F = len(t)
    rest = skel.rest_rotations
    world = np.zeros((F, 3, 3, 3))
    heads = np.zeros((F, 3, 3))
    world[:, 0] = root_rot(t) @ rest[0]
    world[:, 1] = world[:, 0] @ (rest[0].T @ rest[1]) @ joint_rel(t)
    world[:, 2] = world[:, 1] @ (rest[1].T @ rest[2])
    heads[:, 0] = pos_fn(t)
    for j, p in ((1, 0), (2, 1)):
        off = rest[p].T @ (skel.heads[j] - skel.heads[p])
        heads[:, j] = heads[:, p] + np.einsum("fij,j->fi", world[:, p], off)
    return world, heads


@pytest.fixture(scope="module")
def skel():
    return chain_skeleton()


@pytest.fixture(scope="module")
def ref(skel):
    frames = np.arange(1.0, 62.0)   # 2 s of samples at 30 fps
    world, heads = samples(skel, frames)
    # A sub-range, so the resampler must offset its clock to frame_start.
    return Reference.from_samples(skel, frames, FPS, world, heads, frame_start=11.0, frame_end=51.0, dt=0.01), world, heads


def t_of(k, frame_start=11.0):
    return (frame_start - 1.0) / FPS + np.asarray(k) * 0.01


def same_rotation(a, b, atol):
    d = np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))
    return bool(np.all(d <= atol))


def test_step_count_and_clock(ref):
    r, _, _ = ref
    assert r.steps == 133  # 40 frames at 30 fps = 1.333 s -> 133 whole 10 ms steps
    assert r.root_pos.shape == (134, 3) and r.joint_quats.shape == (134, 2, 4) and r.heads.shape == (134, 3, 3)
    np.testing.assert_allclose(r.frame_of_step(0), 11.0)
    np.testing.assert_allclose(r.frame_of_step(30), 11.0 + 30 * 0.01 * FPS)
    np.testing.assert_allclose(r.times[-1], 1.33)


def test_endpoints_kept(skel):
    frames = np.arange(1.0, 32.0)   # exactly 1 s: the last step lands on the last frame
    world, heads = samples(skel, frames)
    r = Reference.from_samples(skel, frames, FPS, world, heads, 1.0, 31.0, dt=0.01)
    assert r.steps == 100
    np.testing.assert_allclose(r.root_pos[0], heads[0, 0], atol=1e-12)
    np.testing.assert_allclose(r.root_pos[-1], heads[-1, 0], atol=1e-12)
    np.testing.assert_allclose(r.heads[0], heads[0], atol=1e-12)
    np.testing.assert_allclose(r.heads[-1], heads[-1], atol=1e-12)
    assert same_rotation(quat.to_matrix(r.root_quat[[0, -1]]), world[[0, -1], 0], 1e-9)
    np.testing.assert_allclose(quat.to_matrix(r.root_quat[0]), world[0, 0], atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(r.root_quat[-1]), world[-1, 0], atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(r.joint_quats[-1, 0]), joint_rel(1.0), atol=1e-12)


def test_interpolates_between_samples(ref):
    r, _, _ = ref
    k = np.arange(r.steps + 1)
    t = t_of(k)
    # Constant-rate rotations are reproduced exactly by slerp between samples.
    np.testing.assert_allclose(quat.to_matrix(r.root_quat), root_rot(t) @ chain_skeleton().rest_rotations[0],
                               atol=1e-10)
    np.testing.assert_allclose(quat.to_matrix(r.joint_quats[:, 0]), joint_rel(t), atol=1e-10)
    np.testing.assert_allclose(quat.to_matrix(r.joint_quats[:, 1]), np.broadcast_to(np.eye(3), (len(k), 3, 3)),
                               atol=1e-12)
    # A straight root path at constant speed is reproduced exactly by the cubic Hermite.
    np.testing.assert_allclose(r.root_pos, root_pos(t), atol=1e-12)
    # Quaternion tracks are continuous (no sign flip between steps) over more than a full turn.
    assert np.all(np.sum(r.root_quat[1:] * r.root_quat[:-1], axis=1) > 0)


def test_interpolates_curved_path(skel):
    """A curved root path: between samples the result is the smooth path, not the nearest sample."""
    frames = np.arange(1.0, 32.0)
    pos_fn = lambda t: np.stack([0.3 * np.sin(2.0 * t), 0.2 * np.cos(3.0 * t), 1.0 + 0.05 * t], -1)  # noqa: E731
    world, heads = samples(skel, frames, pos_fn=pos_fn)
    r = Reference.from_samples(skel, frames, FPS, world, heads, 1.0, 31.0, dt=0.01)
    t = np.arange(r.steps + 1) * 0.01
    np.testing.assert_allclose(r.root_pos, pos_fn(t), atol=2e-4)
    k = 5   # t = 0.05 s, between samples 1 (0.033 s) and 2 (0.067 s)
    assert np.linalg.norm(r.root_pos[k] - heads[1, 0]) > 1e-3 and np.linalg.norm(r.root_pos[k] - heads[2, 0]) > 1e-3
    # The bone heads used by the error metric are linear in between.
    a = (0.05 - 1 / 30) * 30
    np.testing.assert_allclose(r.heads[k], heads[1] * (1 - a) + heads[2] * a, atol=1e-12)


def test_angular_velocity_body_frame(ref):
    r, _, _ = ref
    # Root: rotating about its own Z at W_ROOT. In world axes that would be R0 @ z * W_ROOT instead.
    rest0 = chain_skeleton().rest_rotations[0]
    expected_root = rest0.T @ np.array([0.0, 0.0, W_ROOT])   # the root bone's own frame is rest-rotated
    np.testing.assert_allclose(r.root_angvel, np.broadcast_to(expected_root, r.root_angvel.shape), atol=1e-9)
    world_axes = root_rot(0.0) @ rest0 @ expected_root
    assert np.linalg.norm(world_axes - expected_root) > 0.5, "test must tell body from world frame"
    np.testing.assert_allclose(r.joint_angvel[:, 0], np.broadcast_to([W_JOINT, 0, 0], (r.steps + 1, 3)), atol=1e-9)
    np.testing.assert_allclose(r.joint_angvel[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(r.root_linvel, np.broadcast_to(V_ROOT, r.root_linvel.shape), atol=1e-9)


def test_qpos_qvel_layout(ref):
    r, _, _ = ref
    assert r.qpos(7).shape == (7 + 4 * 2,)
    np.testing.assert_array_equal(r.qpos(7)[:3], r.root_pos[7])
    np.testing.assert_array_equal(r.qpos(7)[7:11], r.joint_quats[7, 0])
    assert r.qvel(7).shape == (6 + 3 * 2,)
    np.testing.assert_array_equal(r.qvel(7)[3:6], r.root_angvel[7])


def test_with_joint_zero(ref):
    r, _, _ = ref
    zero = quat.from_matrix(np.stack([rot(1, 0.3), rot(2, -0.2)]))
    z = r.with_joint_zero(zero)
    # Composing the zero back gives the rest-relative rotation.
    np.testing.assert_allclose(quat.to_matrix(quat.mul(zero[None], z.joint_quats)), quat.to_matrix(r.joint_quats),
                               atol=1e-12)
    np.testing.assert_array_equal(z.root_pos, r.root_pos)


@pytest.fixture(scope="module")
def good(skel):
    frames = np.arange(1.0, 32.0)
    world, heads = samples(skel, frames)
    return frames, world, heads


def _call(skel, frames, world, heads, start=1.0, end=31.0, fps=FPS):
    return Reference.from_samples(skel, frames, fps, world, heads, start, end)


@pytest.mark.parametrize("where", ["rot", "heads"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_samples_raise(skel, good, where, value):
    frames, world, heads = good
    world, heads = world.copy(), heads.copy()
    (world if where == "rot" else heads)[7, 1].flat[0] = value
    with pytest.raises(InvalidReference, match="non-finite"):
        _call(skel, frames, world, heads)


@pytest.mark.parametrize("bad", ["rot_bones", "heads_bones", "frames_len", "rot_not_matrix"])
def test_wrong_shapes_raise(skel, good, bad):
    frames, world, heads = good
    if bad == "rot_bones":
        world = world[:, :2]
    elif bad == "heads_bones":
        heads = np.concatenate([heads, heads[:, :1]], axis=1)
    elif bad == "frames_len":
        frames = frames[:-1]
    else:
        world = world[..., :2]
    with pytest.raises(InvalidReference, match="expected"):
        _call(skel, frames, world, heads, end=30.0)


@pytest.mark.parametrize("start,end,match", [
    (0.0, 31.0, "cover"),     # starts before the first sample
    (1.0, 31.5, "cover"),     # ends after the last sample
    (5.0, 5.0, "must end after"),
    (9.0, 4.0, "must end after"),
])
def test_uncovered_or_empty_range_raises(skel, good, start, end, match):
    frames, world, heads = good
    with pytest.raises(InvalidReference, match=match):
        _call(skel, frames, world, heads, start=start, end=end)


def test_non_increasing_frames_raise(skel, good):
    frames, world, heads = good
    frames = frames.copy()
    frames[10] = frames[9]
    with pytest.raises(InvalidReference, match="increasing"):
        _call(skel, frames, world, heads)


def test_non_positive_fps_raises(skel, good):
    frames, world, heads = good
    with pytest.raises(InvalidReference, match="fps"):
        _call(skel, frames, world, heads, fps=0.0)


def test_reference_from_synth_clip_matches_capture_at_samples():
    """With a 30 fps capture and 100 Hz control, every 10th step lands on a sample: heads equal exactly."""
    cap = clip_capture("walk", "unity")
    r = Reference.from_samples(*cap.args())
    np.testing.assert_allclose(r.heads[::10], cap.world_heads[::3][: len(r.heads[::10])], atol=1e-12)
    np.testing.assert_allclose(r.root_pos[::10], cap.world_heads[::3, 0][: len(r.heads[::10])], atol=1e-12)


def test_pipeline_reports_nan_heads_as_invalid_reference():
    cap = clip_capture("walk", "unity", duration=1.0)
    heads = np.array(cap.world_heads)
    heads[5, 3, 2] = np.nan
    with pytest.raises(InvalidReference):
        pipeline.prepare(cap.skeleton, cap.frames, cap.fps, cap.world_rot, heads, cap.frame_start, cap.frame_end,
                         sim.SimSettings())


def test_pipeline_reports_nan_rotations_as_invalid_reference():
    cap = clip_capture("walk", "unity", duration=1.0)
    rot_ = np.array(cap.world_rot)
    rot_[5, 3, 0, 0] = np.nan
    with pytest.raises(InvalidReference, match="non-finite"):
        pipeline.prepare(cap.skeleton, cap.frames, cap.fps, rot_, cap.world_heads, cap.frame_start, cap.frame_end,
                         sim.SimSettings())


@pytest.mark.parametrize("motion", ["run", "jump"])
def test_clean_capture_has_no_glitches(motion):
    r = Reference.from_samples(*clip_capture(motion, "unity").args())
    assert len(r.glitch_frames) == 0 and r.small_glitches == ()


def test_pop_and_root_jump_are_flagged_as_glitches():
    cap = clip_capture("walk", "unity", duration=2.0)
    world, heads = np.array(cap.world_rot), np.array(cap.world_heads)
    i = cap.skeleton.index["LowerArm_L"]
    world[20, i] = world[20, i] @ rot(0, 0.75 * np.pi)  # a one-frame 135 degree pop: ~71 rad/s in and out at 30 fps
    heads[40:, 0] += [0.0, 1.0, 0.0]                  # the root teleports 1 m: 30 m/s
    r = Reference.from_samples(cap.skeleton, cap.frames, cap.fps, world, heads, cap.frame_start, cap.frame_end)
    f = cap.frames
    assert set(r.glitch_frames.tolist()) == {f[19], f[20], f[39]}


@pytest.mark.parametrize("a_shape, b_shape", [((40, 7, 3, 3), (40, 7, 3, 3)), ((1, 7, 3, 3), (40, 7, 3, 3)),
                                              ((7, 3, 3), (7, 3, 3))])
def test_transpose_times_is_einsum_bit_for_bit(a_shape, b_shape):
    """The from_samples rest- and parent-relative products: einsum's very sums, in whole-array operations."""
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=a_shape) * 10.0 ** rng.integers(-3, 3, a_shape), rng.normal(size=b_shape)
    got = reference.transpose_times(a, b)
    assert np.array_equal(got, np.einsum("...ji,...jk->...ik", a, b))
    assert got.shape == np.broadcast_shapes(a_shape, b_shape)


def test_glitch_checks_on_shared_quaternions_match_per_bone_conversion(skel):
    """The glitch checks take the world quaternions from_samples converts once: the same answer as converting the
    long and the short bones' matrices apart."""
    rng = np.random.default_rng(3)
    world_rot = quat.to_matrix(quat.normalize(rng.normal(size=(30, 5, 4))))
    heads = np.cumsum(rng.normal(scale=0.2, size=(30, 5, 3)), axis=0)
    frames = np.arange(30.0)
    long = np.array([True, True, False, True, False])
    q_world = quat.from_matrix(world_rot)
    assert np.array_equal(reference._glitches(frames, FPS, q_world[:, long], heads),
                          reference._glitches(frames, FPS, quat.from_matrix(world_rot[:, long]), heads))
    small = reference._small_glitches(frames, FPS, q_world, ~long)
    q_short = quat.from_matrix(world_rot[:, ~long])
    spin = quat.angle_between(q_short[:-1], q_short[1:]) * FPS
    f_idx, b_idx = np.nonzero(spin > reference.GLITCH_ANGULAR_SPEED)
    assert small == tuple((float(frames[f]), int(np.flatnonzero(~long)[b])) for f, b in zip(f_idx, b_idx))
    assert small, "random rotations at 30 fps spin past the glitch speed"
