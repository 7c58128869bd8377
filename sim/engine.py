"""The installed MuJoCo: its feature checks and its warnings, in one place.

Supported: mujoco-core 4.0.1 and 4.1.x (4.0.0 is not).
"""
from __future__ import annotations

import logging

import mujoco

# 4.1 dropped the geom ``solmix`` weight that mixed two geoms' solref/solimp; 4.0.1 still has it.
# Without it, two geoms of equal priority average their softness, and a higher ``priority`` takes
# softness and friction outright (see world.add_colliders and world.pair_props_with_floor).
GEOM_SOLMIX = hasattr(mujoco.MjsGeom, "solmix")

# MuJoCo's warnings (mju_warning: unstable simulation, buffer overflows, ...) go to this logger instead
# of stdout and a MUJOCO_LOG.TXT in the working folder, once the add-on routes them (register()).
log = logging.getLogger(__package__)


def _warning(message: str) -> None:
    log.warning("MuJoCo: %s", message)


def route_warnings():
    """Send MuJoCo's warnings to ``log``; returns the handler it replaced (for ``restore_warnings``).

    Returns:
        MuJoCo's previous warning handler.
    """
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(_warning)
    return previous


def restore_warnings(previous) -> None:
    """Undo ``route_warnings`` unless someone else has taken MuJoCo's warnings since.

    Args:
        previous: the handler ``route_warnings`` returned.
    """
    if mujoco.get_mju_user_warning() is _warning:
        mujoco.set_mju_user_warning(previous)
