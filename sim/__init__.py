"""Stunt Double's physics core: pure numpy + MuJoCo, no Blender."""
from .errors import (InvalidRange, InvalidReference, InvalidSetting, InvalidSkeleton, SimulationCancelled,
                     SimulationDiverged, StuntDoubleError)
from .settings import SimSettings
from .skeleton import Skeleton

__all__ = [
    "InvalidRange", "InvalidReference", "InvalidSetting", "InvalidSkeleton", "SimSettings",
    "SimulationCancelled", "SimulationDiverged", "Skeleton", "StuntDoubleError",
]
