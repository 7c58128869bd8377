"""Vectorised quaternion helpers, scalar-first (w, x, y, z) like MuJoCo."""
from __future__ import annotations

import numpy as np

__all__ = [
    "angle_between", "angle_from_identity", "canonical", "conj", "continuous", "exp", "from_matrix", "log", "mul",
    "normalize", "rotate", "slerp", "to_matrix",
]


def normalize(q: np.ndarray) -> np.ndarray:
    """Scale quaternions to unit length.

    Args:
        q: (..., 4) quaternions, w first, non-zero.

    Returns:
        (..., 4) unit quaternions, the same rotations.
    """
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def conj(q: np.ndarray) -> np.ndarray:
    """Conjugate: the inverse rotation of a unit quaternion.

    Args:
        q: (..., 4) quaternions, w first.

    Returns:
        (..., 4) ``q`` with x, y, z negated.
    """
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _product_tensor() -> np.ndarray:
    """C with (a*b)_i = sum_jk C_ijk a_j b_k: one einsum per batch of products."""
    c = np.zeros((4, 4, 4))
    w, x, y, z = range(4)
    for i, j, k, sign in [
        (w, w, w, 1), (w, x, x, -1), (w, y, y, -1), (w, z, z, -1),
        (x, w, x, 1), (x, x, w, 1), (x, y, z, 1), (x, z, y, -1),
        (y, w, y, 1), (y, x, z, -1), (y, y, w, 1), (y, z, x, 1),
        (z, w, z, 1), (z, x, y, 1), (z, y, x, -1), (z, z, w, 1),
    ]:
        c[i, j, k] = sign
    return c


_PRODUCT = _product_tensor()
_PRODUCT_FLAT = _PRODUCT.reshape(4, 16).T.copy()  # (16, 4): outer(a, b).ravel() @ it = a * b


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b``: rotate by ``b``, then by ``a`` (``to_matrix(a) @ to_matrix(b)``).

    Args:
        a: (..., 4) quaternions, w first.
        b: (..., 4) quaternions, w first; broadcasts against ``a``.

    Returns:
        (..., 4) the products, not renormalised.
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    outer = a[..., :, None] * b[..., None, :]
    return outer.reshape(a.shape[:-1] + (16,)) @ _PRODUCT_FLAT


