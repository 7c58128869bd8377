"""Where each body segment ends: at its child joints, never at an importer's bone tail.

Importers choose bone tails freely: Blender's glTF importer (Bone Dir "Blender") points every bone along
its node's axis with the length of the nearest child offset, which under a scaled node is 100x the joint
spacing; FBX adds ``_end`` leaf bones or invents tails; BVH leaves end sites at zero length. Only the joint
positions (bone heads) are the same whatever the importer chose, so a segment runs from its joint to the
joint of the child that continues it (the mean of several, such as the finger roots of a hand). A leaf
bone, or one whose child sits on its own joint, gets an anthropometric length (scaled to the figure) along
its own bone when that agrees with its parent segment within 60 degrees, else along the parent segment.
"""
from __future__ import annotations

import numpy as np

from .anthropometry import REFERENCE_HEIGHT
from .body_parts import BonePart

# The child segments that continue a segment, in order of preference.
CONTINUES: dict[str, tuple[str, ...]] = {
    "pelvis": ("spine", "chest", "thigh", "pelvis"),
    "spine": ("spine", "chest", "neck", "head"),
    "chest": ("chest", "neck", "spine", "head"),
    "neck": ("neck", "head"),
    "head": ("head",),
    "clavicle": ("clavicle", "upper_arm"),
    "upper_arm": ("upper_arm", "forearm"),
    "forearm": ("forearm", "hand"),
    "hand": ("hand", "finger"),
    "finger": ("finger",),
    "thigh": ("thigh", "shin"),
    "shin": ("shin", "foot"),
    "foot": ("foot", "toe"),
    "toe": ("toe",),
    "other": (),
}

# Leaf segment lengths for a 1.75 m figure, metres (Winter's segment tables, rounded; the head from the
# skull base to the sphere's far side, as humanoid places it).
LEAF_LENGTH: dict[str, float] = {
    "pelvis": 0.10, "spine": 0.12, "chest": 0.15, "neck": 0.10, "head": 0.15, "clavicle": 0.15,
    "upper_arm": 0.29, "forearm": 0.25, "hand": 0.09, "finger": 0.025, "thigh": 0.42, "shin": 0.42,
    "foot": 0.15, "toe": 0.05, "other": 0.05,
}
LEAF_AGREEMENT = np.cos(np.radians(60.0))
COINCIDENT = 1e-3  # a child joint this close (x figure height / 1.75 m) to the bone's own joint continues nothing


def segment_ends(heads: np.ndarray, parents: np.ndarray, bone_tails: np.ndarray, parts: list[BonePart],
                 height: float) -> np.ndarray:
    """(n, 3) end point of every bone's segment, in the frame of ``heads`` (the rest pose).

    ``bone_tails`` are the rig's own tails, used only for a leaf bone's direction when they agree
    with its parent segment; ``height`` is the figure's standing height.

    Args:
        heads: (n, 3) bone heads (joints), m.
        parents: (n,) parent index per bone, -1 for the root.
        bone_tails: (n, 3) the rig's bone tails, in the frame of ``heads``.
        parts: (n,) the recognised part of each bone.
        height: the figure's standing height, m (scales leaf lengths and the coincidence tolerance).

    Returns:
        (n, 3) segment end per bone, in the frame of ``heads``, m.
    """
    n = len(heads)
    scale = height / REFERENCE_HEIGHT
    children: list[list[int]] = [[] for _ in range(n)]
    for c in range(n):
        if parents[c] >= 0:
            children[int(parents[c])].append(c)
    ends = np.empty((n, 3))
    for i in range(n):
        end = _continuing_joint(i, heads, children, parts, COINCIDENT * scale)
        if end is None:
            seg = parts[i].segment
            direction = _leaf_direction(i, heads, parents, bone_tails, ends, seg)
            length = LEAF_LENGTH[seg] * scale
            end = heads[i] + direction * length
        ends[i] = end
    return ends


def _continuing_joint(i: int, heads: np.ndarray, children: list[list[int]], parts: list[BonePart],
                      min_length: float) -> np.ndarray | None:
    kids = [c for c in children[i] if np.linalg.norm(heads[c] - heads[i]) > min_length]
    if not kids:
        return None
    for seg in CONTINUES[parts[i].segment]:
        chosen = [c for c in kids if parts[c].segment == seg]
        if chosen:
            return np.mean(heads[chosen], axis=0)
    return heads[max(kids, key=lambda c: _subtree_size(c, children))]


def _subtree_size(i: int, children: list[list[int]]) -> int:
    return 1 + sum(_subtree_size(c, children) for c in children[i])


def _leaf_direction(i: int, heads: np.ndarray, parents: np.ndarray, bone_tails: np.ndarray,
                    ends: np.ndarray, segment: str) -> np.ndarray:
    own = _unit(bone_tails[i] - heads[i])
    p = int(parents[i])
    if own is not None and segment == "foot":  # a foot without toes points forward, not on down the shin
        return own
    if p < 0:
        return own if own is not None else np.array([0.0, 0.0, 1.0])
    along = _unit(heads[i] - heads[p])
    if along is None:  # the bone sits on its parent's joint: continue the parent's segment
        along = _unit(ends[p] - heads[p])
    if along is None:
        return own if own is not None else np.array([0.0, 0.0, 1.0])
    if own is not None and float(np.dot(own, along)) >= LEAF_AGREEMENT:
        return own
    return along


def _unit(v: np.ndarray) -> np.ndarray | None:
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 1e-9 else None
