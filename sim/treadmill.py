"""In-place loops (a game's walk cycle: the feet cycle while the root stays put) on a moving floor.

Tracked as it is, such a loop has the feet slide backwards over a floor that holds them with friction,
and the figure fights the capture. On a treadmill running at the walk's speed the same loop is what a
person does. Physics does not tell a floor moving at -v from a figure moving at +v over a still floor
(Galilean invariance), so the figure is simulated walking forward at v over the plain floor and the result
is shifted back by v t: the bake stays in place, as the loop was, and its feet grip.
"""
from __future__ import annotations

import numpy as np

from .body_parts import BonePart

MIN_SPEED = 0.2          # m/s of the stance foot backwards: slower is standing, not walking in place
MAX_ROOT_TRAVEL = 0.25   # of the distance the stance foot slides: more and the root does travel
MIN_SECONDS = 0.5


def belt_velocity(parts: list[BonePart], world_heads: np.ndarray, fps: float) -> np.ndarray | None:
    """(3,) world velocity of the travel an in-place loop stands for, None if the root does travel.

    Args:
        parts: (n,) the recognised part of each bone.
        world_heads: (F, n, 3) captured bone heads at scene rate, world, m.
        fps: scene frames per second.

    Returns:
        (3,) the belt's opposite: the forward travel velocity, m/s, z = 0; None when the clip is not an
        in-place walk (too short, no left and right foot, the stance foot not sliding back, or the root
        travelling).
    """
    F = len(world_heads)
    if F < 3 or F / fps < MIN_SECONDS:
        return None
    feet = [i for i, p in enumerate(parts) if p.segment in ("foot", "toe") and p.side in ("L", "R")]
    if len({parts[i].side for i in feet}) < 2:
        return None
    # The stance foot is the lowest foot bone on each frame; in place it slides backwards at -v.
    lowest = np.array(feet)[np.argmin(world_heads[:, feet, 2], axis=1)]
    pos = world_heads[np.arange(F), lowest, :2]
    step = np.diff(pos, axis=0) * fps
    same = lowest[1:] == lowest[:-1]
    if same.sum() < 0.5 * (F - 1):
        return None
    slide = -np.median(step[same], axis=0)
    speed = float(np.linalg.norm(slide))
    if speed < MIN_SPEED:
        return None
    root_travel = float(np.linalg.norm(world_heads[-1, 0, :2] - world_heads[0, 0, :2]))
    if root_travel > MAX_ROOT_TRAVEL * speed * (F - 1) / fps:
        return None
    return np.array([slide[0], slide[1], 0.0])


def shift(world_heads: np.ndarray, frames: np.ndarray, frame_start: float, fps: float,
          velocity: np.ndarray) -> np.ndarray:
    """``world_heads`` (F, n, 3) moved by ``velocity`` times the time since ``frame_start``.

    Args:
        world_heads: (F, n, 3) bone heads, world, m.
        frames: (F,) the scene frame of each row.
        frame_start: the frame at which the shift is zero.
        fps: scene frames per second.
        velocity: (3,) world velocity, m/s.

    Returns:
        (F, n, 3) the shifted heads, a new array.
    """
    t = (np.asarray(frames, dtype=float) - frame_start) / fps
    return world_heads + t[:, None, None] * velocity