def canonical(q: np.ndarray) -> np.ndarray:
    """The same rotation with w >= 0, so that log() takes the short way.

    Args:
        q: (..., 4) quaternions, w first.

    Returns:
        (..., 4) ``q`` or ``-q``, whichever has w >= 0.
    """
    return np.where(q[..., :1] < 0.0, -q, q)


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) to unit quaternions (..., 4).

    Args:
        m: (..., 3, 3) rotation matrices (orthonormal, det +1).

    Returns:
        (..., 4) unit quaternions, w first, canonical (w >= 0).
    """
    m = np.asarray(m, dtype=float)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    t = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    q = np.empty((m.shape[0], 4))
    # Pick the numerically largest component per matrix (Shepperd's method).
    diag = np.stack([t, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    for case in range(4):
        sel = k == case
        if not np.any(sel):
            continue
        r = m[sel]
        if case == 0:
            s = np.sqrt(1.0 + t[sel]) * 2.0
            q[sel] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s,
                               (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
        elif case == 1:
            s = np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2]) * 2.0
            q[sel] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s,
                               (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s], axis=1)
        elif case == 2:
            s = np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2]) * 2.0
            q[sel] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                               0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s], axis=1)
        else:
            s = np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1]) * 2.0
            q[sel] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                               (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], axis=1)
    return canonical(normalize(q)).reshape(shape + (4,))


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) to rotation matrices (..., 3, 3).

    Args:
        q: (..., 4) quaternions, w first; normalised here, so they need not be unit.

    Returns:
        (..., 3, 3) rotation matrices; ``R @ v`` rotates ``v`` by ``q``.
    """
    q = np.asarray(q, dtype=float)
    # Component arrays (each product streams through memory once), written straight into the (..., 9) rows: no
    # transposed copies in or out.
    norm = np.sqrt(np.einsum("...i,...i->...", q, q))
    w, x, y, z = (q[..., i] / norm for i in range(4))
    m = np.empty(q.shape[:-1] + (9,))
    m[..., 0] = 1 - 2 * (y * y + z * z)
    m[..., 1] = 2 * (x * y - z * w)
    m[..., 2] = 2 * (x * z + y * w)
    m[..., 3] = 2 * (x * y + z * w)
    m[..., 4] = 1 - 2 * (x * x + z * z)
    m[..., 5] = 2 * (y * z - x * w)
    m[..., 6] = 2 * (x * z - y * w)
    m[..., 7] = 2 * (y * z + x * w)
    m[..., 8] = 1 - 2 * (x * x + y * y)
    return m.reshape(q.shape[:-1] + (3, 3))


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of unit quaternions, shortest arc.

    Args:
        q: (..., 4) unit quaternions, w first.

    Returns:
        (..., 3) rotation vectors, radians (norm in [0, pi]).
    """
    q = canonical(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / s -> 2 as s -> 0 (small-angle limit).
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale[..., None]


def exp(r: np.ndarray) -> np.ndarray:
    """Unit quaternion of rotation vectors.

    Args:
        r: (..., 3) rotation vectors (axis * angle), radians.

    Returns:
        (..., 4) unit quaternions, w first (w >= 0 for angles up to pi).
    """
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-12), 0.5)
    return np.concatenate([np.cos(half)[..., None], r * scale[..., None]], axis=-1)


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation, shortest path; t broadcasts over leading axes.

    Args:
        a: (..., 4) unit quaternions at t = 0.
        b: (..., 4) unit quaternions at t = 1.
        t: the fraction from ``a`` to ``b``, a scalar or an array over the leading axes.

    Returns:
        (..., 4) unit quaternions; at t = 1 this is ``b`` or ``-b`` (the hemisphere of ``a``).
    """
    a, b, t = np.asarray(a, dtype=float), np.asarray(b, dtype=float), np.asarray(t, dtype=float)
    dot = np.einsum("...i,...i->...", a, b)
    sign = np.where(dot < 0.0, -1.0, 1.0)
    half = np.arccos(np.clip(dot * sign, 0.0, 1.0))  # half the angle between the rotations
    sin = np.sin(half)
    near = sin < 1e-9  # (almost) the same rotation: plain blending is exact enough
    safe = np.where(near, 1.0, sin)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * half) / safe)
    wb = np.where(near, t, np.sin(t * half) / safe) * sign
    q = wa[..., None] * a + wb[..., None] * b
    return q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors by quaternions.

    Args:
        q: (..., 4) quaternions, w first (normalised here).
        v: (..., 3) vectors; broadcasts against ``q``'s leading axes.

    Returns:
        (..., 3) the rotated vectors.
    """
    return np.einsum("...ij,...j->...i", to_matrix(q), v)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) from a to b.

    Args:
        a: (..., 4) quaternions, w first (normalised here).
        b: (..., 4) quaternions; the sign of either does not matter.

    Returns:
        (...,) the angle of the rotation taking ``a`` to ``b``, radians in [0, pi].
    """
    dot = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def angle_from_identity(q: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) of each quaternion: bit for bit ``angle_between`` from the identity.

    Against the identity the dot product of the normalised pair is the normalised ``w`` exactly (the
    other three terms are zeros), so only ``w`` is divided.

    Args:
        q: (..., 4) quaternions, w first (normalised here); the sign does not matter.

    Returns:
        (...,) the angle of each rotation, radians in [0, pi].
    """
    q = np.asarray(q, dtype=float)
    w = q[..., 0] / np.linalg.norm(q, axis=-1)
    return 2.0 * np.arccos(np.clip(np.abs(w), -1.0, 1.0))


def continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 (time) so neighbouring quaternions lie in one hemisphere.

    A sample flips when an odd number of sign changes precede it, so the
    running product of the neighbours' dot-product signs says which.

    Args:
        q: (T, ..., 4) quaternions, time along axis 0.

    Returns:
        (T, ..., 4) the same rotations, a new array; the first sample keeps its sign.
    """
    q = np.asarray(q, dtype=float)
    if len(q) < 2:
        return q.copy()
    step = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
    sign = np.concatenate([np.ones((1,) + step.shape[1:]), np.cumprod(step, axis=0)])
    return q * sign[..., None]
