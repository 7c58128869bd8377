"""sim/quat.py: scalar-first quaternion helpers against independent matrix maths."""
from __future__ import annotations

import numpy as np
import pytest

from sim_fixtures import quat, simulation

RNG = np.random.default_rng(1234)


def random_quats(n: int, rng=RNG) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def axis_angle_matrix(axis, angle) -> np.ndarray:
    """Rodrigues, independent of the module under test."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def same_rotation(a, b, atol=1e-9) -> bool:
    """q and -q are the same rotation."""
    a, b = np.asarray(a), np.asarray(b)
    return bool(np.all(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)) <= atol))


def test_to_matrix_matches_axis_angle():
    for axis, angle in [((1, 0, 0), 0.3), ((0, 1, 0), -1.2), ((0, 0, 1), 2.5), ((1, 2, -3), 3.0)]:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])
        np.testing.assert_allclose(quat.to_matrix(q), axis_angle_matrix(axis, angle), atol=1e-12)


def test_matrix_roundtrip_random():
    q = random_quats(500)
    m = quat.to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    back = quat.from_matrix(m)
    assert same_rotation(back, q, 1e-12)
    assert np.all(back[:, 0] >= 0.0), "from_matrix returns the canonical (w >= 0) quaternion"
    np.testing.assert_allclose(quat.to_matrix(back), m, atol=1e-12)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 1)])
@pytest.mark.parametrize("angle", [0.0, 1e-9, np.pi - 1e-7, np.pi])
def test_from_matrix_all_shepperd_branches(axis, angle):
    """Identity, tiny angles and half turns (trace -1) about every axis pick different branches."""
    m = axis_angle_matrix(axis, angle)
    q = quat.from_matrix(m)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(q), m, atol=1e-9)


def test_from_matrix_keeps_leading_shape():
    m = quat.to_matrix(random_quats(24)).reshape(2, 3, 4, 3, 3)
    assert quat.from_matrix(m).shape == (2, 3, 4, 4)


def test_from_matrix_rows_are_one_matrix_each():
    """A stack of matrices converts row by row to the very bits each matrix gives alone (the model's build
    converts every body's rotation in one call): every Shepperd branch, exact rotations and float noise."""
    m = quat.to_matrix(random_quats(300))
    m[:40] = [axis_angle_matrix(a, t) for a in ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, -1, 1))
              for t in np.linspace(0.0, np.pi, 10)]
    m[40:] += RNG.normal(scale=1e-7, size=m[40:].shape)
    together = quat.from_matrix(m)
    alone = np.stack([quat.from_matrix(x) for x in m])
    assert np.array_equal(together.view(np.int64), alone.view(np.int64))
    assert len({int(np.argmax([np.trace(x), *np.diag(x)])) for x in m}) == 4  # every branch taken


def test_mul_is_matrix_product_and_conj_is_inverse():
    a, b = random_quats(200), random_quats(200)
    np.testing.assert_allclose(quat.to_matrix(quat.mul(a, b)), quat.to_matrix(a) @ quat.to_matrix(b), atol=1e-12)
    ident = quat.mul(a, quat.conj(a))
    np.testing.assert_allclose(ident, np.broadcast_to([1.0, 0, 0, 0], ident.shape), atol=1e-12)


def test_log_exp_inverse():
    # Rotation vectors up to (not including) a half turn: exp then log gives them back.
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, np.pi - 1e-6, size=300)
    r = axes * angles[:, None]
    q = quat.exp(r)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat.log(q), r, atol=1e-9)
    # And log then exp gives the same rotation for any unit quaternion.
    p = random_quats(300)
    assert same_rotation(quat.exp(quat.log(p)), p, 1e-12)


def test_log_exp_small_angles():
    r = np.array([[0.0, 0.0, 0.0], [1e-14, 0, 0], [0, -3e-10, 2e-10]])
    q = quat.exp(r)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(quat.log(q), r, atol=1e-15)


def test_log_matches_axis_angle():
    q = quat.from_matrix(axis_angle_matrix((0, 0, 1), 1.0))
    np.testing.assert_allclose(quat.log(q), [0, 0, 1.0], atol=1e-12)


