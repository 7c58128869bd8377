"""When the world wins: releasing the root virtual actuator, and taking hold again.

The root force is an invisible hand. It is right while the figure follows the capture, and wrong once
the world has taken over: after a hard hit, when the feet have lost the ground the capture stands on, or
when the figure is pushed too far off its path to come back. Then it fades out within a few
hundredths of a second and the body is left to physics. It takes hold again, ramped over the root's
settling time, only once the figure stands supported, near upright and near the capture's path
(Zordan et al. 2005; the pin weights of PuppetMaster and Ragdoll Dynamics).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

RELEASE_TIME = 0.03       # s: time constant of the fade when the world wins
REACQUIRE_TIME = 0.05     # s: the figure must stand re-acquired this long before the root takes hold
MIN_RELEASE = 0.15        # s: a release lasts at least this long, so a shove plays out ...
MAX_SEVERITY = 3.0        # ... and up to this many times longer for a blow this many times its threshold
REACQUIRE_TILT = math.radians(25.0)
REACQUIRE_HEIGHT = 0.12   # m: root height off the capture's (plus the ground it now stands on)
REACQUIRE_FACTOR = 2.0    # the distance that re-acquires is this times the release distance
REACQUIRE_DRIFT = 1.2     # m/s: the root's speed off the capture's, below which a push has played out
HOLD_EPSILON = 1e-4


@dataclass(frozen=True)
class ReleaseThresholds:
    """When the root lets go (mode AUTO): the user's settings in SI units."""

    mode: str = "AUTO"
    impact_force: float = 350.0     # N: a blow on the body harder than this
    distance: float = 0.3           # m: the root this far off where the actuator pulls it
    tilt: float = math.radians(35)  # rad: the root turned this far off its target
    # Where the animator keyed them: (impact_force, distance, tilt) per control step, in the same units.
    keyed: tuple[tuple[float, float, float], ...] | None = None

    @property
    def automatic(self) -> bool:
        """The root lets go by itself (mode AUTO)."""
        return self.mode == "AUTO"

    def at(self, k: int) -> tuple[float, float, float]:
        """(impact force N, distance m, tilt rad) at control step ``k`` (the last step's past the range).

        Args:
            k: the control step, 0-based; steps past the keyed ones read the last row.

        Returns:
            ``(impact_force, distance, tilt)``: the keyed row, or the constant thresholds when none are keyed.
        """
        if self.keyed is None:
            return self.impact_force, self.distance, self.tilt
        return self.keyed[min(k, len(self.keyed) - 1)]


@dataclass
class RootRelease:
    """The root actuator's engagement, 0 (released) to 1 (holding), stepped once per control step."""

    thresholds: ReleaseThresholds
    dt: float
    settle_time: float              # s: the ramp back to full hold
    hold: float = 1.0
    released: bool = False
    events: list = field(default_factory=list)   # (step, "release"/"engage", reason)
    _good_steps: int = 0
    _released_until: int = 0

    def release(self, k: int, reason: str, severity: float = 1.0) -> None:
        """The world won at step ``k``: fade the hand out.

        Args:
            k: the control step.
            reason: what happened, in the user's words.
            severity: how far past its threshold the blow was; a harder blow keeps the hand off longer
                (MIN_RELEASE times up to MAX_SEVERITY), so the body shows what it received.
        """
        self._good_steps = 0
        hold_off = k + int(round(MIN_RELEASE * min(max(severity, 1.0), MAX_SEVERITY) / self.dt))
        if not self.released:
            self.released = True
            self._released_until = hold_off
            self.events.append((k, "release", reason))
        else:
            self._released_until = max(self._released_until, hold_off)

    def observe(self, k: int, steps: int, supported: bool, upright: bool, near: bool) -> None:
        """A released figure seen over ``steps`` control steps: re-acquired once it stays good long enough.

        Args:
            k: the current control step.
            steps: control steps since the last observation (they count towards ``REACQUIRE_TIME``).
            supported: the figure stands on something.
            upright: its root is within ``REACQUIRE_TILT`` of upright.
            near: its root is near the capture's path.
        """
        if not self.released:
            return
        if supported and upright and near:
            self._good_steps += steps
            if k < self._released_until:
                return
            if self._good_steps * self.dt >= REACQUIRE_TIME:
                self.released = False
                self._good_steps = 0
                self.events.append((k, "engage", "supported, upright and on the capture's path"))
        else:
            self._good_steps = 0

    def step(self) -> float:
        """Advance the engagement by one control step; returns it.

        Returns:
            ``hold`` after the step: decaying towards 0 while released, ramping back to 1 over
            ``settle_time`` once re-acquired.
        """
        if self.released:
            if self.hold > 0.0:
                h = self.hold * math.exp(-self.dt / RELEASE_TIME)
                self.hold = h if h > HOLD_EPSILON else 0.0
        elif self.hold < 1.0:
            h = self.hold + self.dt / max(self.settle_time, self.dt)
            self.hold = h if h < 1.0 else 1.0
        return self.hold

    @property
    def release_count(self) -> int:
        """How many times the root has let go."""
        return sum(1 for _, what, _ in self.events if what == "release")
