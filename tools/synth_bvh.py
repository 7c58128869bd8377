#!/usr/bin/env python3
"""Procedural humanoid motion-capture clips, written as BVH (pure numpy, no bpy).

Used as the built-in demo clip (users won't have third-party mocap) and by tests that need clips
with known properties. Conventions follow the real clips: Y up, the character faces +Z, its left
is +X, the rest pose is a T-pose standing on the floor, root position channels are absolute
(they replace the root OFFSET), rotations are in degrees.

Usage::

    python tools/synth_bvh.py --motion walk --duration 4 --fps 30 --naming mixamo --units 1 -o out.bvh

API: ``generate(...) -> Clip``, ``write_bvh(clip, path)``, ``forward_kinematics(clip)``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MOTIONS = ("walk", "run", "idle", "jump")
NAMINGS = ("mixamo", "cmu", "unity", "rigify", "unknown")
ORDERS = ("ZXY", "ZYX", "XYZ", "XZY", "YXZ", "YZX")
GRAVITY = 9.81

# Canonical joint roles in depth-first BVH order; parents always come before children.
ROLES: tuple[str, ...] = (
    "hips", "spine", "chest", "upper_chest", "neck", "head",
    "left_shoulder", "left_upper_arm", "left_lower_arm", "left_hand",
    "right_shoulder", "right_upper_arm", "right_lower_arm", "right_hand",
    "left_upper_leg", "left_lower_leg", "left_foot", "left_toes",
    "right_upper_leg", "right_lower_leg", "right_foot", "right_toes",
)  # fmt: skip
PARENT_ROLE: dict[str, str | None] = {
    "hips": None, "spine": "hips", "chest": "spine", "upper_chest": "chest",
    "neck": "upper_chest", "head": "neck",
    **{f"{s}_shoulder": "upper_chest" for s in ("left", "right")},
    **{f"{s}_upper_arm": f"{s}_shoulder" for s in ("left", "right")},
    **{f"{s}_lower_arm": f"{s}_upper_arm" for s in ("left", "right")},
    **{f"{s}_hand": f"{s}_lower_arm" for s in ("left", "right")},
    **{f"{s}_upper_leg": "hips" for s in ("left", "right")},
    **{f"{s}_lower_leg": f"{s}_upper_leg" for s in ("left", "right")},
    **{f"{s}_foot": f"{s}_lower_leg" for s in ("left", "right")},
    **{f"{s}_toes": f"{s}_foot" for s in ("left", "right")},
}  # fmt: skip
SIDES: dict[str, float] = {"left": 1.0, "right": -1.0}  # sign of X for each side

# Rest offsets as fractions of body height (Drillis-Contini / Winter segment ratios: hip joint
# 0.530 H, knee 0.285 H, ankle 0.039 H, shoulder 0.818 H, foot length ~0.152 H), arms shortened a
# little so arm span ~ 1.04 H. Side-dependent X uses the side sign s.
_TRUNK = {
    "hips": (0.0, 0.550, 0.0),
    "spine": (0.0, 0.045, 0.0),
    "chest": (0.0, 0.070, 0.0),
    "upper_chest": (0.0, 0.070, 0.0),
    "neck": (0.0, 0.090, 0.0),
    "head": (0.0, 0.060, 0.005),
}
_LIMB = {
    "shoulder": (0.020, 0.075, 0.0),
    "upper_arm": (0.090, 0.008, 0.0),
    "lower_arm": (0.172, 0.0, 0.0),
    "hand": (0.150, 0.0, 0.0),
    "upper_leg": (0.050, -0.020, 0.0),
    "lower_leg": (0.0, -0.245, 0.0),
    "foot": (0.0, -0.246, 0.0),
    "toes": (0.0, -0.027, 0.080),  # ankle -> ball of the foot
}
_END = {"head": (0.0, 0.115, 0.0), "hand": (0.090, 0.0, 0.0), "toes": (0.0, -0.012, 0.040)}

_LIMB_NAMES: dict[str, dict[str, str]] = {
    # part -> (template with {Side}/{S}/{s} placeholders)
    "mixamo": {"shoulder": "{Side}Shoulder", "upper_arm": "{Side}Arm", "lower_arm": "{Side}ForeArm",
               "hand": "{Side}Hand", "upper_leg": "{Side}UpLeg", "lower_leg": "{Side}Leg",
               "foot": "{Side}Foot", "toes": "{Side}ToeBase"},
    "unity": {"shoulder": "Shoulder_{S}", "upper_arm": "UpperArm_{S}", "lower_arm": "LowerArm_{S}",
              "hand": "Hand_{S}", "upper_leg": "UpperLeg_{S}", "lower_leg": "LowerLeg_{S}",
              "foot": "Foot_{S}", "toes": "Toes_{S}"},
    "rigify": {"shoulder": "DEF-shoulder.{S}", "upper_arm": "DEF-upper_arm.{S}",
               "lower_arm": "DEF-forearm.{S}", "hand": "DEF-hand.{S}", "upper_leg": "DEF-thigh.{S}",
               "lower_leg": "DEF-shin.{S}", "foot": "DEF-foot.{S}", "toes": "DEF-toe.{S}"},
}  # fmt: skip
_LIMB_NAMES["cmu"] = _LIMB_NAMES["mixamo"]
_TRUNK_NAMES: dict[str, tuple[str, ...]] = {
    "mixamo": ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"),
    "cmu": ("Hips", "LowerBack", "Spine", "Spine1", "Neck", "Head"),
    "unity": ("Hips", "Spine", "Chest", "UpperChest", "Neck", "Head"),
    # Rigify's DEF-spine head sits at the pelvis; spine.005 (upper neck) is folded into the neck.
    "rigify": ("DEF-spine", "DEF-spine.001", "DEF-spine.002", "DEF-spine.003", "DEF-spine.004",
               "DEF-spine.006"),
}  # fmt: skip


def joint_names(naming: str) -> dict[str, str]:
    """Map canonical role -> joint name for a naming convention."""
    if naming not in NAMINGS:
        raise ValueError(f"naming must be one of {NAMINGS}, got {naming!r}")
    if naming == "unknown":
        return {role: f"j{i:02d}" for i, role in enumerate(ROLES)}
    names = dict(zip(ROLES[:6], _TRUNK_NAMES[naming]))
    for role in ROLES[6:]:
        side, part = role.split("_", 1)
        names[role] = _LIMB_NAMES[naming][part].format(Side=side.capitalize(), S=side[0].upper())
    if naming == "mixamo":
        names = {r: f"mixamorig:{n}" for r, n in names.items()}
    return names


def _side_part(role: str) -> tuple[float, str]:
    side, _, part = role.partition("_")
    return (SIDES[side], part) if side in SIDES else (0.0, role)


def _rest_offset(role: str) -> np.ndarray:
    if role in _TRUNK:
        return np.array(_TRUNK[role])
    s, part = _side_part(role)
    x, y, z = _LIMB[part]
    return np.array([s * x, y, z])


def _end_offset(role: str) -> np.ndarray | None:
    s, part = _side_part(role)
    if part not in _END:
        return None
    x, y, z = _END[part]
    return np.array([s * x, y, z])


# --------------------------------------------------------------------------------------------
# Clip and BVH I/O


@dataclass
class Clip:
    """A BVH clip. Lengths are in ``units`` per metre (offsets, position channels); angles in degrees."""

    names: list[str]
    parents: list[int]  # -1 for the root
    offsets: np.ndarray  # (J, 3)
    end_sites: dict[int, np.ndarray]  # joint index -> End Site offset
    channels: list[tuple[str, ...]]  # per joint, e.g. ("Zrotation", "Xrotation", "Yrotation")
    frames: np.ndarray  # (F, sum of channel counts)
    frame_time: float
    roles: dict[str, str] = field(default_factory=dict)  # canonical role -> joint name
    units: float = 1.0
    motion: str = ""

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    def channel_slices(self) -> list[slice]:
        """Column range of each joint's channels in ``frames``."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def _clean(a: np.ndarray) -> np.ndarray:
    # Round to the written precision and turn -0.0 into 0.0 so files never contain "-0.000000".
    return np.round(np.asarray(a, dtype=np.float64), 6) + 0.0


