"""The captured motion, resampled to the control rate as MuJoCo coordinates."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import quat
from .errors import InvalidReference
from .skeleton import Skeleton


@dataclass(frozen=True)
class Reference:
    """Targets at control rate, k = 0..K, time k*dt after ``frame_start``.

    ``joint_quats[k, j]`` is bone j+1's rotation relative to its rest frame
    within its parent; root velocities follow MuJoCo's free joint: linear in
    world, angular in the body frame; ball-joint velocities are body-frame.
    """

    dt: float
    fps: float
    frame_start: float
    root_pos: np.ndarray       # (K+1, 3)
    root_quat: np.ndarray      # (K+1, 4)
    root_linvel: np.ndarray    # (K+1, 3)
    root_angvel: np.ndarray    # (K+1, 3)
    joint_quats: np.ndarray    # (K+1, n-1, 4)
    joint_angvel: np.ndarray   # (K+1, n-1, 3)
    heads: np.ndarray          # (K+1, n, 3) captured bone heads, for the error metric
    world_rot: np.ndarray      # (F, n, 3, 3) captured frames at scene rate
    world_heads: np.ndarray    # (F, n, 3)
    glitch_frames: np.ndarray  # scene frames where the capture jumps faster than a body can move
    small_glitches: tuple      # (frame, bone) pairs where a short bone (finger, thumb) spins implausibly

    @property
    def steps(self) -> int:
        """K, the number of control steps (the arrays hold K+1 rows)."""
        return len(self.root_pos) - 1

    @property
    def times(self) -> np.ndarray:
        """(K+1,) time of each control step after ``frame_start``, s."""
        return np.arange(self.steps + 1) * self.dt

    def frame_of_step(self, k: int | np.ndarray) -> np.ndarray:
        """The scene frame of control steps.

        Args:
            k: a control step or an array of them.

        Returns:
            Fractional scene frames, the shape of ``k``.
        """
        return self.frame_start + np.asarray(k) * self.dt * self.fps

    def near_glitches(self, seconds: float, steps: np.ndarray | None = None) -> np.ndarray:
        """Bool per control step (all of them, or ``steps``): within ``seconds`` of a capture glitch.

        Args:
            seconds: the margin either side of each glitch frame.
            steps: the control steps asked about; default every one, 0..K.

        Returns:
            One flag per step.
        """
        frames = self.frame_of_step(np.arange(self.steps + 1) if steps is None else np.asarray(steps))
        near = np.zeros(frames.shape, dtype=bool)
        for f in self.glitch_frames:
            near |= np.abs(frames - f) <= seconds * self.fps
        return near

    def qpos(self, k: int) -> np.ndarray:
        """The target as one figure's MuJoCo qpos.

        Args:
            k: the control step.

        Returns:
            (7 + 4 (n-1),) root position (m), root quaternion, then each ball joint's quaternion.
        """
        return np.concatenate([self.root_pos[k], self.root_quat[k], self.joint_quats[k].ravel()])

    def qvel(self, k: int) -> np.ndarray:
        """The target velocity as one figure's MuJoCo qvel.

        Args:
            k: the control step.

        Returns:
            (6 + 3 (n-1),) root linear velocity (world, m/s), root angular velocity (body frame, rad/s),
            then each ball joint's angular velocity (body frame, rad/s).
        """
        return np.concatenate([self.root_linvel[k], self.root_angvel[k], self.joint_angvel[k].ravel()])

    def with_joint_zero(self, zero: np.ndarray, zeroed: np.ndarray | None = None) -> Reference:
        """The same motion with joint rotations measured from ``zero`` instead of the rest pose.

        Args:
            zero: (n-1, 4) each ball joint's zero rotation, relative to its rest frame, w first.
            zeroed: ``conj(zero) * joint_quats`` when the caller has the product already (the model's build
                takes it: ``Humanoid.zeroed_joint_quats``); taken here otherwise.

        Returns:
            A copy whose ``joint_quats`` are ``conj(zero) * joint_quats`` (velocities unchanged).
        """
        if zeroed is None:
            zeroed = quat.mul(quat.conj(zero)[None], self.joint_quats)
        elif zeroed.shape != self.joint_quats.shape:
            raise ValueError(f"zeroed joint rotations of shape {zeroed.shape}, expected {self.joint_quats.shape}")
        return replace(self, joint_quats=zeroed)

    @classmethod
    def from_samples(cls, skeleton: Skeleton, frames: np.ndarray, fps: float, world_rot: np.ndarray,
                     world_heads: np.ndarray, frame_start: float, frame_end: float, dt: float = 0.01) -> Reference:
        """From captured bone frames sampled at scene frames ``frames``.

        The samples may extend one frame past each end of the range, which
        gives the velocities there central differences.

        Args:
            skeleton: the bones the samples belong to.
            frames: (F,) increasing scene frames of the samples, covering the range.
            fps: scene frames per second.
            world_rot: (F, n, 3, 3) each bone's world rotation (bone axes as columns).
            world_heads: (F, n, 3) bone heads, world, m.
            frame_start: first scene frame of the range.
            frame_end: last scene frame of the range; K = floor((end - start) / fps / dt).
            dt: the control step, s.

        Returns:
            The targets at control steps 0..K.

        Raises:
            InvalidReference: wrong shapes, non-finite samples, an empty range, samples not covering it,
                or fps <= 0.
        """
        frames = np.asarray(frames, dtype=float)
        world_rot = np.asarray(world_rot, dtype=float)
        world_heads = np.asarray(world_heads, dtype=float)
        n = len(skeleton)
        if world_rot.shape != (len(frames), n, 3, 3) or world_heads.shape != (len(frames), n, 3):
            raise InvalidReference(f"captured samples have shapes {world_rot.shape} and {world_heads.shape}, "
                                   f"expected ({len(frames)}, {n}, 3, 3) and ({len(frames)}, {n}, 3)")
        if not (np.all(np.isfinite(world_rot)) and np.all(np.isfinite(world_heads))):
            raise InvalidReference("the captured animation contains non-finite values (NaN or inf)")
        if frame_end <= frame_start:
            raise InvalidReference(f"the range must end after it starts, got {frame_start:g}..{frame_end:g}")
        if frames[0] > frame_start or frames[-1] < frame_end or np.any(np.diff(frames) <= 0):
            raise InvalidReference("the samples must be increasing and cover the whole range")
        if fps <= 0:
            raise InvalidReference(f"fps must be positive, got {fps}")

        # Bone rotations relative to rest, within the parent.
        rest = skeleton.rest_rotations
        parents = skeleton.parents[1:]
        rest_rel = transpose_times(rest[parents], rest[1:])
        local = transpose_times(rest_rel[None], transpose_times(world_rot[:, parents], world_rot[:, 1:]))
        q_joint = quat.continuous(quat.from_matrix(local))
        q_world = quat.from_matrix(world_rot)  # every bone's, once: the root's track and the glitch checks
        q_root = quat.continuous(q_world[:, 0])
        p_root = world_heads[:, 0]

        # Velocities at the samples by (central) differences, in seconds.
        t = (frames - frame_start) / fps
        w_joint = _angular_velocity(q_joint, t)
        w_root = _angular_velocity(q_root, t)
        v_root = np.gradient(p_root, t, axis=0)

        steps = int(np.floor((frame_end - frame_start) / fps / dt + 1e-9))
        tk = np.arange(steps + 1) * dt
        i0 = np.clip(np.searchsorted(t, tk, side="right") - 1, 0, len(t) - 2)
        alpha = np.clip((tk - t[i0]) / (t[i0 + 1] - t[i0]), 0.0, 1.0)

        def lerp(x: np.ndarray) -> np.ndarray:
            a = alpha.reshape((-1,) + (1,) * (x.ndim - 1))
            return x[i0] * (1 - a) + x[i0 + 1] * a

        # Cubic Hermite for the root path keeps position and velocity consistent.
        h = (t[i0 + 1] - t[i0])[:, None]
        a = alpha[:, None]
        h00, h10, h01, h11 = 2 * a**3 - 3 * a**2 + 1, a**3 - 2 * a**2 + a, -2 * a**3 + 3 * a**2, a**3 - a**2
        pos = h00 * p_root[i0] + h10 * h * v_root[i0] + h01 * p_root[i0 + 1] + h11 * h * v_root[i0 + 1]
        return cls(
            dt=dt, fps=float(fps), frame_start=float(frame_start),
            root_pos=pos,
            root_quat=quat.slerp(q_root[i0], q_root[i0 + 1], alpha),
            root_linvel=lerp(v_root), root_angvel=lerp(w_root),
            joint_quats=quat.slerp(q_joint[i0], q_joint[i0 + 1], alpha[:, None]),
            joint_angvel=lerp(w_joint), heads=lerp(world_heads),
            world_rot=world_rot, world_heads=world_heads,
            glitch_frames=_glitches(frames, fps, q_world[:, skeleton.lengths >= GLITCH_MIN_BONE], world_heads),
            small_glitches=_small_glitches(frames, fps, q_world, skeleton.lengths < GLITCH_MIN_BONE),
        )


def transpose_times(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``a^T @ b`` of 3 x 3 matrices, bit for bit ``np.einsum("...ji,...jk->...ik", a, b)``.

    The three products of each entry are summed in einsum's order (j = 0, 1, 2) in whole-array
    operations, which takes half einsum's time on a capture's thousands of frames.

    Args:
        a: (..., 3, 3) matrices, transposed in the product.
        b: (..., 3, 3) matrices; broadcasts against ``a``.

    Returns:
        (..., 3, 3) the products.
    """
    out = a[..., 0, :, None] * b[..., 0, None, :]
    term = np.empty_like(out)
    for j in (1, 2):
        np.multiply(a[..., j, :, None], b[..., j, None, :], out=term)
        out += term
    return out


