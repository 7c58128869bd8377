"""One call from captured samples to a simulated, measured result."""
from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from .anthropometry import HEAD_TOP
from .humanoid import CharacterModelInput, Humanoid, build_scene, figure_height
from .metrics import TrackingReport, tracking_report
from .reference import Reference
from .schedule import Impulse, StrengthSchedule
from .settings import SimSettings
from .errors import InvalidSetting
from .handoff import GroundAlignment, hand_off
from .layers import ControllerLayer, MixedTargets, mix_layers
from .simulation import ProgressCallback, SceneSimulation, SimResult, Simulation
from .skeleton import Skeleton, check_height
from .world import Movers


@dataclass
class Run:
    """A finished single-figure run.

    Attributes:
        humanoid: the simulated figure.
        reference: what it tracked, joint rotations measured from ``humanoid.joint_zero``.
        result: the recording.
        report: how closely it followed.
    """

    humanoid: Humanoid
    reference: Reference
    result: SimResult
    report: TrackingReport


def prepare(skeleton: Skeleton, frames: np.ndarray, fps: float, world_rot: np.ndarray, world_heads: np.ndarray,
            frame_start: float, frame_end: float, settings: SimSettings,
            schedule: StrengthSchedule | None = None, impulses: tuple[Impulse, ...] = (),
            targets: MixedTargets | None = None) -> Simulation:
    """One figure alone on its capture's floor: ``prepare_scene`` with one character and no colliders.

    Validates, resamples and builds; the returned simulation has not stepped yet.

    ``targets`` (controller layers, a hand-off, built from these samples) replace
    them as what the figure tracks.

    Args:
        skeleton: the bones to simulate.
        frames: (F,) increasing scene frames of the samples, covering the range.
        fps: scene frames per second.
        world_rot: (F, n, 3, 3) captured bone rotations, world.
        world_heads: (F, n, 3) captured bone heads, world, m.
        frame_start: the range's first scene frame.
        frame_end: its last scene frame.
        settings: the figure's settings.
        schedule: animated strengths (K+1 rows); None for the settings' constant ones.
        impulses: hits to apply during the run.
        targets: mixed targets to track instead of the samples; their gain multipliers fold into ``schedule``.

    Returns:
        The simulation at step 0.

    Raises:
        InvalidSkeleton: bones too short or a figure outside the accepted heights.
        InvalidReference: samples that cannot be tracked.
        InvalidSetting: a schedule or impulse that does not fit the figure or the range.
    """
    character = CharacterInput(skeleton, frames, fps, world_rot, world_heads, settings, schedule, tuple(impulses),
                               targets)
    return prepare_scene([character], frame_start, frame_end).characters[0]


def _scaled_schedule(schedule: StrengthSchedule | None, steps: int, settings: SimSettings,
                     targets: MixedTargets) -> StrengthSchedule:
    if targets.joint_gain is None and targets.root_gain is None:
        return schedule
    if schedule is None:
        schedule = StrengthSchedule.constant(steps, settings.joint_strength, settings.root_strength,
                                             settings.part_strength)
    return schedule.scaled(targets.joint_gain, targets.root_gain)


def controller_targets(skeleton: Skeleton, layers: list[ControllerLayer], settings: SimSettings,
                       next_motion: Reference | None = None) -> tuple[MixedTargets, GroundAlignment | None]:
    """A layer stack mixed, then (optionally) handed off into the next motion over the recover window.

    Args:
        skeleton: the figure's bones.
        layers: the controller layers, at least one.
        settings: the figure's settings (the recover window's length).
        next_motion: the next motion's targets on the same control steps, or None for no hand-off.

    Returns:
        ``(targets, alignment)``: the mixed (and handed-off) targets, and how the next motion was moved onto
        the capture (None without one).

    Raises:
        InvalidSetting: a hand-off with a recover window shorter than ``MIN_HANDOFF_FRAMES``, or layers
            that do not fit (``layers.mix_layers``).
    """
    targets = mix_layers(skeleton, layers)
    if next_motion is None:
        return targets, None
    if settings.recover_frames < MIN_HANDOFF_FRAMES:
        raise InvalidSetting(f"the hand-off into the next motion happens over the recover window: set Recover to "
                             f"at least {MIN_HANDOFF_FRAMES:g} frames (it is {settings.recover_frames:g})")
    ref, align = hand_off(skeleton, targets.reference, next_motion,
                           settings.recover_steps(targets.reference.fps))
    return MixedTargets(ref, targets.joint_gain, targets.root_gain), align


MIN_HANDOFF_FRAMES = 2.0


