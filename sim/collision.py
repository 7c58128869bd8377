"""Who touches whom and whose contact wins: MuJoCo contype/conaffinity bits for the world, the props and
each figure, and the geom priorities."""
from __future__ import annotations

# Geom priorities: in a contact the higher one's solref, solimp and friction are used outright. Without solmix
# (MuJoCo 4.1+) static and kinematic colliders outrank the figures and props, so walls stay as stiff as the
# step allows (4.0.1 gets that from solmix 1000 and leaves them at 0). A geom meant to win against anything,
# colliders included, needs a priority above FIXED_PRIORITY.
FIXED_PRIORITY = 1

# Collision bits: bit 0 static world (floor, walls, kinematic movers), bit 1 dynamic props,
# bits 2.. one per character. A character touches everything but itself.
WORLD_BIT, PROP_BIT, FIRST_CHARACTER_BIT = 1, 2, 2
MAX_CHARACTERS = 29


def character_bits(index: int, count: int) -> tuple[int, int]:
    """Collision bits of one figure's geoms: it touches the world, the props and the other figures.

    Args:
        index: the figure's index in the scene, 0-based (below ``MAX_CHARACTERS``).
        count: how many figures the scene holds.

    Returns:
        ``(contype, conaffinity)`` for the figure's geoms.
    """
    all_chars = sum(1 << (FIRST_CHARACTER_BIT + i) for i in range(count))
    own = 1 << (FIRST_CHARACTER_BIT + index)
    return own, WORLD_BIT | PROP_BIT | (all_chars & ~own)


def world_bits(count: int, dynamic: bool) -> tuple[int, int]:
    """Collision bits of a world geom: the floor, a static or kinematic collider, or a dynamic prop.

    Args:
        count: how many figures the scene holds.
        dynamic: a dynamic prop (touches the world, the props and every figure) rather than a static or
            kinematic collider (touches the props and the figures, not the rest of the world).

    Returns:
        ``(contype, conaffinity)`` for the geom.
    """
    all_chars = sum(1 << (FIRST_CHARACTER_BIT + i) for i in range(count))
    if dynamic:
        return PROP_BIT, WORLD_BIT | PROP_BIT | all_chars
    return WORLD_BIT, PROP_BIT | all_chars
# A foot outranks the colliders too: its contacts take its own friction (which follows the capture's grip)
# and its stiffer softness, whatever it stands on.
FOOT_PRIORITY = FIXED_PRIORITY + 1
