"""What changes during a run: animated strengths and impulse events."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .body_parts import GROUPS
from .errors import InvalidSetting


def control_frames(frame_start: float, frame_end: float, fps: float, control_rate: float = 100.0) -> np.ndarray:
    """Scene frames (fractional) of every control step of a range, where animated settings are read.

    Args:
        frame_start: the range's first scene frame.
        frame_end: its last scene frame.
        fps: scene frames per second.
        control_rate: control steps per second, Hz.

    Returns:
        (K+1,) scene frames of steps 0..K, K as in ``Reference.from_samples``.
    """
    dt = 1.0 / control_rate
    steps = int(np.floor((frame_end - frame_start) / fps / dt + 1e-9))
    return frame_start + np.arange(steps + 1) * dt * fps


@dataclass(frozen=True)
class StrengthSchedule:
    """Strength multipliers at every control step (K+1 values each).

    ``joint`` is the global strength (it also scales the root), ``root`` the
    root actuator's own, ``parts`` one column per body part in GROUPS order;
    ``joints``, if given, one column per ball joint (controller layers' gain
    scales); ``release``, if given, the root release thresholds the animator
    keyed, one row per step: blow (body weights), distance (m), tilt (degrees).
    """

    joint: np.ndarray
    root: np.ndarray
    parts: np.ndarray
    joints: np.ndarray | None = None
    release: np.ndarray | None = None

    @classmethod
    def constant(cls, steps: int, joint: float = 1.0, root: float = 1.0,
                 parts: tuple[float, ...] = (1.0,) * len(GROUPS)) -> StrengthSchedule:
        """The same strengths at every step.

        Args:
            steps: K, the range's control steps.
            joint: the global strength multiplier.
            root: the root actuator's own multiplier.
            parts: one multiplier per body part, in ``GROUPS`` order.

        Returns:
            A schedule of K+1 rows, without per-joint scales or keyed release thresholds.
        """
        return cls(np.full(steps + 1, float(joint)), np.full(steps + 1, float(root)),
                   np.tile(np.asarray(parts, dtype=float), (steps + 1, 1)))

    def check(self, steps: int) -> None:
        """Raise ``InvalidSetting`` unless every array has K+1 rows of the right width, finite and >= 0.

        Args:
            steps: K, the range's control steps.
        """
        shapes = {"joint": (steps + 1,), "root": (steps + 1,), "parts": (steps + 1, len(GROUPS))}
        for name, shape in shapes.items():
            value = getattr(self, name)
            if np.shape(value) != shape:
                raise InvalidSetting(f"strength schedule '{name}' has shape {np.shape(value)}, expected {shape}")
            if not np.all(np.isfinite(value)) or np.any(np.asarray(value) < 0):
                raise InvalidSetting(f"strength schedule '{name}' must be finite and >= 0")
        if self.joints is not None:
            if np.ndim(self.joints) != 2 or len(self.joints) != steps + 1:
                raise InvalidSetting(f"strength schedule 'joints' has shape {np.shape(self.joints)}, "
                                     f"expected ({steps + 1}, joints)")
            if not np.all(np.isfinite(self.joints)) or np.any(np.asarray(self.joints) < 0):
                raise InvalidSetting("strength schedule 'joints' must be finite and >= 0")
        if self.release is not None:
            if np.shape(self.release) != (steps + 1, 3):
                raise InvalidSetting(f"release thresholds have shape {np.shape(self.release)}, "
                                     f"expected ({steps + 1}, 3): blow, distance and tilt per step")
            if not np.all(np.isfinite(self.release)) or np.any(np.asarray(self.release) < 0):
                raise InvalidSetting("release thresholds (blow, distance, tilt) must be finite and >= 0")

    def scaled(self, joints: np.ndarray | None = None, root: np.ndarray | None = None) -> StrengthSchedule:
        """The same schedule with per-joint (K+1, joints) and root (K+1,) multipliers folded in.

        Args:
            joints: (K+1, n-1) per-ball-joint multipliers, times any already there; None keeps them.
            root: (K+1,) root multipliers, times ``root``; None keeps it.

        Returns:
            A new schedule.
        """
        if joints is not None:
            joints = np.asarray(joints, dtype=float) if self.joints is None else self.joints * joints
        else:
            joints = self.joints
        return StrengthSchedule(self.joint, self.root if root is None else self.root * np.asarray(root, dtype=float),
                                self.parts, joints, self.release)


@dataclass(frozen=True)
class Impulse:
    """A hit: ``impulse`` N*s (world vector) on ``bone`` at scene ``frame``."""

    frame: float
    bone: str
    impulse: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))