def finish(sim: Simulation, settle: bool = True) -> Run:
    """Measure a finished run; a figure not re-acquired first settles past the range (``settle``; a scene
    settles all of its figures and props at once, see ``SceneSimulation.settle``).

    Args:
        sim: a simulation that has run its range.
        settle: let a released figure settle past the range first.

    Returns:
        The run with its result and tracking report.
    """
    if settle:
        sim.settle()
    result = sim.result()
    report = tracking_report(sim.h, sim.ref, result, sim.settings.blend_in, sim.settings.blend_out,
                             floor_heights=sim.floor_heights)
    return Run(sim.h, sim.ref, result, report)


def simulate(skeleton: Skeleton, frames: np.ndarray, fps: float, world_rot: np.ndarray, world_heads: np.ndarray,
             frame_start: float, frame_end: float, settings: SimSettings,
             progress: ProgressCallback | None = None, schedule: StrengthSchedule | None = None,
             impulses: tuple[Impulse, ...] = ()) -> Run:
    """``prepare``, run and ``finish`` in one call.

    Args:
        skeleton, frames, fps, world_rot, world_heads, frame_start, frame_end, settings, schedule,
            impulses: as ``prepare`` takes them.
        progress: called with the fraction done (0..1); returning False cancels.

    Returns:
        The finished, settled and measured run.

    Raises:
        SimulationCancelled: ``progress`` returned False.
        SimulationDiverged: the physics blew up.
    """
    sim = prepare(skeleton, frames, fps, world_rot, world_heads, frame_start, frame_end, settings, schedule, impulses)
    sim.run(progress)
    return finish(sim)


@dataclass
class CharacterInput:
    """One figure of a scene: what ``prepare`` takes for a single one."""

    skeleton: Skeleton
    frames: np.ndarray
    fps: float
    world_rot: np.ndarray
    world_heads: np.ndarray
    settings: SimSettings
    schedule: StrengthSchedule | None = None
    impulses: tuple = ()
    targets: MixedTargets | None = None


def prepare_scene(characters: list[CharacterInput], frame_start: float, frame_end: float, colliders=(),
                  ground: str = "CAPTURE") -> SceneSimulation:
    """Every figure and collider in one world; physics settings come from the first figure.

    Args:
        characters: the figures, at least one, all on one range.
        frame_start: the range's first scene frame.
        frame_end: its last scene frame.
        colliders: ``world.Collider`` objects: static, kinematic or dynamic props.
        ground: ``"CAPTURE"``, ``"ZERO"`` or ``"NONE"`` (see ``humanoid.build_scene``).

    Returns:
        The scene at step 0, its figures sharing one model and data.

    Raises:
        InvalidSetting: no characters, or settings that do not fit.
    """
    if not characters:
        raise InvalidSetting("nothing to simulate: enable Stunt Double on at least one armature")
    first = characters[0].settings
    refs, inputs, chars = [], [], []
    for ch in characters:
        ch.skeleton.check_lengths()
        if ch.targets is None:
            ref = Reference.from_samples(ch.skeleton, ch.frames, ch.fps, ch.world_rot, ch.world_heads,
                                         frame_start, frame_end, dt=first.control_dt)
        else:
            ref = ch.targets.reference
            ch = replace(ch, schedule=_scaled_schedule(ch.schedule, ref.steps, ch.settings, ch.targets))
        height = figure_height(ref.world_heads) + HEAD_TOP
        check_height(height)
        refs.append(ref)
        chars.append(ch)
        inputs.append(CharacterModelInput(ch.skeleton, ref.world_rot, ref.world_heads, ref.joint_quats,
                                          np.concatenate([ref.root_pos, ref.root_quat], axis=1),
                                          ch.settings.body_mass, ch.settings.friction,
                                          dict(ch.settings.part_overrides), ch.settings.limb_collisions, height))
    humanoids, world = build_scene(inputs, colliders, control_dt=first.control_dt, substeps=first.substeps,
                                   ground=ground)
    data = mujoco.MjData(humanoids[0].model)
    # The build measured the joints from their zero already: the same product, not taken twice.
    sims = [Simulation(h, ref.with_joint_zero(h.joint_zero, h.zeroed_joint_quats), ch.settings, ch.schedule,
                       tuple(ch.impulses), data=data)
            for h, ref, ch in zip(humanoids, refs, chars)]
    movers = Movers(world, humanoids[0].model, frame_start, characters[0].fps, first.control_dt, refs[0].steps,
                    extra=sims[0].settle_limit)
    return SceneSimulation(sims, world, movers)
