"""User-facing simulation settings, validated once at the boundary."""
from __future__ import annotations

from dataclasses import dataclass, fields

from .errors import InvalidSetting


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
    use_root_actuator: bool = True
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
        "blend_in": (0.0, 10000.0), "blend_out": (0.0, 10000.0),
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name in self._BOUNDS:
                value = getattr(self, f.name)
                low, high = self._BOUNDS[f.name]
                if not (low <= value <= high):  # also rejects NaN
                    raise InvalidSetting.bounds(f.name, value, low, high)

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_rate