def test_log_takes_shortest_arc():
    """A 270 degree turn about +Z is a 90 degree turn about -Z; -q is the same rotation."""
    half = 1.5 * np.pi
    q = np.array([np.cos(half / 2), 0.0, 0.0, np.sin(half / 2)])  # w < 0
    np.testing.assert_allclose(quat.log(q), [0, 0, -np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(quat.log(-q), quat.log(q), atol=1e-12)
    r = quat.log(random_quats(300))
    assert np.all(np.linalg.norm(r, axis=1) <= np.pi + 1e-12)


def test_canonical():
    q = random_quats(100)
    c = quat.canonical(q)
    assert np.all(c[:, 0] >= 0)
    assert same_rotation(c, q, 0.0)
    np.testing.assert_array_equal(quat.canonical(-c), c)


def test_slerp_endpoints_and_midpoint():
    a, b = random_quats(100), random_quats(100)
    assert same_rotation(quat.slerp(a, b, 0.0), a, 1e-12)
    assert same_rotation(quat.slerp(a, b, 1.0), b, 1e-9)
    mid = quat.slerp(a, b, 0.5)
    full = quat.angle_between(a, b)
    np.testing.assert_allclose(quat.angle_between(a, mid), full / 2, atol=1e-9)
    np.testing.assert_allclose(quat.angle_between(mid, b), full / 2, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(mid, axis=1), 1.0, atol=1e-12)


def test_slerp_constant_rate_about_an_axis():
    a = quat.from_matrix(axis_angle_matrix((1, 2, 3), 0.4))
    turn = quat.from_matrix(axis_angle_matrix((0, 1, 0), 1.5))
    b = quat.mul(a, turn)
    for t in (0.1, 0.25, 0.7):
        expected = quat.mul(a, quat.from_matrix(axis_angle_matrix((0, 1, 0), 1.5 * t)))
        assert same_rotation(quat.slerp(a, b, t), expected, 1e-12)


def test_slerp_takes_the_short_way_whatever_the_sign():
    a, b = random_quats(100), random_quats(100)
    for t in (0.3, 0.5, 0.9):
        assert same_rotation(quat.slerp(a, b, t), quat.slerp(a, -b, t), 1e-9)
    mid = quat.slerp(a, -b, 0.5)
    # The short way never turns more than a half turn in total.
    assert np.all(quat.angle_between(a, mid) <= np.pi / 2 + 1e-9)


def test_slerp_broadcasts_t_per_row():
    a, b = random_quats(5), random_quats(5)
    t = np.linspace(0, 1, 5)
    out = quat.slerp(a, b, t)
    for i in range(5):
        assert same_rotation(out[i], quat.slerp(a[i], b[i], t[i]), 1e-12)
    # (K, J, 4) with t (K, 1): every joint at the row's time, as the reference resampler uses it.
    A, B = random_quats(12).reshape(4, 3, 4), random_quats(12).reshape(4, 3, 4)
    tk = np.array([0.0, 0.2, 0.6, 1.0])
    out = quat.slerp(A, B, tk[:, None])
    assert out.shape == (4, 3, 4)
    assert same_rotation(out[2, 1], quat.slerp(A[2, 1], B[2, 1], 0.6), 1e-12)


def test_rotate_matches_matrix():
    q = random_quats(50)
    v = RNG.normal(size=(50, 3))
    np.testing.assert_allclose(quat.rotate(q, v), np.einsum("nij,nj->ni", quat.to_matrix(q), v), atol=1e-12)
    # And against the quaternion sandwich q v q*.
    pure = np.concatenate([np.zeros((50, 1)), v], axis=1)
    sandwich = quat.mul(quat.mul(q, pure), quat.conj(q))[:, 1:]
    np.testing.assert_allclose(quat.rotate(q, v), sandwich, atol=1e-12)


def test_angle_between():
    a = random_quats(100)
    for angle in (0.0, 0.1, 1.0, 2.0, np.pi):
        b = quat.mul(a, quat.from_matrix(axis_angle_matrix((0.3, -1, 2), angle)))
        np.testing.assert_allclose(quat.angle_between(a, b), angle, atol=1e-6)
        np.testing.assert_allclose(quat.angle_between(a, -b), angle, atol=1e-6)  # sign-blind
    np.testing.assert_allclose(quat.angle_between(a, a), 0.0, atol=1e-6)
    # Unnormalised inputs are normalised first.
    np.testing.assert_allclose(quat.angle_between(3 * a, a), 0.0, atol=1e-6)


def test_continuous_matches_the_frame_by_frame_flip():
    rng = np.random.default_rng(3)
    q = quat.normalize(rng.normal(size=(50, 5, 4)))
    expected = q.copy()
    for f in range(1, len(expected)):
        flip = np.sum(expected[f] * expected[f - 1], axis=-1) < 0
        expected[f][flip] *= -1
    got = quat.continuous(q)
    assert np.array_equal(got, expected)
    assert np.all(np.sum(got[1:] * got[:-1], axis=-1) >= 0)


def test_between_directions_turns_each_direction_onto_the_other():
    """The brace's scalar helper (simulation._between): the shortest turn of one direction onto another."""
    rng = np.random.default_rng(11)
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    a[0], b[0] = [1.0, 0.0, 0.0], [-2.0, 0.0, 0.0]   # opposite, along x: the half turn's axis avoids x
    a[1], b[1] = [0.0, 0.0, 3.0], [0.0, 0.0, 1.0]    # the same direction: no turn
    q = np.array([simulation._between(x.tolist(), y.tolist()) for x, y in zip(a, b)])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    turned = quat.rotate(q, a / np.linalg.norm(a, axis=1, keepdims=True))
    np.testing.assert_allclose(turned, b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-9)
    np.testing.assert_allclose(q[1], [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    # The shortest rotation: its angle is the angle between the directions.
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    np.testing.assert_allclose(quat.angle_between(q, np.array([1.0, 0.0, 0.0, 0.0])), np.arccos(np.clip(cos, -1, 1)),
                               atol=1e-7)


def test_the_braces_scalar_slerp_and_angle_are_quats():
    """simulation._slerp4 and _angle4 (Python floats, for a handful of joints) agree with quat.slerp and
    quat.angle_between, signs flipped, nearly equal and half-turn apart included."""
    a, b = random_quats(200, np.random.default_rng(5)), random_quats(200, np.random.default_rng(6))
    b[:50] = -b[:50]
    b[50:60] = a[50:60] * np.array([1.0, 1e-12, 0.0, 0.0]) + a[50:60]  # (almost) the same rotation
    b[50:60] /= np.linalg.norm(b[50:60], axis=1, keepdims=True)
    t = np.random.default_rng(7).uniform(0.0, 1.0, 200)
    scalar = np.array([simulation._slerp4(x.tolist(), y.tolist(), float(u)) for x, y, u in zip(a, b, t)])
    np.testing.assert_allclose(scalar, quat.slerp(a, b, t), atol=1e-12)
    angles = np.array([simulation._angle4(x.tolist(), y.tolist()) for x, y in zip(a, b)])
    np.testing.assert_allclose(angles, quat.angle_between(a, b), atol=1e-12)


def test_angle_from_identity_is_angle_between_bit_for_bit():
    """The joint-range measurement's shortcut: the very angles angle_between gives from the identity, any scale or
    sign, including the identity itself and half turns."""
    rng = np.random.default_rng(11)
    q = rng.normal(size=(500, 7, 4)) * rng.uniform(0.1, 10.0, size=(500, 7, 1))
    q[0, 0], q[0, 1], q[0, 2], q[0, 3] = [1, 0, 0, 0], [-2, 0, 0, 0], [0, 1, 0, 0], [1e-9, 0, 0, -3]
    identity = np.broadcast_to([1.0, 0, 0, 0], q.shape)
    assert np.array_equal(quat.angle_from_identity(q), quat.angle_between(identity, q))


def test_figure_height_is_the_largest_extent():
    from sim_fixtures import humanoid
    rng = np.random.default_rng(5)
    heads = rng.normal(size=(60, 9, 3))
    assert humanoid.figure_height(heads) == float(np.max(np.ptp(heads, axis=1)))
    assert humanoid.figure_height(heads[:1]) == float(np.max(np.ptp(heads[:1], axis=1)))


def _to_matrix_by_component_rows(q):
    """to_matrix as it was written before (component rows, transposed in and out): the twin it must match."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.ascontiguousarray(np.moveaxis(q, -1, 0)) / np.sqrt(np.einsum("...i,...i->...", q, q))
    m = np.empty((9,) + q.shape[:-1])
    m[0], m[1], m[2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    m[3], m[4], m[5] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    m[6], m[7], m[8] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return np.ascontiguousarray(np.moveaxis(m, 0, -1)).reshape(q.shape[:-1] + (3, 3))


@pytest.mark.parametrize("shape", [(4,), (13, 4), (50, 9, 4)])
def test_to_matrix_bit_for_bit_as_component_rows(shape):
    rng = np.random.default_rng(17)
    q = rng.normal(size=shape) * rng.uniform(0.2, 5.0, size=shape[:-1] + (1,))
    got = quat.to_matrix(q)
    assert np.array_equal(got, _to_matrix_by_component_rows(q)) and got.flags.c_contiguous
