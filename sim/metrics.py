"""How closely the double followed the capture."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .humanoid import Humanoid, geom_bottoms
from .reference import Reference
from .simulation import SimResult


@dataclass(frozen=True)
class TrackingReport:
    mean_error: float        # metres, over bones and steps in the window
    max_error: float
    per_step: np.ndarray     # (K+1,) mean over bones
    window: tuple[int, int]  # control steps measured
    foot_penetration: float  # deepest foot point below the floor, metres (>= 0)
    root_height_start: float
    root_height_end: float

    def summary(self) -> str:
        return (f"tracking error mean {self.mean_error * 1000:.1f} mm, max {self.max_error * 1000:.1f} mm; "
                f"deepest foot {self.foot_penetration * 1000:.1f} mm below the floor")


def tracking_report(humanoid: Humanoid, reference: Reference, result: SimResult,
                    skip_start_frames: float = 0.0, skip_end_frames: float = 0.0) -> TrackingReport:
    """Bone-head distance, simulation against capture, between the blend windows."""
    K = len(result.body_pos) - 1
    per_step_bone = np.linalg.norm(result.body_pos - reference.heads[: K + 1], axis=2)
    steps_per_frame = 1.0 / (reference.fps * reference.dt)
    lo = min(int(np.ceil(skip_start_frames * steps_per_frame)), K)
    hi = max(K - int(np.ceil(skip_end_frames * steps_per_frame)), lo)
    window = per_step_bone[lo: hi + 1]
    data = mujoco.MjData(humanoid.model)
    deepest = 0.0
    if len(humanoid.foot_geoms):
        for k in range(0, K + 1):
            data.qpos[:] = result.qpos[k]
            mujoco.mj_kinematics(humanoid.model, data)
            low = geom_bottoms(humanoid.model, data, humanoid.foot_geoms).min()
            deepest = max(deepest, humanoid.floor_height - low)
    return TrackingReport(
        mean_error=float(window.mean()), max_error=float(window.max()), per_step=per_step_bone.mean(axis=1),
        window=(lo, hi), foot_penetration=float(deepest),
        root_height_start=float(result.body_pos[0, 0, 2] - humanoid.floor_height),
        root_height_end=float(result.body_pos[-1, 0, 2] - humanoid.floor_height),
    )
