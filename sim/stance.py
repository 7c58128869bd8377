"""Where the capture stands: each foot geom's stance at every control step, and how the weight splits.

A foot is in stance when its sole is near the floor it stands on and slow. The floor is found from the
capture itself (a rolling lowest sole), so a capture whose floor drifts a few centimetres over the clip
still has its stance phases; the stance floor height per step is what the simulated floor follows.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from . import quat

STANCE_HEIGHT = 0.03   # m: a sole this close to the floor it stands on
STANCE_SPEED = 0.6     # m/s: ... and moving slower than this over the ground
FLOOR_WINDOW = 1.0     # s: the rolling window of the lowest sole
SHARE_SMOOTHING = 0.05  # s: weight moves from foot to foot over about this long
GRIP_SPEED = 0.05      # m/s: a captured foot slower than this over the ground is planted (full friction)
SLIDE_SPEED = 0.2      # m/s: ... faster than this it slides (SLIDE_FRICTION)
SLIDE_FRICTION = 0.15


@dataclass(frozen=True)
class CaptureStance:
    """Per control step k = 0..K and foot geom i."""

    stance: np.ndarray   # (K+1, F) bool
    share: np.ndarray    # (K+1, F) share of the body's weight on each foot geom; rows sum to 1 or 0
    sole: np.ndarray     # (K+1, F) lowest z of each foot geom
    floor: np.ndarray    # (K+1,) height of the floor the capture stands on
    speed: np.ndarray | None = None  # (K+1, F) each foot geom's speed over the ground, m/s
    xy: np.ndarray | None = None     # (K+1, F, 2) each foot geom's centre on the ground
    com: np.ndarray | None = None    # (K+1, 2) the body's centre of mass on the ground
    sides: np.ndarray | None = None  # (F,) 0 for a left foot geom, 1 for a right one

    def standing_feet(self) -> np.ndarray:
        """Every foot geom of a side the capture stands on, per step: a foot stands on heel and toe alike.

        Returns:
            (K+1, F) bool over the foot geoms.
        """
        sides = self.sides if self.sides is not None else np.zeros(self.stance.shape[1], dtype=int)
        down = np.stack([(self.stance & (sides == side)).any(axis=1) for side in (0, 1)], axis=1)   # (K+1, 2)
        return down[:, sides]

    def com_outside(self, whole: np.ndarray) -> np.ndarray:
        """(K+1,) how far (m) the capture's centre of mass lies outside its standing feet (0 inside or
        with no foot down): a walk leans out of its support by a fraction of a stride, and so may the double.

        Args:
            whole: (K+1, F) the standing feet, each counted whole (``standing_feet``), as the double's are.

        Returns:
            (K+1,) metres per control step.
        """
        if self.com is None or self.xy is None:
            return np.zeros(len(self.stance))
        standing = whole.any(axis=1)
        out = np.zeros(len(self.stance))
        out[standing] = outside_support_many(self.com[standing], self.xy[standing], whole[standing])
        return out

    def grip(self, friction: float) -> np.ndarray:
        """(K+1, F) friction per foot geom: full where the captured foot is planted, low where it slides.

        Capture feet skate (turns, pivots on the ball of the foot, marker noise); a double whose feet
        grip the floor there is held back by friction and leaves the capture. Where the capture itself
        slides the foot, the double's foot slides too.

        Args:
            friction: the figure's full sliding friction coefficient.

        Returns:
            (K+1, F) friction coefficients, from ``friction`` (planted) down to ``SLIDE_FRICTION`` (sliding);
            all ``friction`` when no foot speeds were recorded.
        """
        if self.speed is None:
            return np.full(self.sole.shape, friction)
        slide = min(SLIDE_FRICTION, friction)
        t = np.clip((self.speed - GRIP_SPEED) / (SLIDE_SPEED - GRIP_SPEED), 0.0, 1.0)
        return friction + (slide - friction) * t * t * (3.0 - 2.0 * t)

    @property
    def floor_height(self) -> float:
        """One height for a flat floor: the median stance sole."""
        if self.stance.any():
            return float(np.median(self.sole[self.stance]))
        return float(self.sole.min()) if self.sole.size else 0.0


def soles_along(model: mujoco.MjModel, qpos_rows: np.ndarray, geoms: np.ndarray,
                bodies: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lowest z (K, F), centre xy (K, F, 2), centre of mass xy (K, 2)) of one figure along a trajectory.

    Args:
        model: the compiled model.
        qpos_rows: full qpos rows, one per step.
        geoms: the foot geoms.
        bodies: the figure's bodies, for its centre of mass.
    Returns:
        The sole heights, the foot centres on the ground and the centre of mass on the ground.
    """
    geoms = np.asarray(geoms, dtype=int)
    bodies = np.asarray(bodies, dtype=int)
    mass = model.body_mass[bodies]
    K = len(qpos_rows)
    # Only the kinematics runs per row, and each row copies the spans of geoms and bodies asked about (views
    # bound once); the soles and the centre of mass are worked out on all rows at once.
    g0, g1 = _span(geoms)
    b0, b1 = _span(bodies)
    pos, mat = np.empty((K, g1 - g0, 3)), np.empty((K, g1 - g0, 9))
    xy = np.empty((K, b1 - b0, 2))
    views = None
    for k, data in _kinematics_along(model, qpos_rows):
        if views is None:
            views = data.geom_xpos[g0:g1], data.geom_xmat[g0:g1], data.xipos[b0:b1, :2]
        pos[k], mat[k], xy[k] = views
    # np.take lays the picks out row-major (an advanced index between slices need not): the products below then
    # take the same path, bit for bit, as on arrays filled row by row.
    centres, body_xy = np.take(pos, geoms - g0, axis=1), np.take(xy, bodies - b0, axis=1)
    down = np.take(mat[..., 6:9], geoms - g0, axis=1)
    sole = _bottoms(centres[..., 2], down, model.geom_type[geoms], model.geom_size[geoms])
    com = np.matmul(mass, body_xy) / mass.sum()
    return sole, centres[..., :2].copy(), com


