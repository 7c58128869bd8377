"""A skeleton as plain arrays, the only thing the physics needs from a rig."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidSkeleton

MIN_BONE_LENGTH = 5e-4  # metres; Blender keeps bones shorter than this only by accident
MIN_HEIGHT = 0.3
MAX_HEIGHT = 10.0


@dataclass(frozen=True)
class Skeleton:
    """Bones in rest pose, in world metres, parents before children.

    ``rest_rotations[i]`` has the bone's local axes as columns (Blender's
    convention: +Y runs from head to tail).
    """

    names: tuple[str, ...]
    parents: np.ndarray          # (n,) int, -1 for the root
    heads: np.ndarray            # (n, 3)
    tails: np.ndarray            # (n, 3)
    rest_rotations: np.ndarray   # (n, 3, 3)
    index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.names)
        shapes = {"parents": (n,), "heads": (n, 3), "tails": (n, 3), "rest_rotations": (n, 3, 3)}
        for attr, shape in shapes.items():
            if np.shape(getattr(self, attr)) != shape:
                raise InvalidSkeleton(f"skeleton {attr} has shape {np.shape(getattr(self, attr))}, expected {shape}")
        if n == 0:
            raise InvalidSkeleton("the armature has no deform bones to simulate")
        for i, p in enumerate(self.parents):
            if p >= i:
                raise InvalidSkeleton(f"bone {self.names[i]!r} comes before its parent; order bones parents-first")
        roots = [self.names[i] for i in range(n) if self.parents[i] < 0]
        if len(roots) != 1:
            raise InvalidSkeleton(f"the simulated bones must form one tree with one root, found roots {roots}")
        object.__setattr__(self, "index", {name: i for i, name in enumerate(self.names)})

    def __len__(self) -> int:
        return len(self.names)

    @property
    def lengths(self) -> np.ndarray:
        """(n,) bone lengths, head to tail, m."""
        return np.linalg.norm(self.tails - self.heads, axis=1)

    def children(self, i: int) -> list[int]:
        """The direct children of bone ``i``.

        Args:
            i: a bone index.

        Returns:
            Their bone indices, ascending (empty for a leaf).
        """
        return [c for c in range(len(self)) if self.parents[c] == i]

    def subtree(self, i: int) -> list[int]:
        """Bone i and all its descendants.

        Args:
            i: a bone index.

        Returns:
            Bone indices, ``i`` first, then the descendants in skeleton (parents-first) order.
        """
        out = [i]
        for c in range(i + 1, len(self)):
            if self.parents[c] in out:
                out.append(c)
        return out

    def height(self, heads_world: np.ndarray | None = None) -> float:
        """Extent along world Z of a pose (rest pose by default).

        Args:
            heads_world: (m, 3) points of a pose, world, m; None for the rest pose's heads and tails.

        Returns:
            Highest minus lowest z, m.
        """
        pts = np.concatenate([self.heads, self.tails]) if heads_world is None else heads_world
        return float(np.ptp(pts[:, 2]))

    def check_lengths(self) -> None:
        """Raise ``InvalidSkeleton`` naming the bones shorter than ``MIN_BONE_LENGTH`` (0.5 mm)."""
        short = [n for n, length in zip(self.names, self.lengths) if length < MIN_BONE_LENGTH]
        if short:
            raise InvalidSkeleton(
                f"bones shorter than {MIN_BONE_LENGTH * 1000:g} mm cannot get a body: {', '.join(short)}. "
                "Give them length in Edit Mode or untick Deform on them"
            )

    def subset(self, keep: list[int]) -> Skeleton:
        """Bones ``keep`` (sorted), re-parented to their nearest kept ancestor.

        Args:
            keep: indices of the bones to keep, in any order; exactly one of them may lack a kept ancestor
                (the new root), else the new skeleton raises ``InvalidSkeleton``.

        Returns:
            A new skeleton of those bones, in ascending index order, with copied arrays.
        """
        keep = sorted(keep)
        remap = {old: new for new, old in enumerate(keep)}
        parents = []
        for old in keep:
            p = int(self.parents[old])
            while p >= 0 and p not in remap:
                p = int(self.parents[p])
            parents.append(remap.get(p, -1))
        return Skeleton(
            names=tuple(self.names[i] for i in keep),
            parents=np.array(parents, dtype=int),
            heads=self.heads[keep].copy(),
            tails=self.tails[keep].copy(),
            rest_rotations=self.rest_rotations[keep].copy(),
        )


def check_height(height: float) -> None:
    """Human sizes from 0.3 m (a doll) to 10 m (a giant robot); beyond, the unit is wrong and the hint says which.

    Args:
        height: the figure's height, m (scene units read as metres).

    Raises:
        InvalidSkeleton: the height is not finite or lies outside [MIN_HEIGHT, MAX_HEIGHT].
    """
    if not np.isfinite(height):
        raise InvalidSkeleton("the figure's size is not a finite number; check the armature's transforms")
    if not MIN_HEIGHT <= height <= MAX_HEIGHT:
        from .plausibility import unit_factor
        if height > MAX_HEIGHT:
            factor, unit = unit_factor(height)
            hint = (f" It looks like {unit} read as metres ({height * factor:.2f} m at {factor:g} m per unit): "
                    f"re-import with Scale {factor:g} (the BVH and FBX importers' Scale option), or scale the "
                    f"armature by {factor:g} and apply the scale (Ctrl+A > Scale)")
        else:
            hint = " Scale the armature up to real size in metres and apply the scale (Ctrl+A > Scale)"
        raise InvalidSkeleton(
            f"the figure is {height:.3g} m tall, outside the {MIN_HEIGHT}-{MAX_HEIGHT:g} m this accepts.{hint}"
        )
