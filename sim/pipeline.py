"""One call from captured samples to a simulated, measured result."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anthropometry import HEAD_TOP
from .humanoid import Humanoid, build_humanoid, figure_height
from .metrics import TrackingReport, tracking_report
from .reference import Reference
from .schedule import Impulse, StrengthSchedule
from .settings import SimSettings
from .simulation import ProgressCallback, SimResult, Simulation
from .skeleton import Skeleton, check_height


@dataclass
class Run:
    humanoid: Humanoid
    reference: Reference
    result: SimResult
    report: TrackingReport


def prepare(skeleton: Skeleton, frames: np.ndarray, fps: float, world_rot: np.ndarray, world_heads: np.ndarray,
            frame_start: float, frame_end: float, settings: SimSettings,
            schedule: StrengthSchedule | None = None, impulses: tuple[Impulse, ...] = ()) -> Simulation:
    """Validate, resample and build; the returned simulation has not stepped yet."""
    skeleton.check_lengths()
    reference = Reference.from_samples(skeleton, frames, fps, world_rot, world_heads, frame_start, frame_end,
                                       dt=settings.control_dt)
    check_height(figure_height(skeleton, reference.world_heads) + HEAD_TOP)
    humanoid = build_humanoid(skeleton, reference.world_rot, reference.world_heads, reference.joint_quats,
                              np.concatenate([reference.root_pos, reference.root_quat], axis=1),
                              body_mass=settings.body_mass, control_dt=settings.control_dt,
                              substeps=settings.substeps, friction=settings.friction,
                              part_overrides=dict(settings.part_overrides))
    return Simulation(humanoid, reference.with_joint_zero(humanoid.joint_zero), settings, schedule, tuple(impulses))


def finish(sim: Simulation) -> Run:
    result = sim.result()
    report = tracking_report(sim.h, sim.ref, result, sim.settings.blend_in, sim.settings.blend_out)
    return Run(sim.h, sim.ref, result, report)


def simulate(skeleton: Skeleton, frames: np.ndarray, fps: float, world_rot: np.ndarray, world_heads: np.ndarray,
             frame_start: float, frame_end: float, settings: SimSettings,
             progress: ProgressCallback | None = None, schedule: StrengthSchedule | None = None,
             impulses: tuple[Impulse, ...] = ()) -> Run:
    sim = prepare(skeleton, frames, fps, world_rot, world_heads, frame_start, frame_end, settings, schedule, impulses)
    sim.run(progress)
    return finish(sim)
