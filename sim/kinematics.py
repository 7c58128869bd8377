"""Forward kinematics of a skeleton from root pose and rest-relative joint rotations."""
from __future__ import annotations

import numpy as np

from . import quat
from .skeleton import Skeleton


def forward(skeleton: Skeleton, root_pos: np.ndarray, root_quat: np.ndarray,
            joint_quats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World bone frames (T, n, 3, 3) and heads (T, n, 3).

    ``joint_quats[t, j]`` is bone j+1's rotation relative to its rest frame
    within its parent (``Reference.joint_quats`` before any joint zero), so
    bones keep their rest offsets: per-joint translation channels of a
    capture are not part of the result.

    Args:
        skeleton: the bones, with their rest frames and heads.
        root_pos: (T, 3) root bone head, world, m.
        root_quat: (T, 4) root bone's world rotation, w first.
        joint_quats: (T, n-1, 4) each non-root bone's rotation relative to its rest frame, w first.

    Returns:
        ``(world, pos)``: (T, n, 3, 3) world bone rotations (bone axes as columns) and (T, n, 3) bone
        heads, world, m.
    """
    rest, heads, parents = skeleton.rest_rotations, skeleton.heads, skeleton.parents
    T, n = len(root_pos), len(skeleton)
    local = quat.to_matrix(joint_quats)
    world = np.empty((T, n, 3, 3))
    pos = np.empty((T, n, 3))
    world[:, 0] = quat.to_matrix(root_quat)
    pos[:, 0] = root_pos
    for i in range(1, n):
        p = int(parents[i])
        rest_rel = rest[p].T @ rest[i]
        offset = rest[p].T @ (heads[i] - heads[p])
        world[:, i] = world[:, p] @ rest_rel @ local[:, i - 1]
        pos[:, i] = pos[:, p] + world[:, p] @ offset
    return world, pos
