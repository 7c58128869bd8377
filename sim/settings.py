"""User-facing simulation settings, validated once at the boundary."""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .errors import InvalidSetting


def _float32_bound(value, low, high) -> bool:
    """Blender stores float settings in float32: 0.02 arrives as 0.0199999995. That is the bound itself."""
    v = np.float32(value)
    return bool(np.isfinite(v) and (v == np.float32(low) or v == np.float32(high)))


@dataclass(frozen=True)
class SimSettings:
    """Gains are given as a natural frequency (Hz) and a damping ratio.

    kp = I * (2*pi*f)^2 and kv = 2 * zeta * I * (2*pi*f), with I the segment's
    effective inertia, so one setting behaves alike on a finger and a thigh.
    """

    body_mass: float = 70.0
    joint_stiffness: float = 10.0     # Hz
    joint_damping: float = 1.0        # ratio, 1 = critical
    root_stiffness: float = 5.0       # Hz
    root_damping: float = 1.0
    gain_mode: str = "ADAPTIVE"       # or "MANUAL": the stiffness/damping above
    settling_time: float = 0.1        # s, ADAPTIVE joints: 2 % settling of the reference model
    root_settling_time: float = 0.2   # s, ADAPTIVE root
    part_strength: tuple = (1.0,) * 6           # spine, head, arm_l, arm_r, leg_l, leg_r
    part_settling_time: tuple = (0.0,) * 6      # 0 = the global settling time
    root_strength: float = 1.0
    recover_frames: float = 10.0      # frames before the end where the figure returns to the capture
    end_target: str = "CAPTURE"       # or "NEXT_MOTION": the recover window keeps the root where it is on the ground
    part_overrides: tuple = ()        # ((bone, group), ...): the user's body-part assignments
    impact_scale: float = 1.0         # multiplies the impulses this figure receives
    limb_collisions: str = "NONE"     # opt-in self-collision: "LEGS" (shins and feet) or "LIMBS" (+ forearms, hands)
    use_root_actuator: bool = True
    root_release: str = "AUTO"        # AUTO: the root lets go when the world wins; KEYED / NEVER: only Root Strength
    release_force: float = 0.5        # body weights: a blow harder than this releases the root
    release_distance: float = 0.3     # m: pushed this far off the root's target releases it
    release_tilt: float = 35.0        # deg: tipped this far off the root's target releases it
    settle_time: float = 3.0          # s: a released figure (and moving props) simulate on past the range to rest
    joint_strength: float = 1.0       # 0 = limp ragdoll; also scales the root actuator
    feedforward: bool = True          # inverse dynamics of the capture on the joints
    friction: float = 1.0
    control_rate: float = 100.0       # Hz
    substeps: int = 4
    blend_in: float = 5.0             # frames
    blend_out: float = 5.0

    _BOUNDS = {
        "body_mass": (1.0, 1000.0), "joint_stiffness": (0.0, 40.0), "joint_damping": (0.0, 10.0),
        "root_stiffness": (0.0, 40.0), "root_damping": (0.0, 10.0), "joint_strength": (0.0, 10.0),
        "friction": (0.0, 5.0), "control_rate": (10.0, 1000.0), "substeps": (1, 50),
        "blend_in": (0.0, 10000.0), "blend_out": (0.0, 10000.0), "settling_time": (0.02, 5.0),
        "root_settling_time": (0.02, 5.0), "root_strength": (0.0, 10.0), "recover_frames": (0.0, 10000.0),
        "impact_scale": (0.0, 100.0),
        "release_force": (0.0, 100.0), "release_distance": (0.01, 100.0), "release_tilt": (1.0, 180.0),
        "settle_time": (0.0, 60.0),
    }
    @classmethod
    def bounds(cls, name: str) -> tuple[float, float]:
        """(lowest, highest) value a numeric setting accepts.

        Args:
            name: the setting's field name, e.g. ``"release_force"``.

        Returns:
            The inclusive range its validation enforces.
        """
        return cls._BOUNDS[name]

    GAIN_MODES = ("ADAPTIVE", "MANUAL")
    END_TARGETS = ("CAPTURE", "NEXT_MOTION")
    ROOT_RELEASES = ("AUTO", "KEYED", "NEVER")

    def __post_init__(self) -> None:
        if self.limb_collisions not in ("NONE", "LEGS", "LIMBS"):
            raise InvalidSetting.choice("limb_collisions", self.limb_collisions, ("NONE", "LEGS", "LIMBS"))
        if self.end_target not in self.END_TARGETS:
            raise InvalidSetting.choice("end_target", self.end_target, self.END_TARGETS)
        if self.root_release not in self.ROOT_RELEASES:
            raise InvalidSetting.choice("root_release", self.root_release, self.ROOT_RELEASES)
        if self.gain_mode not in self.GAIN_MODES:
            raise InvalidSetting.choice("gain_mode", self.gain_mode, self.GAIN_MODES)
        for name in ("part_strength", "part_settling_time"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 6 or not all(0.0 <= v <= 10.0 for v in value):
                raise InvalidSetting(f"{name} needs 6 values in [0, 10] (spine, head, arm_l, arm_r, leg_l, leg_r), "
                                     f"got {value}")
            object.__setattr__(self, name, value)
        for f in fields(self):
            if f.name in self._BOUNDS:
                value = getattr(self, f.name)
                low, high = self._BOUNDS[f.name]
                if not (low <= value <= high) and not _float32_bound(value, low, high):  # also rejects NaN
                    raise InvalidSetting.bounds(f.name, value, low, high)

    @property
    def control_dt(self) -> float:
        """The control step, s."""
        return 1.0 / self.control_rate

    def recover_steps(self, fps: float) -> int:
        """Control steps of the recover window at a scene rate of ``fps``.

        Args:
            fps: scene frames per second.

        Returns:
            ``recover_frames`` in control steps, rounded.
        """
        return int(round(self.recover_frames * (1.0 / (fps * self.control_dt))))
