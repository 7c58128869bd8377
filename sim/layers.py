"""Controller layers: several captured motions drive one figure at once.

Each layer is a full set of targets over the range (a ``Reference``) with a
weight per control step, a mask of the ball joints it drives (and whether it
drives the root) and a gain scale. Targets mix per joint and per step: one
contributing layer gives its own target, two give their slerp, more give the
weighted quaternion mean (the principal eigenvector of sum w q q^T). Gains mix
with the same weights. The physics then reconciles the mixture: legs from a
walk under arms from a punch are balanced by the simulation, not by a
pre-blended clip.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import quat
from .errors import InvalidSetting
from .kinematics import forward
from .reference import Reference, _angular_velocity
from .skeleton import Skeleton


@dataclass(frozen=True)
class ControllerLayer:
    """One captured motion driving part of the figure, with a weight per control step.

    Attributes:
        name: the layer's name, for messages.
        reference: rest-relative targets over the range, at control rate.
        weight: (K+1,) weight per control step, >= 0.
        joint_mask: (n-1,) bool, the ball joints (bones 1..n-1) this layer drives.
        drives_root: whether it drives the root's position and orientation.
        gain_scale: strength multiplier for what it drives, 0..10.
    """

    name: str
    reference: Reference        # rest-relative targets over the range, at control rate
    weight: np.ndarray          # (K+1,) >= 0, animatable
    joint_mask: np.ndarray      # (n-1,) bool: the ball joints (bones 1..n-1) this layer drives
    drives_root: bool = True    # root position and orientation
    gain_scale: float = 1.0


@dataclass(frozen=True)
class MixedTargets:
    """A layer stack mixed into one set of targets.

    Attributes:
        reference: the mixed targets (the first layer's own when there is one layer).
        joint_gain: (K+1, n-1) strength multipliers per ball joint, None when all are 1.
        root_gain: (K+1,) root strength multipliers, None when all are 1.
    """

    reference: Reference
    joint_gain: np.ndarray | None   # (K+1, n-1) strength multipliers, None = all 1
    root_gain: np.ndarray | None    # (K+1,)


def mix_weights(layers: list[ControllerLayer], frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised weights per layer: joints (L, K+1, n-1) and root (L, K+1).

    A joint no layer's mask covers follows every layer by its plain weight,
    so a mask never leaves part of the body without a target.

    Args:
        layers: the stack (L layers, K+1 weights each).
        frames: (K+1,) scene frame of each control step, for the error message.

    Returns:
        ``(joint, root)``: (L, K+1, n-1) and (L, K+1) weights, each summing to 1 over the layers.

    Raises:
        InvalidSetting: every layer has weight 0 at some step.
    """
    weight = np.stack([np.asarray(l.weight, dtype=float) for l in layers])          # (L, K+1)
    dead = np.flatnonzero(weight.sum(axis=0) <= 0.0)
    if len(dead):
        raise InvalidSetting(f"every controller layer has weight 0 at frame {frames[dead[0]]:g}: "
                             "give at least one layer (of " + ", ".join(repr(l.name) for l in layers)
                             + ") a weight above 0 there")
    mask = np.stack([np.asarray(l.joint_mask, dtype=float) for l in layers])       # (L, n-1)
    joint = weight[:, :, None] * mask[:, None, :]
    joint = np.where(joint.sum(axis=0, keepdims=True) > 0.0, joint, weight[:, :, None])
    root = weight * np.array([float(l.drives_root) for l in layers])[:, None]
    root = np.where(root.sum(axis=0, keepdims=True) > 0.0, root, weight)
    return joint / joint.sum(axis=0, keepdims=True), root / root.sum(axis=0, keepdims=True)


def weighted_mean(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean of unit quaternions q (L, ..., 4) with weights w (L, ...) summing to 1.

    Exactly the dominant quaternion where only one weight is positive, the
    slerp where two are, the eigenvector mean beyond; the sign follows the
    dominant layer.

    Args:
        q: (L, ..., 4) unit quaternions, w first.
        w: (L, ...) weights, >= 0, summing to 1 over L.

    Returns:
        (..., 4) unit quaternions.
    """
    q = np.asarray(q, dtype=float)
    w = np.asarray(w, dtype=float)
    order = np.argsort(-w, axis=0, kind="stable")
    top = np.take_along_axis(q, order[..., None], axis=0)
    wt = np.take_along_axis(w, order, axis=0)
    a, b = top[0], top[1] if len(q) > 1 else top[0]
    count = (w > 0).sum(axis=0)
    out = a.copy()
    two = count == 2
    if two.any():
        t = wt[1][two] / (wt[0][two] + wt[1][two])
        out[two] = quat.slerp(a[two], b[two], t)
    many = count > 2
    if many.any():
        m = np.einsum("l...,l...i,l...j->...ij", w, q, q)[many]
        _, vecs = np.linalg.eigh(m)
        mean = vecs[..., -1]
        mean *= np.where(np.sum(mean * a[many], axis=-1) < 0.0, -1.0, 1.0)[:, None]
        out[many] = mean
    return out


def mix_layers(skeleton: Skeleton, layers: list[ControllerLayer]) -> MixedTargets:
    """One set of targets (and gain multipliers) for the simulation from a layer stack.

    Args:
        skeleton: the figure's bones.
        layers: the stack, at least one; all on the first layer's control steps (same K and dt).

    Returns:
        The mixed targets; velocities and heads are those of the mixture itself (by forward kinematics),
        and its ``world_rot``/``world_heads`` are then at control rate.

    Raises:
        InvalidSetting: an empty stack, or a layer whose steps, weights, mask or gain scale do not fit.
    """
    if not layers:
        raise InvalidSetting("a controller stack needs at least one layer")
    base = layers[0].reference
    K = base.steps
    for l in layers:
        if l.reference.steps != K or l.reference.dt != base.dt:
            raise InvalidSetting(f"layer {l.name!r} covers {l.reference.steps} control steps, the range has {K}")
        if np.shape(l.weight) != (K + 1,) or not np.all(np.isfinite(l.weight)) or np.any(np.asarray(l.weight) < 0):
            raise InvalidSetting(f"layer {l.name!r}: weights must be {K + 1} finite values >= 0")
        if np.shape(l.joint_mask) != (len(skeleton) - 1,):
            raise InvalidSetting(f"layer {l.name!r}: the mask needs one entry per ball joint ({len(skeleton) - 1})")
        if not (np.isfinite(l.gain_scale) and 0.0 <= l.gain_scale <= 10.0):
            raise InvalidSetting.bounds(f"gain scale of layer {l.name!r}", l.gain_scale, 0.0, 10.0)
    frames = base.frame_of_step(np.arange(K + 1))
    wj, wr = mix_weights(layers, frames)
    gains = np.array([l.gain_scale for l in layers], dtype=float)
    joint_gain = np.einsum("lkj,l->kj", wj, gains)
    root_gain = np.einsum("lk,l->k", wr, gains)
    joint_gain = None if np.all(joint_gain == 1.0) else joint_gain
    root_gain = None if np.all(root_gain == 1.0) else root_gain
    if len(layers) == 1:
        return MixedTargets(base, joint_gain, root_gain)

    refs = [l.reference for l in layers]
    joint_quats = quat.continuous(weighted_mean(np.stack([r.joint_quats for r in refs]), wj))
    root_quat = quat.continuous(weighted_mean(np.stack([r.root_quat for r in refs]), wr))
    root_pos = np.einsum("lk,lki->ki", wr, np.stack([r.root_pos for r in refs]))
    t = base.times
    # Velocities of the mixture itself: with animated weights they are not the mix of the layers'.
    world_rot, heads = forward(skeleton, root_pos, root_quat, joint_quats)
    mixed = replace(
        base, root_pos=root_pos, root_quat=root_quat,
        root_linvel=np.gradient(root_pos, t, axis=0) if K > 0 else np.zeros_like(root_pos),
        root_angvel=_angular_velocity(root_quat, t), joint_quats=joint_quats,
        joint_angvel=_angular_velocity(joint_quats, t), heads=heads,
        world_rot=world_rot, world_heads=heads,
        glitch_frames=np.unique(np.concatenate([r.glitch_frames for r in refs])),
        small_glitches=tuple(sorted(set().union(*(r.small_glitches for r in refs)))),
    )
    return MixedTargets(mixed, joint_gain, root_gain)


def joint_mask_from_groups(groups: list[str], parts: set[str] | frozenset[str],
                           bones: set[str] | frozenset[str] = frozenset(), names: tuple[str, ...] = ()) -> np.ndarray:
    """Ball joints (bones 1..n-1) whose body part is in ``parts`` or whose bone is in ``bones``.

    Args:
        groups: (n,) each bone's body-part group (``body_parts.bone_groups``), the root's included.
        parts: the groups to drive.
        bones: bone names to drive whatever their group (needs ``names``).
        names: (n,) the bone names, in the same order as ``groups``.

    Returns:
        (n-1,) bool, one per ball joint.
    """
    return np.array([g in parts or (bool(names) and names[i] in bones)
                     for i, g in enumerate(groups)][1:], dtype=bool)