def bvh_text(clip: Clip) -> str:
    """The BVH file contents for ``clip`` (tab-indented, like most exporters)."""
    children: dict[int, list[int]] = {i: [] for i in range(len(clip.names))}
    for i, p in enumerate(clip.parents):
        if p >= 0:
            children[p].append(i)
    offsets = _clean(clip.offsets)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        tab = "\t" * depth
        kind = "ROOT" if clip.parents[j] < 0 else "JOINT"
        lines.append(f"{tab}{kind} {clip.names[j]}")
        lines.append(f"{tab}{{")
        lines.append(f"{tab}\tOFFSET {' '.join(_fmt(v) for v in offsets[j])}")
        lines.append(f"{tab}\tCHANNELS {len(clip.channels[j])} {' '.join(clip.channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        if j in clip.end_sites:
            end = _clean(clip.end_sites[j])
            lines.append(f"{tab}\tEnd Site")
            lines.append(f"{tab}\t{{")
            lines.append(f"{tab}\t\tOFFSET {' '.join(_fmt(v) for v in end)}")
            lines.append(f"{tab}\t}}")
        lines.append(f"{tab}}}")

    emit(clip.parents.index(-1), 0)
    lines.append("MOTION")
    lines.append(f"Frames: {clip.n_frames}")
    lines.append(f"Frame Time: {clip.frame_time:.10g}")
    for row in _clean(clip.frames):
        lines.append(" ".join(_fmt(v) for v in row))
    return "\n".join(lines) + "\n"


def write_bvh(clip: Clip, path: str | Path) -> Path:
    """Write ``clip`` to ``path`` (LF line endings, so output is byte-identical across platforms)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(bvh_text(clip))
    return path


# --------------------------------------------------------------------------------------------
# Rotation helpers, vectorised over a leading frame axis.


def _axis_rot(axis: str, a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def _rx(a: np.ndarray) -> np.ndarray:
    return _axis_rot("X", a)


def _ry(a: np.ndarray) -> np.ndarray:
    return _axis_rot("Y", a)


def _rz(a: np.ndarray) -> np.ndarray:
    return _axis_rot("Z", a)


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """BVH semantics: R = R_order[0](a0) @ R_order[1](a1) @ R_order[2](a2), radians."""
    angles = np.asarray(angles, dtype=np.float64)
    R = _axis_rot(order[0], angles[..., 0])
    for n in (1, 2):
        R = R @ _axis_rot(order[n], angles[..., n])
    return R


def matrix_to_euler(R: np.ndarray, order: str) -> np.ndarray:
    """Inverse of ``euler_to_matrix`` for any Tait-Bryan order; middle angle in [-90, 90] deg."""
    i, j, k = ("XYZ".index(c) for c in order)
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0  # permutation parity
    b = np.arcsin(np.clip(e * R[..., i, k], -1.0, 1.0))
    a = np.arctan2(-e * R[..., j, k], R[..., k, k])
    c = np.arctan2(-e * R[..., i, j], R[..., i, i])
    return np.stack([a, b, c], axis=-1)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Log map (rotation vector); fine for the < 90 degree rotations it is used on."""
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.linalg.norm(w, axis=-1) / 2.0
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    ang = np.arctan2(s, c)
    scale = np.where(s > 1e-12, ang / np.maximum(2.0 * s, 1e-300), 0.5)
    return w * scale[..., None]


def _from_rotvec(v: np.ndarray) -> np.ndarray:
    ang = np.linalg.norm(v, axis=-1)
    k = v / np.maximum(ang, 1e-300)[..., None]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    s, c = np.sin(ang)[..., None, None], np.cos(ang)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _T(R: np.ndarray) -> np.ndarray:
    return np.swapaxes(R, -1, -2)


def _apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", R, v)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# --------------------------------------------------------------------------------------------
# Smooth 1-D building blocks (all have zero slope at their ends, so joins are C1).


def _s5(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk ease 0 -> 1 on u in [0, 1], clamped outside."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _s3(u: np.ndarray) -> np.ndarray:
    """Smoothstep 0 -> 1 (gentler peak velocity than ``_s5``), clamped outside [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _arch(u: np.ndarray, peak: float) -> np.ndarray:
    """0 -> 1 -> 0 with a smoothstep up to ``peak`` and down after it: quick lift-off and set-down."""
    return np.where(u < peak, _s3(u / peak), 1.0 - _s3((u - peak) / (1.0 - peak)))


def _bump(u: np.ndarray, peak: float = 0.5) -> np.ndarray:
    """u^2 (1-u)^n bump on [0, 1], maximum 1 at ``peak``, zero value and slope at both ends."""
    n = 2.0 * (1.0 - peak) / peak
    u = np.clip(u, 0.0, 1.0)
    return (u**2 * (1.0 - u) ** n) / (peak**2 * (1.0 - peak) ** n)


def _hermite(t: np.ndarray, keys: list[tuple[float, float, float]]) -> np.ndarray:
    """Piecewise cubic Hermite through (time, value, slope) keys; constant outside them."""
    kt = np.array([k[0] for k in keys])
    kv = np.array([k[1] for k in keys])
    km = np.array([k[2] for k in keys])
    out = np.where(t < kt[0], kv[0], kv[-1]).astype(np.float64)
    for n in range(len(keys) - 1):
        t0, t1 = kt[n], kt[n + 1]
        sel = (t >= t0) & (t < t1) if n < len(keys) - 2 else (t >= t0) & (t <= t1)
        if not np.any(sel) or t1 <= t0:
            continue
        h = t1 - t0
        s = (t[sel] - t0) / h
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        out[sel] = h00 * kv[n] + h10 * h * km[n] + h01 * kv[n + 1] + h11 * h * km[n + 1]
    return out


def _ease_deg(t: np.ndarray, keys: list[tuple[float, float]]) -> np.ndarray:
    """Ease between (time, degrees) keys with zero slope at each key; returns radians."""
    return _hermite(t, [(k, math.radians(v), 0.0) for k, v in keys])


def _loop_freq(f0: float, duration: float) -> float:
    """Nearest frequency with a whole number of cycles in the clip, so it loops seamlessly."""
    return max(1, round(f0 * duration)) / duration


# --------------------------------------------------------------------------------------------
# Motion planning: each planner fills a _Plan; _solve turns it into joint rotations.


@dataclass
class _Plan:
    root_pos: np.ndarray  # (F, 3) metres; y is only an upper bound, legs may lower it
    root_rot: np.ndarray  # (F, 3, 3)
    head_world: np.ndarray  # (F, 3, 3) desired head orientation (gaze stabilisation)
    local: dict[str, np.ndarray]  # role -> (F, 3, 3) for trunk/arm roles
    ball: dict[str, np.ndarray]  # side -> (F, 3) target of the toe (ball-of-foot) joint
    foot_pitch: dict[str, np.ndarray]  # side -> (F,) rad, + = heel up (rotation about X)
    toe_pitch: dict[str, np.ndarray]  # side -> (F,) rad, world pitch of the toe segment
    foot_yaw: dict[str, float]  # side -> toe-out angle, rad


@dataclass(frozen=True)
class _Body:
    height: float

    def off(self, role: str) -> np.ndarray:
        return _rest_offset(role) * self.height

    @property
    def thigh(self) -> float:
        return float(np.linalg.norm(self.off("left_lower_leg")))

    @property
    def shin(self) -> float:
        return float(np.linalg.norm(self.off("left_foot")))

    @property
    def ball_h(self) -> float:
        """Height of the ball joint above the floor when the foot is flat."""
        return -float(_END["toes"][1]) * self.height

    @property
    def stand_y(self) -> float:
        return float(self.off("hips")[1])


def _spine_split(n: int, yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> dict[str, np.ndarray]:
    """Distribute a trunk rotation evenly over the three spine joints."""
    R = _ry(yaw / n) @ _rx(pitch / n) @ _rz(roll / n)
    return {r: R for r in ("spine", "chest", "upper_chest")}


def _arm_locals(side: str, flex: np.ndarray, abduct: np.ndarray, elbow: np.ndarray,
                shrug: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
    """Arm rotations from the T-pose: lower the arm, then swing it forward (flex > 0)."""
    s = SIDES[side]
    down = _rz(-s * (np.pi / 2 - abduct))
    return {
        f"{side}_shoulder": _rz(s * shrug),
        f"{side}_upper_arm": _rx(-flex) @ down,  # applied in the clavicle frame: sagittal swing
        f"{side}_lower_arm": _ry(-s * elbow),  # hinge: bends the forearm towards +Z
        f"{side}_hand": _rz(-s * np.radians(8.0)) @ _ry(-s * np.radians(5.0)),
    }


@dataclass(frozen=True)
class _Gait:
    speed: float  # m/s for a 1.75 m body (scaled by sqrt of height: equal Froude number)
    cadence: float  # steps per second
    duty: float  # stance fraction of the cycle
    heel_off: float  # phase where the heel starts to rise (foot flat before it)
    mid: float  # phase where the hip passes over the ankle (mid-stance)
    travel: tuple[float, float]  # part of the swing in which the foot moves forward
    heel_pitch: float  # deg at toe-off
    lift: float  # peak ball lift in swing, fraction of height
    lift_peak: float  # where in swing the lift peaks
    dorsi: float  # deg of toe-up in mid swing, for clearance
    drop: float  # mean pelvis drop below standing, fraction of height
    bob: float  # vertical pelvis amplitude, fraction of height
    bob_low_at_midstance: bool  # running: lowest at mid-stance; walking: highest
    sway: float  # lateral pelvis amplitude, fraction of height
    width: float  # half step width, fraction of height
    pelvis_yaw: float
    pelvis_roll: float
    pelvis_tilt: float
    trunk_lean: float
    counter: float  # thorax counter-rotation vs pelvis yaw
    arm_swing: float
    arm_bias: float
    elbow: float
    elbow_swing: float


_WALK = _Gait(
    speed=1.3, cadence=1.85, duty=0.62, heel_off=0.38, mid=0.24, travel=(0.06, 0.90),
    heel_pitch=55.0, lift=0.06, lift_peak=0.3, dorsi=8.0, drop=0.022, bob=0.012,
    bob_low_at_midstance=False, sway=0.012, width=0.048, pelvis_yaw=5.0, pelvis_roll=3.0,
    pelvis_tilt=3.0, trunk_lean=3.0, counter=0.6, arm_swing=18.0, arm_bias=4.0, elbow=14.0,
    elbow_swing=10.0,
)  # fmt: skip
_RUN = _Gait(
    speed=3.0, cadence=2.9, duty=0.30, heel_off=0.12, mid=0.08, travel=(0.04, 0.93),
    heel_pitch=55.0, lift=0.11, lift_peak=0.35, dorsi=10.0, drop=0.03, bob=0.02,
    bob_low_at_midstance=True, sway=0.004, width=0.035, pelvis_yaw=7.0, pelvis_roll=4.0,
    pelvis_tilt=6.0, trunk_lean=8.0, counter=0.8, arm_swing=32.0, arm_bias=12.0, elbow=80.0,
    elbow_swing=15.0,
)  # fmt: skip


def _plan_gait(g: _Gait, t: np.ndarray, duration: float, body: _Body, rng: np.random.Generator) -> _Plan:
    H = body.height
    speed = g.speed * math.sqrt(H / 1.75)
    period = 2.0 / g.cadence
    period = duration / max(1, round(duration / period))  # whole cycles -> loopable pose
    jit = lambda: 1.0 + 0.05 * rng.uniform(-1.0, 1.0)  # noqa: E731  tiny seeded variation
    phase = t / period
    pL = phase % 1.0
    mid = g.mid

    # Pelvis: bob twice per cycle, sway to the stance side, yaw with the swinging leg, list.
    bob_phase = np.cos(4 * np.pi * (pL - mid))
    bob = g.bob * H * jit() * (-bob_phase if g.bob_low_at_midstance else bob_phase)
    root = np.stack([
        g.sway * H * jit() * np.cos(2 * np.pi * (pL - mid)),
        body.stand_y - g.drop * H + bob,
        speed * t - 0.004 * H * np.sin(4 * np.pi * (pL - mid)),  # small speed fluctuation
    ], -1)  # fmt: skip
    yaw = -np.radians(g.pelvis_yaw * jit()) * np.cos(2 * np.pi * pL)
    roll = np.radians(g.pelvis_roll * jit()) * np.cos(2 * np.pi * (pL - mid))
    tilt = np.radians(g.pelvis_tilt) + np.radians(1.0) * np.cos(4 * np.pi * (pL - mid))
    root_rot = _ry(yaw) @ _rx(tilt) @ _rz(roll)

    local = _spine_split(3, -(1.0 + g.counter) * yaw, np.radians(g.trunk_lean) - tilt, -roll)
    head_world = _rx(np.radians(2.0 * jit()) + np.radians(1.0) * np.cos(4 * np.pi * (pL - mid)))
    swing = np.radians(g.arm_swing * jit())
    for side, off in (("left", 0.5), ("right", 0.0)):  # arm opposes the same-side leg
        c = np.cos(2 * np.pi * (pL - off))
        local.update(_arm_locals(
            side, np.radians(g.arm_bias) + swing * c, np.radians(7.0),
            np.radians(g.elbow) + np.radians(g.elbow_swing) * 0.5 * (1.0 + c),
            np.radians(1.5) * np.cos(4 * np.pi * pL)))  # fmt: skip

    ball, fpitch, tpitch, fyaw = {}, {}, {}, {}
    toe_out = np.radians(5.0)
    for side, off in (("left", 0.0), ("right", 0.5)):
        s = SIDES[side]
        fyaw[side] = s * toe_out
        ball_fwd = _apply(_ry(np.array(s * toe_out)), body.off(f"{side}_toes"))
        cyc = np.floor(phase - off)
        p = phase - off - cyc
        # Plant so the hip is over the ankle at mid-stance.
        plant = lambda k: speed * period * (k + off + mid) + ball_fwd[2]  # noqa: E731
        z0, z1 = plant(cyc), plant(cyc + 1)
        u = (p - g.duty) / (1.0 - g.duty)  # swing progress (negative in stance)
        in_swing = p >= g.duty
        # The ball travels forward only in the middle of the swing, so it leaves and meets the
        # floor vertically: no skimming or sliding while it is within millimetres of the ground.
        bz = np.where(in_swing, z0 + (z1 - z0) * _s3((u - g.travel[0]) / (g.travel[1] - g.travel[0])), z0)
        by = body.ball_h + np.where(in_swing, g.lift * H * _arch(u, g.lift_peak), 0.0)
        ball[side] = np.stack([np.full_like(t, s * g.width * H), by, bz], -1)
        heel = np.radians(g.heel_pitch)
        stance_pitch = heel * _s5((p - g.heel_off) / (g.duty - g.heel_off))
        # Heel stays up in early swing (the foot is still behind the hip), then levels out.
        swing_pitch = heel * (1.0 - _s5((u - 0.1) / 0.5)) - np.radians(g.dorsi) * np.sin(np.pi * u) ** 2
        fpitch[side] = np.where(in_swing, swing_pitch, stance_pitch)
        # Toe stays flat on the floor while the heel rises, then follows the foot in swing.
        tpitch[side] = np.where(in_swing, fpitch[side] * _s5(u / 0.5), 0.0)
    return _Plan(root, root_rot, head_world, local, ball, fpitch, tpitch, fyaw)


def _idle_channels(t: np.ndarray, duration: float, body: _Body, rng: np.random.Generator,
                   scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Postural sway and breathing: (root xyz offset, root rot, breath 0..1, head yaw)."""
    H = body.height
    fb = _loop_freq(0.25, duration)  # ~15 breaths/min
    fs = _loop_freq(0.15, duration)
    ph = rng.uniform(0.0, 2 * np.pi, 4)
    breath = 0.5 * (1.0 - np.cos(2 * np.pi * fb * t + ph[0]))
    sway = np.sin(2 * np.pi * fs * t + ph[1])
    off = np.stack([
        0.007 * H * scale * sway,
        0.0015 * H * scale * breath,
        0.003 * H * scale * np.sin(2 * np.pi * 2 * fs * t + ph[2]),
    ], -1)  # fmt: skip
    turn = np.sin(2 * np.pi * fs * t + ph[3])
    rot = _rz(np.radians(1.2 * scale) * sway) @ _ry(np.radians(1.5 * scale) * turn)
    head_yaw = np.radians(4.0 * scale) * np.sin(2 * np.pi * fs * t + ph[3] + 1.0)
    return off, rot, breath, head_yaw


def _standing_feet(t: np.ndarray, body: _Body) -> tuple[dict, dict, dict, dict]:
    ball, fpitch, tpitch, fyaw = {}, {}, {}, {}
    toe_out = np.radians(8.0)
    for side, s in SIDES.items():
        fyaw[side] = s * toe_out
        ball_fwd = _apply(_ry(np.array(s * toe_out)), body.off(f"{side}_toes"))
        ball[side] = np.tile([s * 0.055 * body.height + ball_fwd[0], body.ball_h, ball_fwd[2]], (len(t), 1))
        fpitch[side] = np.zeros_like(t)
        tpitch[side] = np.zeros_like(t)
    return ball, fpitch, tpitch, fyaw


def _plan_idle(t: np.ndarray, duration: float, body: _Body, rng: np.random.Generator) -> _Plan:
    off, rot, breath, head_yaw = _idle_channels(t, duration, body, rng)
    root = np.array([0.0, body.stand_y, 0.0]) + off
    local = _spine_split(3, np.zeros_like(t), -np.radians(1.5) * breath, np.zeros_like(t))
    for side in SIDES:
        local.update(_arm_locals(side, np.full_like(t, np.radians(3.0)), np.full_like(t, np.radians(8.0)),
                                 np.full_like(t, np.radians(12.0)), np.radians(1.5) * breath))  # fmt: skip
    head_world = _ry(head_yaw) @ _rx(np.radians(2.0) + np.radians(0.5) * breath)
    return _Plan(root, rot, head_world, local, *_standing_feet(t, body))


def _plan_jump(t: np.ndarray, duration: float, body: _Body, rng: np.random.Generator) -> _Plan:
    H = body.height
    k = H / 1.75
    apex = 0.30 * k * (1.0 + 0.03 * rng.uniform(-1.0, 1.0))  # root rise above standing
    ys = body.stand_y
    ext = 0.05 * k  # root above standing at take-off (legs extended, heels up)
    v0 = math.sqrt(2.0 * GRAVITY * (apex - ext))
    flight = 2.0 * v0 / GRAVITY
    # Phases: stand, crouch 0.55 s, push-off 0.3 s, flight ~0.45 s, absorb 0.25 s, recover 0.6 s;
    # the action is centred in the clip with up to 0.5 s of standing before it.
    lead = min(0.5, max(0.1, (duration - (1.7 + flight)) / 2.0))
    t1 = lead
    t2 = t1 + 0.55
    t3 = t2 + 0.30
    t4 = t3 + flight
    t5 = t4 + 0.25
    t6 = t5 + 0.60
    crouch, absorb = 0.20 * k, 0.13 * k
    # The flight segment reproduces the ballistic parabola exactly (cubic Hermite is exact for it).
    y = _hermite(t, [(0.0, ys, 0.0), (t1, ys, 0.0), (t2, ys - crouch, 0.0), (t3, ys + ext, v0),
                     (t4, ys + ext, -v0), (t5, ys - absorb, 0.0), (t6, ys, 0.0)])  # fmt: skip
    z = _hermite(t, [(t1, 0.0, 0.0), (t2, -0.05 * k, 0.0), (t3, 0.0, 0.0), (t4, 0.0, 0.0),
                     (t5, -0.04 * k, 0.0), (t6, 0.0, 0.0)])  # fmt: skip
    off, idle_rot, breath, head_yaw = _idle_channels(t, duration, body, rng, scale=0.5)
    root = np.stack([np.zeros_like(t), y, z], -1) + off
    deg = np.radians
    tilt = _ease_deg(t, [(t1, 0), (t2, 28), (t3, 2), (t4, 8), (t5, 25), (t6, 0)])  # pelvis pitch
    lean = _ease_deg(t, [(t1, 0), (t2, 10), (t3, 0), (t4, 4), (t5, 10), (t6, 0)])  # chest pitch
    arm = _ease_deg(t, [(t1, 3), (t2, -45), (t3 - 0.05, 100), (t4, 40), (t5, 25), (t6, 3)])  # swing
    elbow = _ease_deg(t, [(t1, 12), (t2, 20), (t3, 15), (t5, 30), (t6, 12)])
    root_rot = idle_rot @ _rx(tilt)
    local = _spine_split(3, np.zeros_like(t), lean - 0.6 * tilt, np.zeros_like(t))
    for side in SIDES:
        local.update(_arm_locals(side, arm, np.full_like(t, deg(10.0)), elbow, deg(1.0) * breath))
    head_world = _ry(head_yaw) @ _rx(deg(2.0) + 0.4 * tilt)  # look down a little while crouched

    ball, fpitch, tpitch, fyaw = _standing_feet(t, body)
    heel = _ease_deg(t, [(t3 - 0.18, 0), (t3, 35), (t4, 15), (t4 + 0.1, 0)])  # heel up, land on the ball
    u = (t - t3) / flight
    airborne = (u > 0) & (u < 1)
    tuck = 0.05 * H * _bump(u, 0.5)  # knees come up a little in the air
    for side in SIDES:
        # In the air the feet ride with the pelvis; they leave and meet the floor at the same spot.
        ball[side][:, 1] += np.where(airborne, y - (ys + ext) + tuck, 0.0)
        fpitch[side] = heel
        tpitch[side] = np.where(airborne, heel * _bump(u, 0.5), 0.0)
    return _Plan(root, root_rot, head_world, local, ball, fpitch, tpitch, fyaw)


# --------------------------------------------------------------------------------------------
# Solver: pelvis height limit, analytic 2-bone leg IK, head stabilisation.


def _soft_min(values: list[np.ndarray], k: float) -> np.ndarray:
    """Smooth lower bound of the minimum (log-sum-exp), keeps the pelvis trajectory C1."""
    v = np.stack(values, 0)
    m = v.min(0)
    return m - k * np.log(np.exp(-(v - m) / k).sum(0))


def _two_bone_ik(hip: np.ndarray, ankle: np.ndarray, fwd: np.ndarray, l1: float, l2: float
                 ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """World rotations of thigh and shin (rest bones point -Y) reaching ``ankle``, knee toward ``fwd``."""
    d_vec = ankle - hip
    d = np.clip(np.linalg.norm(d_vec, axis=-1), abs(l1 - l2) + 1e-6, (l1 + l2) * (1.0 - 1e-6))
    u = _unit(d_vec)
    n = _unit(fwd - np.sum(fwd * u, -1, keepdims=True) * u)  # pole, perpendicular to hip->ankle
    a = (l1**2 - l2**2 + d**2) / (2.0 * d)
    h = np.sqrt(np.maximum(l1**2 - a**2, 0.0))
    knee = hip + a[:, None] * u + h[:, None] * n
    ankle_reached = hip + d[:, None] * u
    x = np.cross(-u, n)  # knee hinge axis, +X for a straight leg facing +Z

    def frame(y_axis: np.ndarray) -> np.ndarray:
        z = np.cross(x, y_axis)
        return np.stack([x, y_axis, z], -1)  # columns are the images of the rest X, Y, Z axes

    thigh = frame(_unit(hip - knee))
    shin = frame(_unit(knee - ankle_reached))
    return thigh, shin


def _solve(plan: _Plan, body: _Body) -> dict[str, np.ndarray]:
    """Local rotation matrices for every role, and the final root position under key '_root_pos'."""
    F = plan.root_pos.shape[0]
    l1, l2 = body.thigh, body.shin
    reach = 0.998 * (l1 + l2)
    local: dict[str, np.ndarray] = {r: np.broadcast_to(np.eye(3), (F, 3, 3)).copy() for r in ROLES}
    local.update({r: np.broadcast_to(R, (F, 3, 3)) for r, R in plan.local.items()})
    local["hips"] = plan.root_rot

    foot_w, toe_w, ankle = {}, {}, {}
    for side in SIDES:
        heading = _ry(np.full(F, plan.foot_yaw[side]))
        foot_w[side] = heading @ _rx(plan.foot_pitch[side])
        toe_w[side] = heading @ _rx(plan.toe_pitch[side])
        ball_off = body.off(f"{side}_toes")
        ankle[side] = plan.ball[side] - _apply(foot_w[side], ball_off)

    # Lower the pelvis where a leg could not reach its ankle target (double support mostly).
    root = plan.root_pos.copy()
    bounds = [root[:, 1]]
    for side in SIDES:
        hip_rel = _apply(plan.root_rot, body.off(f"{side}_upper_leg"))
        hip_xz = root[:, [0, 2]] + hip_rel[:, [0, 2]]
        dxz2 = np.sum((ankle[side][:, [0, 2]] - hip_xz) ** 2, -1)
        bounds.append(ankle[side][:, 1] + np.sqrt(np.maximum(reach**2 - dxz2, 0.0)) - hip_rel[:, 1])
    root[:, 1] = _soft_min(bounds, 0.002 * body.height)

    for side in SIDES:
        hip = root + _apply(plan.root_rot, body.off(f"{side}_upper_leg"))
        fwd = plan.root_rot[:, :, 2] + foot_w[side][:, :, 2] * [1.0, 0.0, 1.0]
        thigh_w, shin_w = _two_bone_ik(hip, ankle[side], fwd, l1, l2)
        local[f"{side}_upper_leg"] = _T(plan.root_rot) @ thigh_w
        local[f"{side}_lower_leg"] = _T(thigh_w) @ shin_w
        local[f"{side}_foot"] = _T(shin_w) @ foot_w[side]
        local[f"{side}_toes"] = _T(foot_w[side]) @ toe_w[side]

    # Neck and head share the rotation that keeps the head on its desired world orientation.
    chest_w = plan.root_rot @ local["spine"] @ local["chest"] @ local["upper_chest"]
    half = _from_rotvec(0.5 * _rotvec(_T(chest_w) @ plan.head_world))
    local["neck"] = half
    local["head"] = half
    local["_root_pos"] = root
    return local


# --------------------------------------------------------------------------------------------
# Public API

_PLANNERS = {
    "walk": lambda t, d, b, r: _plan_gait(_WALK, t, d, b, r),
    "run": lambda t, d, b, r: _plan_gait(_RUN, t, d, b, r),
    "idle": _plan_idle,
    "jump": _plan_jump,
}


def generate(motion: str = "walk", duration: float = 4.0, fps: float = 30, naming: str = "unity",
             units: float = 1.0, order: str = "ZXY", all_joint_positions: bool = False,
             height: float = 1.75, seed: int = 0) -> Clip:  # fmt: skip
    """Synthesise a clip.

    ``units`` is BVH units per metre (100 = centimetres). ``order`` is the rotation channel order.
    ``all_joint_positions`` gives every joint 6 channels (Bandai style, positions = offsets).
    Walk and run use a whole number of gait cycles and idle whole sway/breath cycles, so the
    pose loops (the root keeps travelling). A full jump needs about 2.4 s.
    """
    if motion not in _PLANNERS:
        raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
    order = order.upper()
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    if duration <= 0 or fps <= 0 or units <= 0 or height <= 0:
        raise ValueError("duration, fps, units and height must be positive")
    names = joint_names(naming)
    n_frames = max(2, int(round(duration * fps)))
    t = np.arange(n_frames) / fps
    # The loop period is the clip length, so frame n_frames would repeat frame 0.
    period = n_frames / fps
    body = _Body(float(height))
    plan = _PLANNERS[motion](t, period, body, np.random.default_rng(seed))
    local = _solve(plan, body)

    parents = [-1 if PARENT_ROLE[r] is None else ROLES.index(PARENT_ROLE[r]) for r in ROLES]
    offsets = np.stack([body.off(r) for r in ROLES]) * units
    end_sites = {i: e * height * units for i, r in enumerate(ROLES) if (e := _end_offset(r)) is not None}
    rot_ch = tuple(f"{a}rotation" for a in order)
    pos_ch = ("Xposition", "Yposition", "Zposition")
    columns, channels = [], []
    for i, role in enumerate(ROLES):
        # Unwrap so angles never jump by 360 between frames (same rotation, smooth curves).
        eul = np.degrees(np.unwrap(matrix_to_euler(local[role], order), axis=0))
        if parents[i] < 0:
            columns += [local["_root_pos"] * units, eul]
            channels.append(pos_ch + rot_ch)
        elif all_joint_positions:
            columns += [np.tile(offsets[i], (n_frames, 1)), eul]
            channels.append(pos_ch + rot_ch)
        else:
            columns.append(eul)
            channels.append(rot_ch)
    return Clip(names=[names[r] for r in ROLES], parents=parents, offsets=offsets, end_sites=end_sites,
                channels=channels, frames=np.concatenate(columns, axis=1), frame_time=1.0 / fps,
                roles=dict(names), units=float(units), motion=motion)  # fmt: skip


def forward_kinematics(clip: Clip) -> dict[str, np.ndarray]:
    """World positions (frames, 3) in clip units of every joint, plus '<joint>_end' for end sites.

    BVH semantics: world_j = world_parent @ T(position channels, else OFFSET) @ R, with
    R = R_ch1 @ R_ch2 @ R_ch3 in the listed channel order.
    """
    F = clip.n_frames
    rots: list[np.ndarray] = []
    out: dict[str, np.ndarray] = {}
    for j, (sl, ch) in enumerate(zip(clip.channel_slices(), clip.channels)):
        data = clip.frames[:, sl]
        pos = np.tile(clip.offsets[j], (F, 1)).astype(np.float64)
        R = np.broadcast_to(np.eye(3), (F, 3, 3))
        for c, name in enumerate(ch):
            axis, kind = name[0].upper(), name[1:].lower()
            if kind == "position":
                pos[:, "XYZ".index(axis)] = data[:, c]
            else:
                R = R @ _axis_rot(axis, np.radians(data[:, c]))
        p = clip.parents[j]
        if p >= 0:
            pos = out[clip.names[p]] + _apply(rots[p], pos)
            R = rots[p] @ R
        rots.append(R)
        out[clip.names[j]] = pos
        if j in clip.end_sites:
            out[f"{clip.names[j]}_end"] = pos + _apply(R, clip.end_sites[j])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--motion", choices=MOTIONS, default="walk")
    ap.add_argument("--duration", type=float, default=4.0, help="seconds")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--naming", choices=NAMINGS, default="unity")
    ap.add_argument("--units", type=float, default=1.0, help="BVH units per metre (100 = cm)")
    ap.add_argument("--order", choices=ORDERS, default="ZXY", help="rotation channel order")
    ap.add_argument("--all-joint-positions", action="store_true", help="6 channels on every joint")
    ap.add_argument("--height", type=float, default=1.75, help="body height in metres")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--output", required=True, type=Path)
    a = ap.parse_args(argv)
    clip = generate(a.motion, a.duration, a.fps, a.naming, a.units, a.order, a.all_joint_positions,
                    a.height, a.seed)  # fmt: skip
    path = write_bvh(clip, a.output)
    print(f"{path}: {clip.motion}, {len(clip.names)} joints, {clip.n_frames} frames @ {clip.fps:g} fps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
