"""Domain errors. Each message says what was wrong and what would be valid."""
from __future__ import annotations

from collections.abc import Iterable


class StuntDoubleError(Exception):
    """Base of every error the simulation core raises on purpose."""


class InvalidSkeleton(StuntDoubleError):
    """The armature cannot become a humanoid (scale, bone lengths, no root)."""


class InvalidReference(StuntDoubleError):
    """The captured motion cannot be tracked (empty, non-finite, wrong shape)."""


class InvalidRange(StuntDoubleError):
    """The frame range is empty or outside the animation."""


class InvalidSetting(StuntDoubleError):
    """A setting has a value outside its valid set or range."""

    @classmethod
    def choice(cls, name: str, value: object, valid: Iterable[str]) -> InvalidSetting:
        """The error for a value outside a set of choices.

        Args:
            name: what the setting is called in the message.
            value: the rejected value.
            valid: the accepted values, listed in the message.

        Returns:
            The error, to raise.
        """
        names = ", ".join(repr(v) for v in valid)
        return cls(f"{name}={value!r} is not valid; choose one of {names}")

    @classmethod
    def bounds(cls, name: str, value: float, low: float, high: float) -> InvalidSetting:
        """The error for a number outside its range.

        Args:
            name: what the setting is called in the message.
            value: the rejected value.
            low: the lowest valid value (inclusive).
            high: the highest valid value (inclusive).

        Returns:
            The error, to raise.
        """
        return cls(f"{name}={value!r} is out of range; it must lie in [{low}, {high}]")


class SimulationDiverged(StuntDoubleError):
    """The physics blew up (NaN or runaway velocity) at a known frame."""

    ADVICE = {
        "MANUAL": "Lower the joint or root stiffness, raise the damping, or shorten the range",
        "ADAPTIVE": "Lengthen the settling time, lower the joint or root strength, or shorten the range",
    }

    def __init__(self, frame: float, reason: str, gain_mode: str = "MANUAL") -> None:
        self.frame = frame
        self.reason = reason
        advice = self.ADVICE.get(gain_mode, self.ADVICE["MANUAL"])
        super().__init__(f"simulation diverged at frame {frame:g} ({reason}); nothing was baked. {advice}")


class SimulationCancelled(StuntDoubleError):
    """The user cancelled a running simulation."""