def _angular_velocity(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Body-frame angular velocity of a quaternion track (F, ..., 4)."""
    w = np.zeros(q.shape[:-1] + (3,))
    if len(q) < 2:
        return w
    idx = np.arange(len(q))
    lo = np.maximum(idx - 1, 0)
    hi = np.minimum(idx + 1, len(q) - 1)
    span = (t[hi] - t[lo]).reshape((-1,) + (1,) * (q.ndim - 1))
    # The difference of the bracketing samples, taken in the middle sample's frame.
    rel_hi = quat.mul(quat.conj(q), q[hi])
    rel_lo = quat.mul(quat.conj(q), q[lo])
    return (quat.log(rel_hi) - quat.log(rel_lo)) / span


GLITCH_ANGULAR_SPEED = 50.0   # rad/s of any bone between two frames
GLITCH_LINEAR_SPEED = 15.0    # m/s of the root
GLITCH_MIN_BONE = 0.08        # m; fingers and thumbs in optical capture spin freely


def _glitches(frames: np.ndarray, fps: float, q: np.ndarray, world_heads: np.ndarray) -> np.ndarray:
    """Frames whose step to the next frame is physically implausible (marker swaps, pops); ``q`` (F, n, 4)
    the bones' world rotations."""
    if len(frames) < 2:
        return np.zeros(0)
    dt = np.diff(frames) / fps
    spin = (quat.angle_between(q[:-1], q[1:]).max(axis=1) if q.shape[1] else np.zeros(len(dt))) / dt
    speed = np.linalg.norm(np.diff(world_heads[:, 0], axis=0), axis=1) / dt
    return frames[:-1][(spin > GLITCH_ANGULAR_SPEED) | (speed > GLITCH_LINEAR_SPEED)]


def _small_glitches(frames: np.ndarray, fps: float, q_world: np.ndarray, short: np.ndarray) -> tuple:
    bones = np.flatnonzero(short)
    if len(frames) < 2 or len(bones) == 0:
        return ()
    q = q_world[:, bones]
    spin = quat.angle_between(q[:-1], q[1:]) / (np.diff(frames) / fps)[:, None]
    f_idx, b_idx = np.nonzero(spin > GLITCH_ANGULAR_SPEED)
    return tuple((float(frames[f]), int(bones[b])) for f, b in zip(f_idx, b_idx))