def geom_bottoms_along(model: mujoco.MjModel, qpos_rows: np.ndarray, geoms, qpos_adr: int = 0) -> np.ndarray:
    """Lowest world z of ``geoms`` at every qpos row, (K, len(geoms)).

    The rows may be one figure's own qpos, from world address ``qpos_adr`` on (the rest of the world
    stays at qpos0): its geoms' places depend on nothing else.

    Args:
        model: the compiled model.
        qpos_rows: (K, nq) full qpos rows, or (K, n) one figure's own from ``qpos_adr``.
        geoms: geom ids (boxes, capsules or spheres).
        qpos_adr: where the rows' first column sits in the world's qpos.

    Returns:
        (K, len(geoms)) lowest z of each geom per row, world, m.
    """
    geoms = np.asarray(geoms, dtype=int)
    g0, g1 = _span(geoms)
    pos, mat = np.empty((len(qpos_rows), g1 - g0, 3)), np.empty((len(qpos_rows), g1 - g0, 9))
    views = None
    for k, data in _kinematics_along(model, qpos_rows, qpos_adr):
        if views is None:
            views = data.geom_xpos[g0:g1], data.geom_xmat[g0:g1]
        pos[k], mat[k] = views
    return _bottoms(np.take(pos[..., 2], geoms - g0, axis=1), np.take(mat[..., 6:9], geoms - g0, axis=1),
                    model.geom_type[geoms], model.geom_size[geoms])


def _span(ids: np.ndarray) -> tuple[int, int]:
    """The smallest ``lo, hi`` with every id in ``lo:hi`` (0, 0 for none)."""
    return (int(ids.min()), int(ids.max()) + 1) if len(ids) else (0, 0)


def _kinematics_along(model: mujoco.MjModel, qpos_rows: np.ndarray, qpos_adr: int = 0):
    """``(k, data)`` after ``mj_kinematics`` at each qpos row (written from ``qpos_adr`` on; one MjData)."""
    data = mujoco.MjData(model)
    own = data.qpos[qpos_adr:qpos_adr + np.shape(qpos_rows)[1]]
    for k, q in enumerate(qpos_rows):
        own[:] = q
        mujoco.mj_kinematics(model, data)
        yield k, data


