"""Pose-bone channels -> armature-space pose matrices, the way Blender poses a bone without constraints.

``BKE_pchan_to_mat4``: basis = [R @ diag(scale), location], where a connected
bone ignores its location; ``BKE_armature_mat_bone_to_pose`` with full
inheritance: pose = parent pose @ inv(parent rest) @ rest @ basis.
Arrays are bones-major, (nb, F, ...), so that a bone's frames are contiguous.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import EULER_ORDERS, axis_angle_to_matrix, euler_to_matrix, pose_quat_to_matrix


@dataclass
class PoseChannels:
    """Every bone's transform channels per frame, (nb, F, size)."""

    location: np.ndarray     # (nb, F, 3)
    euler: np.ndarray        # (nb, F, 3)
    quaternion: np.ndarray   # (nb, F, 4)
    axis_angle: np.ndarray   # (nb, F, 4) angle, x, y, z
    scale: np.ndarray        # (nb, F, 3)


def basis_matrices(ch: PoseChannels, modes: tuple[str, ...], connected: np.ndarray) -> np.ndarray:
    """pose_bone.matrix_basis (nb, F, 4, 4) from the channels in each bone's rotation mode."""
    nb, F = ch.location.shape[:2]
    out = np.zeros((nb, F, 4, 4))
    modes_arr = np.array(modes)
    for mode in set(modes):
        sel = np.nonzero(modes_arr == mode)[0]
        if mode in EULER_ORDERS:
            rot = euler_to_matrix(ch.euler[sel], mode)
        elif mode == "AXIS_ANGLE":
            rot = axis_angle_to_matrix(ch.axis_angle[sel])
        elif mode == "QUATERNION":
            rot = pose_quat_to_matrix(ch.quaternion[sel])
        else:
            raise ValueError(f"unknown rotation mode {mode!r}")
        out[sel, :, :3, :3] = rot
    if np.any(ch.scale != 1.0):
        out[..., :3, :3] *= ch.scale[:, :, None, :]
    out[..., :3, 3] = ch.location
    out[np.asarray(connected, dtype=bool), :, :3, 3] = 0.0
    out[..., 3, 3] = 1.0
    return out


def forward_kinematics(rest_local: np.ndarray, parents: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Armature-space pose matrices (nb, F, 4, 4); bones come parents first, ``parents`` -1 at roots."""
    inv_rest = np.linalg.inv(rest_local)
    pose = np.empty_like(basis)
    for b, p in enumerate(parents):
        if p < 0:
            pose[b] = rest_local[b] @ basis[b]
        else:
            pose[b] = pose[p] @ ((inv_rest[p] @ rest_local[b]) @ basis[b])
    return pose
