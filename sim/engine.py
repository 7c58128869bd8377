"""What the installed MuJoCo can do: its feature checks in one place.

Supported: mujoco-core 4.0.1 and 4.1.x (4.0.0 is not).
"""
from __future__ import annotations

import mujoco

# 4.1 dropped the geom ``solmix`` weight that mixed two geoms' solref/solimp; 4.0.1 still has it.
# Without it, two geoms of equal priority average their softness, and a higher ``priority`` takes
# softness and friction outright (see world.add_colliders and world.pair_props_with_floor).
GEOM_SOLMIX = hasattr(mujoco.MjsGeom, "solmix")
