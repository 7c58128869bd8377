"""The hand-off at the end of a range into the next motion.

The next motion is aligned on the ground (a turn about world Z and a
horizontal shift, its height kept) so that its root at the hand-off frame
sits where the figure is; over the recover window the targets cross-fade
from the capture into it, so the recover blend delivers the figure onto the
next motion's pose and velocity rather than back onto the capture.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import quat
from .layers import ControllerLayer, mix_layers
from .reference import Reference
from .skeleton import Skeleton


@dataclass(frozen=True)
class GroundAlignment:
    """x -> R_z(yaw) (x - pivot) + pivot + shift, with shift horizontal."""

    yaw: float                 # radians about world +Z
    pivot: np.ndarray          # (3,)
    shift: np.ndarray          # (3,), z = 0

    @property
    def quat(self) -> np.ndarray:
        """(4,) the turn about world Z as a quaternion, w first."""
        return np.array([np.cos(self.yaw / 2), 0.0, 0.0, np.sin(self.yaw / 2)])

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) the turn about world Z as a matrix."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def matrix(self) -> np.ndarray:
        """The same as a 4x4 world transform.

        Returns:
            (4, 4) homogeneous transform, world, m.
        """
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.pivot + self.shift - self.rotation @ self.pivot
        return m

    def points(self, p: np.ndarray) -> np.ndarray:
        """Move points.

        Args:
            p: (..., 3) positions, world, m.

        Returns:
            (..., 3) the moved positions.
        """
        return (np.asarray(p) - self.pivot) @ self.rotation.T + self.pivot + self.shift

    def vectors(self, v: np.ndarray) -> np.ndarray:
        """Turn world-frame vectors (velocities, directions); the shift does not apply.

        Args:
            v: (..., 3) vectors, world.

        Returns:
            (..., 3) the turned vectors.
        """
        return np.asarray(v) @ self.rotation.T

    def rotations(self, q: np.ndarray) -> np.ndarray:
        """Turn world orientations: ``R_z(yaw) @ R(q)``.

        Args:
            q: (..., 4) world orientations, w first.

        Returns:
            (..., 4) the turned orientations.
        """
        return quat.mul(np.broadcast_to(self.quat, np.shape(q)), q)


def heading_difference(q_from: np.ndarray, q_to: np.ndarray) -> float:
    """Turn about world Z (radians, -pi..pi) taking frame q_from's heading onto q_to's.

    The twist about Z of the relative rotation: frame-independent, so it
    needs no idea of which bone axis points forward.

    Args:
        q_from: (4,) the first orientation, world, w first.
        q_to: (4,) the second orientation, world, w first.

    Returns:
        The yaw, radians in [-pi, pi).
    """
    rel = quat.mul(np.asarray(q_to, dtype=float), quat.conj(np.asarray(q_from, dtype=float)))
    yaw = 2.0 * np.arctan2(rel[3], rel[0])
    return float((yaw + np.pi) % (2 * np.pi) - np.pi)


def ground_alignment(pos_from: np.ndarray, quat_from: np.ndarray, pos_to: np.ndarray,
                     quat_to: np.ndarray) -> GroundAlignment:
    """Align a root at (pos_from, quat_from) onto (pos_to, quat_to) in heading and ground position.

    Args:
        pos_from: (3,) the root to move, world, m.
        quat_from: (4,) its orientation, world, w first.
        pos_to: (3,) where it should stand, world, m (its height is not matched).
        quat_to: (4,) the orientation whose heading it should take.

    Returns:
        The turn about ``pos_from`` and the horizontal shift.
    """
    pos_from, pos_to = np.asarray(pos_from, dtype=float), np.asarray(pos_to, dtype=float)
    shift = pos_to - pos_from
    shift[2] = 0.0
    return GroundAlignment(heading_difference(quat_from, quat_to), pos_from.copy(), shift)


def aligned_reference(ref: Reference, a: GroundAlignment) -> Reference:
    """The same motion moved by a ground alignment.

    Args:
        ref: the motion.
        a: the alignment.

    Returns:
        A copy with root path, root orientation and linear velocity, heads and scene-rate frames moved
        (angular velocities are body-frame and joint rotations are local, so those stay).
    """
    return replace(
        ref, root_pos=a.points(ref.root_pos), root_quat=a.rotations(ref.root_quat),
        root_linvel=a.vectors(ref.root_linvel),  # angular velocity is body-frame: unchanged
        heads=a.points(ref.heads), world_heads=a.points(ref.world_heads),
        world_rot=np.einsum("ij,...jk->...ik", a.rotation, ref.world_rot))


def recover_weights(steps: int, recover_steps: int) -> np.ndarray:
    """(K+1,) weight of the next motion: 0 until the recover window, smoothstep to 1 at the end.

    Args:
        steps: K, the range's control steps.
        recover_steps: the recover window's length in control steps (at least 1 is used).

    Returns:
        (K+1,) weights in [0, 1], one per control step 0..K.
    """
    k = np.arange(steps + 1, dtype=float)
    start = steps - max(int(recover_steps), 1)
    x = np.clip((k - start) / max(steps - start, 1), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def hand_off(skeleton: Skeleton, ref: Reference, next_ref: Reference, recover_steps: int
             ) -> tuple[Reference, GroundAlignment]:
    """Targets that cross-fade into the next motion over the recover window.

    ``next_ref`` runs on the same control steps as ``ref``, with the
    hand-off frame of the next motion at the range's last step. It is
    aligned to the capture's root there first. Steps before the window keep
    ``ref`` exactly.

    Args:
        skeleton: the figure's bones.
        ref: the capture's targets over the range.
        next_ref: the next motion's targets on the same control steps (K+1).
        recover_steps: the recover window's length in control steps.

    Returns:
        ``(targets, alignment)``: the cross-faded targets (the capture's scene-rate frames and glitches
        kept) and how the next motion was moved onto the capture.
    """
    K = ref.steps
    align = ground_alignment(next_ref.root_pos[K], next_ref.root_quat[K], ref.root_pos[K], ref.root_quat[K])
    nxt = aligned_reference(next_ref, align)
    w = recover_weights(K, recover_steps)
    full = np.ones(len(skeleton) - 1, dtype=bool)
    mixed = mix_layers(skeleton, [ControllerLayer("capture", ref, 1.0 - w, full),
                                  ControllerLayer("next motion", nxt, w, full)]).reference
    first = int(np.flatnonzero(w > 0)[0]) if np.any(w > 0) else K + 1
    keep = slice(0, max(first - 1, 0))  # one step of overlap keeps the velocities' differences central

    def splice(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        out = b.copy()
        out[keep] = a[keep]
        return out
    fields = ("root_pos", "root_quat", "root_linvel", "root_angvel", "joint_quats", "joint_angvel", "heads")
    spliced = {f: splice(getattr(ref, f), getattr(mixed, f)) for f in fields}
    for f in ("root_quat", "joint_quats"):  # one hemisphere across the splice
        spliced[f] = quat.continuous(spliced[f])
    out = replace(mixed, **spliced,
                  world_rot=ref.world_rot, world_heads=ref.world_heads,
                  glitch_frames=ref.glitch_frames, small_glitches=ref.small_glitches)
    return out, align
