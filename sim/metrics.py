"""How closely the double followed the capture."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .humanoid import Humanoid
from .stance import geom_bottoms_posed
from .reference import Reference
from .simulation import SimResult

GLITCH_MARGIN = 0.5  # seconds around a capture glitch that the clean maximum skips


@dataclass(frozen=True)
class TrackingReport:
    """How closely a run followed its capture: bone-head errors, foot penetration, root heights.

    Errors are measured between the blend windows (``window``); ``per_step`` covers every step.
    ``root_height_start`` and ``root_height_end`` are the root's height above the figure's floor at the
    first and last step of the range, m.
    """

    mean_error: float        # metres, over bones and steps in the window
    max_error: float
    per_step: np.ndarray     # (K+1,) mean over bones
    window: tuple[int, int]  # control steps measured
    foot_penetration: float  # deepest foot point below the floor, metres (>= 0)
    foot_penetration_clean: float  # the same away from capture glitches
    root_height_start: float
    root_height_end: float
    glitch_frames: np.ndarray        # capture frames flagged as implausible jumps
    max_error_clean: float           # max error away from glitches (GLITCH_MARGIN seconds)

    def summary(self) -> str:
        """One line for the user.

        Returns:
            Mean and max error and the deepest foot, in mm, plus the capture's glitch frames (the first five)
            and the figures away from them when it has any.
        """
        text = (f"tracking error mean {self.mean_error * 1000:.1f} mm, max {self.max_error * 1000:.1f} mm; "
                f"deepest foot {self.foot_penetration * 1000:.1f} mm below the floor")
        if len(self.glitch_frames):
            shown = (", ".join(f"{f:g}" for f in self.glitch_frames[:5])
                     + (" ..." if len(self.glitch_frames) > 5 else ""))
            text += (f"; the capture jumps implausibly at frame(s) {shown} (away from them: max "
                     f"{self.max_error_clean * 1000:.1f} mm, deepest foot {self.foot_penetration_clean * 1000:.1f} mm)")
        return text


def tracking_report(humanoid: Humanoid, reference: Reference, result: SimResult,
                    skip_start_frames: float = 0.0, skip_end_frames: float = 0.0,
                    floor_heights: np.ndarray | None = None) -> TrackingReport:
    """Bone-head distance, simulation against capture, between the blend windows.

    Args:
        humanoid: the simulated figure.
        reference: what it tracked.
        result: the run (rows past the range, where a released figure settled, are not measured).
        skip_start_frames: the blend-in, not measured.
        skip_end_frames: the blend-out, not measured.
        floor_heights: (K+1,) the floor's height per step where it follows the capture's stance.

    Returns:
        The report.
    """
    K = min(len(result.body_pos), reference.steps + 1) - 1
    per_step_bone = np.linalg.norm(result.body_pos[: K + 1] - reference.heads[: K + 1], axis=2)
    steps_per_frame = 1.0 / (reference.fps * reference.dt)
    lo = min(int(np.ceil(skip_start_frames * steps_per_frame)), K)
    hi = max(K - int(np.ceil(skip_end_frames * steps_per_frame)), lo)
    window = per_step_bone[lo: hi + 1]
    frames = reference.frame_of_step(np.arange(lo, hi + 1))
    near_all = reference.near_glitches(GLITCH_MARGIN, np.arange(K + 1))
    near = near_all[lo: hi + 1]
    masked = window.copy()
    masked[near] = 0.0
    for f, bone in reference.small_glitches:
        hit = np.abs(frames - f) <= GLITCH_MARGIN * reference.fps
        masked[np.ix_(hit, humanoid.skeleton.subtree(bone))] = 0.0
    clean = masked
    sink = np.zeros(K + 1)
    if len(humanoid.foot_geoms):
        floor = humanoid.floor_height if floor_heights is None else np.asarray(floor_heights)[: K + 1]
        sink = floor - geom_bottoms_posed(humanoid.model, humanoid.body_ids, result.body_pos[: K + 1],
                                          result.body_quat[: K + 1], humanoid.foot_geoms).min(axis=1)
    sink = np.maximum(sink, 0.0)
    deepest = float(sink.max())
    deepest_clean = float(sink[~near_all].max()) if np.any(~near_all) else deepest
    return TrackingReport(
        mean_error=float(window.mean()), max_error=float(window.max()), per_step=per_step_bone.mean(axis=1),
        window=(lo, hi), foot_penetration=deepest, foot_penetration_clean=deepest_clean,
        root_height_start=float(result.body_pos[0, 0, 2] - humanoid.floor_height),
        root_height_end=float(result.body_pos[K, 0, 2] - humanoid.floor_height),
        glitch_frames=np.asarray(reference.glitch_frames), max_error_clean=float(clean.max()),
    )
