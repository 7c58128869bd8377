"""Segment tables for a 70 kg, 1.75 m adult, scaled to the figure.

Mass fractions follow de Leva (1996, adjusting Zatsiorsky-Seluyanov), male
values: head+neck 6.94 %, trunk 43.46 % (upper 15.96, middle 16.33, lower
11.17), upper arm 2.71, forearm 1.62, hand 0.61, thigh 14.16, shank 4.33,
foot 1.37. Torque limits are adult peak joint strength (Anderson et al. 2007
for the legs, Winter's tables elsewhere) with about 1.5x headroom for
dynamic peaks, since a capture is always a little harder to follow than
its performer found it;
ranges are the cone half-angle a ball joint may rotate from the rest pose.
"""
from __future__ import annotations

from dataclasses import dataclass

REFERENCE_MASS = 70.0
REFERENCE_HEIGHT = 1.75


@dataclass(frozen=True)
class SegmentSpec:
    """One segment kind's share of the body, its capsule size, strength and range, for the reference figure.

    Attributes:
        mass_pool: the ``MASS_POOLS`` key whose mass fraction the bones of this kind share.
        radius: capsule radius for a 1.75 m figure, m.
        torque_limit: joint torque limit for a 70 kg figure, N*m.
        range_deg: ball-joint cone half-angle from the rest pose, degrees.
    """

    mass_pool: str        # bones of one pool share its mass fraction
    radius: float         # capsule radius for a 1.75 m figure, metres
    torque_limit: float   # N*m for a 70 kg figure
    range_deg: float      # ball-joint cone half-angle


# Mass pools in percent of body mass, per side where the segment is paired.
MASS_POOLS: dict[str, float] = {
    "pelvis": 11.17, "trunk": 30.29, "clavicle": 1.0,
    "neck": 1.5, "head": 5.44,
    "upper_arm": 2.71, "forearm": 1.62, "hand": 0.37, "finger": 0.24,
    "thigh": 14.16, "shin": 4.33, "foot": 1.10, "toe": 0.27,
    "other": 0.3,
}
PAIRED = {"clavicle", "upper_arm", "forearm", "hand", "finger", "thigh", "shin", "foot", "toe"}

# Where a pool's mass goes when the rig has no bone of that kind.
FALLBACK_POOL = {
    "neck": "head", "head": "neck", "clavicle": "trunk", "finger": "hand", "hand": "forearm",
    "toe": "foot", "foot": "shin", "trunk": "pelvis",
}

SEGMENTS: dict[str, SegmentSpec] = {
    "pelvis":    SegmentSpec("pelvis",    0.085, 600.0, 60.0),
    "spine":     SegmentSpec("trunk",     0.085, 600.0, 60.0),
    "chest":     SegmentSpec("trunk",     0.100, 600.0, 60.0),
    "neck":      SegmentSpec("neck",      0.050, 80.0,  70.0),
    "head":      SegmentSpec("head",      0.095, 60.0,  70.0),
    "clavicle":  SegmentSpec("clavicle",  0.040, 150.0, 45.0),
    "upper_arm": SegmentSpec("upper_arm", 0.045, 150.0, 150.0),
    "forearm":   SegmentSpec("forearm",   0.035, 100.0, 150.0),
    "hand":      SegmentSpec("hand",      0.030, 60.0,  90.0),
    "finger":    SegmentSpec("finger",    0.012, 20.0,  100.0),
    "thigh":     SegmentSpec("thigh",     0.070, 600.0, 130.0),
    "shin":      SegmentSpec("shin",      0.050, 450.0, 160.0),
    "foot":      SegmentSpec("foot",      0.045, 300.0, 70.0),
    "toe":       SegmentSpec("toe",       0.025, 80.0,  70.0),
    "other":     SegmentSpec("other",     0.020, 30.0,  120.0),
}

FOOT_WIDTH = 0.095     # metres at 1.75 m
BALL_HEIGHT = 0.035    # ball-of-foot joint above the sole
HEAD_TOP = 0.18       # head joint (skull base) to crown
HEEL_BACK = 0.06       # heel extends this far behind the ankle

# The root virtual actuator's ceiling: enough to carry the figure and its capture's accelerations,
# little enough that a wall or a car wins (in multiples of body weight; torque for 70 kg).
ROOT_FORCE_G = 4.0
ROOT_TORQUE = 600.0