def stance_from_soles(sole: np.ndarray, xy: np.ndarray, com: np.ndarray, dt: float,
                      sides: np.ndarray | None = None) -> CaptureStance:
    """Stance flags, weight shares and the stance floor from sole heights and positions.

    Args:
        sole: (K, F) lowest z of each foot geom.
        xy: (K, F, 2) foot geom centres on the ground.
        com: (K, 2) the body's centre of mass on the ground.
        dt: seconds between rows.
        sides: (F,) 0 for a left foot geom, 1 for a right one; the weight splits between the sides by
            where the centre of mass lies between them.
    Returns:
        The capture's stance.
    """
    K, F = sole.shape
    if K == 0 or F == 0:
        return CaptureStance(np.zeros((K, F), dtype=bool), np.zeros((K, F)), sole, np.zeros(K))
    half = max(1, int(round(FLOOR_WINDOW / dt / 2)))
    lowest = sole.min(axis=1)
    padded = np.pad(lowest, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    ground = windows.min(axis=1)[:K]
    speed = np.zeros((K, F))
    if K > 1:
        v = np.linalg.norm(np.diff(xy, axis=0), axis=2) / dt
        speed[1:] = v
        speed[0] = v[0]
        speed[1:-1] = np.minimum(v[:-1], v[1:])  # either side of a step: a planted foot is slow on one
    stance = (sole - ground[:, None] < STANCE_HEIGHT) & (speed < STANCE_SPEED)
    floor = _stance_floor(sole, stance, ground)
    share = _shares(stance, xy, com, sides if sides is not None else np.zeros(F, dtype=int), dt)
    return CaptureStance(stance, share, sole, floor, speed, xy, com, sides)


def outside_support(point, feet) -> float:
    """Distance (m) of a ground point outside the convex hull of the standing feet's centres (0 inside).

    Run every few control steps on a handful of points: plain Python floats, no numpy.

    Args:
        point: (2,) the centre of mass on the ground.
        feet: (n, 2) the standing foot geoms' centres on the ground (a foot box and its toe box make a sole).

    Returns:
        0 inside the hull (or on it), else the distance to its nearest edge or corner; inf with no feet.
    """
    px, py = float(point[0]), float(point[1])
    pts = [(float(x), float(y)) for x, y in feet]
    if not pts:
        return math.inf
    best = min(math.hypot(px - x, py - y) for x, y in pts)
    # Outside the hull the nearest point lies on one of its edges, and every edge joins two feet.
    for (ax, ay), (bx, by) in itertools.combinations(pts, 2):
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        if length2 > 0.0:
            t = min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / length2))
            best = min(best, math.hypot(px - ax - t * dx, py - ay - t * dy))
    # Inside: within one of the triangles of three feet (together they cover the hull).
    for (ax, ay), (bx, by), (cx, cy) in itertools.combinations(pts, 3):
        t1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        t2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
        t3 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
        if (t1 >= 0.0 and t2 >= 0.0 and t3 >= 0.0) or (t1 <= 0.0 and t2 <= 0.0 and t3 <= 0.0):
            return 0.0
    return best


