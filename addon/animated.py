"""Animated settings read at every simulation step, not every scene frame.

An animator keys ``joint_strength`` to 0 at frame 120 and back to 1 by 160;
the physics runs at 100 Hz, so each F-curve is evaluated at the fractional
frame of every control step. Curves are looked up in the active action and
in the NLA strips (with their time mapping); where none exists the current
property value holds for the whole range.
"""
from __future__ import annotations

import numpy as np

from . import action_io


def _curves(obj, data_path: str, index: int):
    """(strip or None, fcurve) pairs that animate ``data_path[index]``, top of the stack first."""
    ad = obj.animation_data
    if ad is None:
        return []
    found = []
    if ad.action is not None:
        for fc in action_io.iter_fcurves(ad.action):
            if fc.data_path == data_path and fc.array_index == index and not fc.mute:
                found.append((None, fc))
    for track in reversed(list(ad.nla_tracks)):
        if track.mute:
            continue
        for strip in track.strips:
            if strip.mute or strip.action is None:
                continue
            for fc in action_io.iter_fcurves(strip.action):
                if fc.data_path == data_path and fc.array_index == index and not fc.mute:
                    found.append((strip, fc))
    return found


def _strip_time(strip, frame: float) -> float | None:
    """Action time of a scene frame inside an NLA strip (None outside it)."""
    if not (strip.frame_start <= frame <= strip.frame_end):
        return None
    length = strip.action_frame_end - strip.action_frame_start
    local = (frame - strip.frame_start) / max(strip.scale, 1e-9)
    if length > 0 and strip.repeat > 1.0:
        local = local % length if local < length * strip.repeat else length
    return strip.action_frame_start + local


def is_animated(obj, data_path: str, index: int = 0) -> bool:
    """Whether an unmuted F-curve (in the active action or an NLA strip) drives ``data_path[index]``."""
    return bool(_curves(obj, data_path, index))


def sample(obj, data_path: str, frames: np.ndarray, default: float, index: int = 0) -> np.ndarray:
    """The property's value at every (fractional) frame."""
    curves = _curves(obj, data_path, index)
    if not curves:
        return np.full(len(frames), float(default))
    out = np.empty(len(frames))
    for i, f in enumerate(frames):
        value = None
        for strip, fc in curves:
            if strip is None:
                value = fc.evaluate(float(f))
                break
            t = _strip_time(strip, float(f))
            if t is not None:
                value = fc.evaluate(t)
                break
        out[i] = default if value is None else value
    return out