def outside_support_many(points: np.ndarray, feet: np.ndarray, down: np.ndarray) -> np.ndarray:
    """``outside_support`` for many steps at once.

    Args:
        points: (K, 2) the centre of mass on the ground per step.
        feet: (K, F, 2) every foot geom's centre on the ground per step.
        down: (K, F) bool, the foot geoms that stand at each step (at least one per step).

    Returns:
        (K,) metres outside the hull of the standing feet, 0 inside.
    """
    F = down.shape[1]
    out = np.where(down, np.linalg.norm(feet - points[:, None], axis=2), np.inf).min(axis=1)
    # Outside the hull the nearest point lies on one of its edges, and every edge joins two feet.
    for i, j in itertools.combinations(range(F), 2):
        a, ab = feet[:, i], feet[:, j] - feet[:, i]
        length2 = np.einsum("ki,ki->k", ab, ab)
        t = np.clip(np.einsum("ki,ki->k", points - a, ab) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
        dist = np.linalg.norm(points - a - t[:, None] * ab, axis=1)
        out = np.where(down[:, i] & down[:, j], np.minimum(out, dist), out)
    # Inside: within one of the triangles of three standing feet (together they cover the hull).
    for i, j, n in itertools.combinations(range(F), 3):
        a, b, c = feet[:, i], feet[:, j], feet[:, n]
        turns = [(q[:, 0] - o[:, 0]) * (points[:, 1] - o[:, 1]) - (q[:, 1] - o[:, 1]) * (points[:, 0] - o[:, 0])
                 for o, q in ((a, b), (b, c), (c, a))]
        inside = ((turns[0] >= 0) & (turns[1] >= 0) & (turns[2] >= 0)) | \
                 ((turns[0] <= 0) & (turns[1] <= 0) & (turns[2] <= 0))
        out = np.where(down[:, i] & down[:, j] & down[:, n] & inside, 0.0, out)
    return out

def _stance_floor(sole: np.ndarray, stance: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """The stance soles' height, carried across flight phases (held, or interpolated between stances)."""
    K = len(sole)
    any_stance = stance.any(axis=1)
    if not any_stance.any():
        return ground.copy()
    level = np.where(stance, sole, np.inf).min(axis=1)
    known = np.flatnonzero(any_stance)
    return np.interp(np.arange(K), known, level[known])


def _shares(stance: np.ndarray, xy: np.ndarray, com: np.ndarray, sides: np.ndarray, dt: float) -> np.ndarray:
    K, F = stance.shape
    side_share = np.zeros((K, 2))
    for s in (0, 1):
        on = stance[:, sides == s]
        side_share[:, s] = on.any(axis=1)
    both = side_share.all(axis=1)
    if both.any():
        # Double stance: each side carries by how close the centre of mass is to it (lever rule).
        centre = np.zeros((K, 2, 2))
        for s in (0, 1):
            cols = sides == s
            w = stance[:, cols].astype(float)
            n = np.maximum(w.sum(axis=1), 1.0)
            centre[:, s] = (xy[:, cols] * w[:, :, None]).sum(axis=1) / n[:, None]
        axis = centre[:, 1] - centre[:, 0]
        length2 = np.maximum(np.einsum("ij,ij->i", axis, axis), 1e-9)
        t = np.clip(np.einsum("ij,ij->i", com - centre[:, 0], axis) / length2, 0.0, 1.0)
        side_share[both, 0] = 1.0 - t[both]
        side_share[both, 1] = t[both]
    share = np.zeros((K, F))
    for s in (0, 1):
        cols = np.flatnonzero(sides == s)
        if not len(cols):
            continue
        on = stance[:, cols].astype(float)
        n = on.sum(axis=1)
        share[:, cols] = np.divide(on * side_share[:, s:s + 1], n[:, None], out=np.zeros_like(on),
                                   where=n[:, None] > 0)
    # Weight moves over a short time, not in one step: heel strike is a ramp, not a jolt.
    width = max(1, int(round(SHARE_SMOOTHING / dt)))
    if width > 1 and width < K:
        kernel = np.ones(width) / width
        padded = np.pad(share, ((width // 2, width - 1 - width // 2), (0, 0)), mode="edge")
        smooth = np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(F)], axis=1)
        share = np.where(stance, smooth, 0.0)
    total = share.sum(axis=1, keepdims=True)
    return np.divide(share, total, out=np.zeros_like(share), where=total > 1e-9)


_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)  # numpy compares a plain int far faster than the binding's enum
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)


def _bottoms(z: np.ndarray, down: np.ndarray, kinds: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Lowest z of geoms centred at height ``z`` (..., G), ``down`` (..., G, 3) row 2 of each one's world
    rotation: a box reaches |row| . half-sizes below its centre, a capsule its half-length along its axis
    and its radius, a sphere its radius."""
    along = np.where(kinds == _BOX, np.einsum("...gi,gi->...g", np.abs(down), sizes),
                     np.where(kinds == _CAPSULE, np.abs(down[..., 2]) * sizes[:, 1], 0.0))
    return z - along - np.where(kinds == _BOX, 0.0, sizes[:, 0])


def geom_bottoms(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """Lowest world z of each geom; boxes (the feet) in one vectorised pass.

    Args:
        model: the compiled model.
        data: its data, with geom poses computed (after ``mj_kinematics`` or a step).
        geoms: (G,) geom ids (boxes, capsules or spheres).

    Returns:
        (G,) lowest z of each geom, world, m.
    """
    geoms = np.asarray(geoms, dtype=int)
    return _bottoms(data.geom_xpos[geoms, 2], data.geom_xmat[geoms][:, 6:9], model.geom_type[geoms],
                    model.geom_size[geoms])


def geom_bottoms_posed(model: mujoco.MjModel, body_ids: np.ndarray, body_pos: np.ndarray, body_quat: np.ndarray,
                       geoms) -> np.ndarray:
    """Lowest world z of ``geoms`` from recorded body poses, (K, len(geoms)), with no kinematics pass.

    Args:
        model: the model holding the geoms.
        body_ids: (n,) the MuJoCo body of each recorded pose column.
        body_pos: (K, n, 3) body origins, world.
        body_quat: (K, n, 4) body orientations, world, w first.
        geoms: the geoms (boxes, capsules or spheres) on those bodies.

    Returns:
        (K, len(geoms)) the bottoms, world, m, the same as MuJoCo's geom poses give at those body poses.
    """
    geoms = np.asarray(geoms, dtype=int)
    column = {int(b): i for i, b in enumerate(np.asarray(body_ids).tolist())}
    cols = [column[int(model.geom_bodyid[g])] for g in geoms]
    rot = quat.to_matrix(body_quat[:, cols])                                # (K, G, 3, 3)
    z = body_pos[:, cols, 2] + np.einsum("kgj,gj->kg", rot[:, :, 2, :], model.geom_pos[geoms])
    # Row 2 of each geom's world rotation: how far each of its local axes reaches down.
    down = np.einsum("kgj,gji->kgi", rot[:, :, 2, :], quat.to_matrix(model.geom_quat[geoms]))
    return _bottoms(z, down, model.geom_type[geoms], model.geom_size[geoms])
