"""Action / NLA helpers that work on both action data models.

Blender 4.4+ uses slotted ("layered") actions: F-curves live in
``action.layers[*].strips[*].channelbags[*]`` and whoever uses an action
(``AnimData``, ``NlaStrip``) must also point at one of its slots, otherwise
nothing is evaluated. Blender 4.2/4.3 (and 3.x) only have ``action.fcurves``.
Everything here feature-checks with ``hasattr`` instead of comparing versions.
Blender 4.4/4.5 still expose ``action.fcurves`` as a compatibility proxy for
the first slot only, so the slotted path must be tested first.

Syntax is kept to Python 3.10 so the module still imports on Blender 3.4.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from collections.abc import Iterator

import bpy
import numpy as np

__all__ = [
    "Channel",
    "action_fingerprint",
    "action_slot_for",
    "add_strip",
    "edit_fingerprint",
    "ensure_pose",
    "evaluated_fcurves",
    "iter_fcurves",
    "key_extremes",
    "new_baked_action",
    "push_active_action_down",
    "replace_channels",
    "restore_active_action",
    "written_edit_fingerprint",
]


@dataclass
class Channel:
    """One F-curve to bake: ``values[i]`` is the value at ``frames[i]``."""

    data_path: str
    index: int
    group: str
    values: np.ndarray


def _is_slotted(action: bpy.types.Action) -> bool:
    return hasattr(action, "slots") and hasattr(action, "layers")


def _linear_enum_value() -> int:
    # foreach_set on an enum wants the integer value, look it up rather than
    # hard-coding it.
    prop = bpy.types.Keyframe.bl_rna.properties["interpolation"]
    return prop.enum_items["LINEAR"].value


# --------------------------------------------------------------------------
# Slots


def _slot_matches_id_type(slot, obj: bpy.types.ID) -> bool:
    # 'UNSPECIFIED' slots (e.g. created through the 4.4 legacy fcurves proxy)
    # get their id type fixed on first assignment, so they are compatible.
    return slot.target_id_type in (obj.id_type, "UNSPECIFIED")


def action_slot_for(action: bpy.types.Action, obj: bpy.types.ID):
    """Return the slot of ``action`` that animates ``obj``, or None.

    Lookup order: the slot ``obj`` currently uses for this action, a slot
    named after ``obj``, then the only id-compatible slot if there is exactly
    one (actions made for another object or by importers, whose keys live in
    that slot: a freshly created slot would be empty). Always None on legacy
    Blender, and None if the choice is ambiguous.
    """
    if not _is_slotted(action):
        return None
    ad = obj.animation_data
    if ad is not None and ad.action == action and ad.action_slot is not None:
        return ad.action_slot
    compatible = [s for s in action.slots if _slot_matches_id_type(s, obj)]
    for slot in compatible:
        if slot.name_display == obj.name:
            return slot
    if len(compatible) == 1:
        return compatible[0]
    return None


def ensure_pose(obj: bpy.types.ID) -> None:
    """Work around a segfault on slotted Blender (seen on 5.0.1).

    Unassigning a slot that loses its last user (e.g. ``ad.action = None``,
    or re-pointing ``strip.action_slot``) walks all of the ID's action users,
    including pose-bone Action constraints, and dereferences ``ob->pose``
    unchecked. A never-evaluated armature has no pose yet, so build it first.
    """
    if getattr(obj, "type", None) != "ARMATURE" or obj.pose is not None:
        return
    bpy.context.view_layer.update()
    if obj.pose is None:
        raise RuntimeError(
            "armature %r has no pose (not in the active view layer?); "
            "assigning an action slot would crash Blender" % obj.name
        )


def _ensure_slot(action: bpy.types.Action, obj: bpy.types.ID):
    slot = action_slot_for(action, obj)
    if slot is None:
        slot = action.slots.new(id_type=obj.id_type, name=obj.name)
    return slot


# --------------------------------------------------------------------------
# F-curves


def _iter_fcurves_with_slot(
    action: bpy.types.Action,
) -> Iterator[tuple[str, bpy.types.FCurve]]:
    """Yield ``(slot identifier or '', fcurve)`` for every F-curve."""
    if _is_slotted(action):
        for layer in action.layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", ()):
                    ident = bag.slot.identifier if bag.slot is not None else ""
                    for fc in bag.fcurves:
                        yield ident, fc
    else:
        for fc in action.fcurves:
            yield "", fc


def iter_fcurves(action: bpy.types.Action) -> list[bpy.types.FCurve]:
    """All F-curves of ``action``, across every layer/strip/channelbag."""
    return [fc for _, fc in _iter_fcurves_with_slot(action)]


def evaluated_fcurves(action: bpy.types.Action, slot) -> list[bpy.types.FCurve] | None:
    """The F-curves Blender evaluates for ``slot`` of ``action`` (every one on legacy Blender).

    None where more than one plain keyframe layer/strip would take part
    (layer influence or mix modes) or a slotted action has no slot to play.
    """
    if not _is_slotted(action):
        return list(action.fcurves)
    if slot is None:
        return None
    if len(action.layers) == 0:
        return []
    if len(action.layers) != 1 or len(action.layers[0].strips) != 1:
        return None
    layer = action.layers[0]
    if getattr(layer, "influence", 1.0) != 1.0 or getattr(layer, "mix_mode", "REPLACE") != "REPLACE":
        return None
    strip = layer.strips[0]
    if getattr(strip, "type", "KEYFRAME") != "KEYFRAME":
        return None
    if hasattr(strip, "channelbag"):
        # Not strip.channelbags: items reached by iterating carry a longer RNA ancestry, which makes every
        # later foreach_get on their keys several times slower (seen on 5.0.1).
        bag = strip.channelbag(slot)
        return list(bag.fcurves) if bag is not None else []
    for bag in getattr(strip, "channelbags", ()):
        if bag.slot is not None and bag.slot.identifier == slot.identifier:
            return list(bag.fcurves)
    return []


def _fcurve_container(action: bpy.types.Action, obj: bpy.types.ID):
    """Return ``(fcurves collection, groups collection)`` to write into."""
    if not _is_slotted(action):
        return action.fcurves, action.groups
    slot = _ensure_slot(action, obj)
    layer = action.layers[0] if action.layers else action.layers.new("Layer")
    strip = layer.strips[0] if layer.strips else layer.strips.new(type="KEYFRAME")
    bag = strip.channelbag(slot) or strip.channelbags.new(slot)
    return bag.fcurves, bag.groups


def new_baked_action(
    obj: bpy.types.ID,
    name: str,
    frames: np.ndarray,
    channels: list[Channel],
) -> bpy.types.Action:
    """Create a new action holding ``channels`` sampled at ``frames``.

    Keys are written in bulk with LINEAR interpolation. The action is NOT
    assigned to ``obj`` (callers put it on an NLA strip via ``add_strip``).
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    action = bpy.data.actions.new(name)  # Blender suffixes clashing names
    action.use_fake_user = False
    if "id_root" in action.bl_rna.properties:  # hasattr would read the unset enum and warn
        action.id_root = getattr(obj, "id_type", "OBJECT")  # ID.id_type is Blender 3.5+

    fcurves, groups = _fcurve_container(action, obj)
    _write_channels(fcurves, groups, frames, channels)
    return action


def _write_channels(fcurves, groups, frames: np.ndarray, channels: list[Channel]) -> None:
    n = len(frames)
    interp = np.full(n, _linear_enum_value(), dtype=np.int32)
    co_ui = "co_ui" in bpy.types.Keyframe.bl_rna.properties  # Blender 2.90+
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames
    for ch in channels:
        values = np.asarray(ch.values, dtype=np.float64).ravel()
        if len(values) != n:
            raise ValueError(
                "channel %s[%d] has %d values for %d frames"
                % (ch.data_path, ch.index, len(values), n)
            )
        fc = fcurves.new(ch.data_path, index=ch.index)
        if ch.group:
            # groups.new() on both models; setting fc.group avoids the
            # differently named group kwarg of fcurves.new().
            grp = groups.get(ch.group) or groups.new(ch.group)
            fc.group = grp
        keys = fc.keyframe_points
        keys.add(n)
        co[1::2] = values
        if co_ui:
            # Linear keys never use their handles (changing the interpolation recomputes them), so instead of
            # a handle pass per curve, as costly as the keys themselves, co_ui just moves them onto the key.
            keys.foreach_set("co_ui", co)
        else:
            keys.foreach_set("co", co)
        keys.foreach_set("interpolation", interp)
        if not co_ui:
            fc.update()


def replace_channels(
    action: bpy.types.Action,
    obj: bpy.types.ID,
    frames: np.ndarray,
    channels: list[Channel],
) -> None:
    """Swap the F-curves of ``channels``' data paths (every index) in ``obj``'s slot for baked ones."""
    fcurves, groups = _fcurve_container(action, obj)
    paths = {ch.data_path for ch in channels}
    for fc in [fc for fc in fcurves if fc.data_path in paths]:
        fcurves.remove(fc)
    _write_channels(fcurves, groups, np.asarray(frames, dtype=np.float64).ravel(), channels)


EDIT_FINGERPRINT = "v2:"  # the prefix of ``edit_fingerprint``'s digests (older bakes kept action_fingerprint's)


def _keyframe_digest(action: bpy.types.Action, keys) -> str | None:
    """sha256 over every F-curve's path, index, key count and extrapolation and the bytes ``keys(fc, n)``
    gives for its n keys, independent of F-curve order; None as soon as ``keys`` gives None."""
    h = hashlib.sha256()
    entries = sorted(
        _iter_fcurves_with_slot(action),
        key=lambda e: (e[0], e[1].data_path, e[1].array_index),
    )
    for ident, fc in entries:
        n = len(fc.keyframe_points)
        h.update(("%s|%s|%d|%d|%s\n" % (ident, fc.data_path, fc.array_index, n, fc.extrapolation)).encode())
        data = keys(fc, n)
        if data is None:
            return None
        h.update(data)
    return h.hexdigest()


def _read_keys(attrs: tuple[str, ...]):
    """``keys`` for ``_keyframe_digest``: each key's ``attrs`` (2 floats each) and its interpolation, as stored."""
    def read(fc, n: int) -> bytes:
        kps = fc.keyframe_points
        parts = []
        for attr in attrs:
            buf = np.empty(2 * n, dtype=np.float32)
            kps.foreach_get(attr, buf)
            parts.append(buf.tobytes())
        kinds = np.empty(n, dtype=np.int32)
        kps.foreach_get("interpolation", kinds)
        parts.append(kinds.tobytes())
        return b"".join(parts)
    return read


def edit_fingerprint(action: bpy.types.Action) -> str:
    """sha256 over what an edit of a bake changes: every key's frame and value and interpolation, each
    curve's path, index, key count and extrapolation.

    The bake's keys are linear, whose handles do not shape the curve, so handles are left out: reading them
    doubled the cost, a twentieth of a second on a long 120 fps clip.
    """
    return EDIT_FINGERPRINT + _keyframe_digest(action, _read_keys(("co",)))


def written_edit_fingerprint(action: bpy.types.Action, frames: np.ndarray, channels: list[Channel]) -> str:
    """``edit_fingerprint`` of an action ``new_baked_action`` has just written, from what it wrote.

    The same digest, without reading a long bake's keys back from Blender; an action holding any other
    curve (or key count) is read after all.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    by_curve = {(ch.data_path, ch.index): ch for ch in channels}
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2] = frames
    kinds = np.full(len(frames), _linear_enum_value(), dtype=np.int32).tobytes()

    def written(fc, n: int) -> bytes | None:
        ch = by_curve.get((fc.data_path, fc.array_index))
        if ch is None or n != len(frames):
            return None
        co[1::2] = np.asarray(ch.values, dtype=np.float64).ravel()
        return co.tobytes() + kinds
    digest = _keyframe_digest(action, written)
    return edit_fingerprint(action) if digest is None else EDIT_FINGERPRINT + digest


def action_fingerprint(action: bpy.types.Action) -> str:
    """sha256 over all keyframe data (handles included), independent of F-curve order."""
    return _keyframe_digest(action, _read_keys(("co", "handle_left", "handle_right")))


# --------------------------------------------------------------------------
# NLA


def add_strip(
    track: bpy.types.NlaTrack,
    action: bpy.types.Action,
    obj: bpy.types.ID,
    start: int,
    name: str,
) -> bpy.types.NlaStrip:
    """Put ``action`` on ``track`` at ``start``, bound to ``obj``'s slot.

    On 4.4+ a strip without a slot evaluates to nothing, and Blender's own
    pick in ``strips.new`` is not guaranteed to be the slot we want, so the
    slot is always set explicitly (created if the action has none for obj).
    """
    if _is_slotted(action):
        ensure_pose(obj)
    strip = track.strips.new(name, int(start), action)
    if _is_slotted(action):
        slot = _ensure_slot(action, obj)
        if strip.action_slot != slot:
            strip.action_slot = slot
    return strip


EXTEND_MARGIN = 10000  # frames a strip reaches past its keys when its F-curves extrapolate (whole frames)


def key_extremes(fcurves, lo: float = np.inf, hi: float = -np.inf) -> tuple[float, float]:
    """The earliest and latest key frame over ``fcurves`` and the ``lo``, ``hi`` given, exactly.

    Args:
        fcurves: F-curves, any number (those without keys count for nothing).
        lo: the earliest key frame already known (of F-curves read elsewhere), or inf.
        hi: the latest one, or -inf.

    Returns:
        ``(lo, hi)``, still ``(inf, -inf)`` with no key anywhere.
    """
    for fc in fcurves:
        n = len(fc.keyframe_points)
        if n:
            co = np.empty(2 * n, dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            lo, hi = min(lo, float(co[0::2].min())), max(hi, float(co[0::2].max()))
    return lo, hi


def keyed_range(action: bpy.types.Action, slot, extremes: tuple[float, float] | None = None) -> tuple[float, float]:
    """First and last key of the F-curves ``slot`` plays (all of them on legacy Blender), exactly.

    ``extremes``: ``key_extremes`` over exactly those F-curves when the caller has read their keys already
    (the F-curve sampler has), so they are not read again.
    """
    if extremes is None:
        fcurves = evaluated_fcurves(action, slot) if _is_slotted(action) else list(action.fcurves)
        extremes = key_extremes(iter_fcurves(action) if fcurves is None else fcurves)
    lo, hi = extremes
    if not np.isfinite(lo):
        lo, hi = (float(v) for v in action.frame_range)
    return lo, max(hi, lo + 1.0)


def _extrapolates(action: bpy.types.Action, slot) -> bool:
    """Does any played F-curve change past its keys (linear extrapolation, a modifier such as Cycles)?"""
    fcurves = evaluated_fcurves(action, slot) if _is_slotted(action) else list(action.fcurves)
    for fc in fcurves if fcurves is not None else iter_fcurves(action):
        if fc.extrapolation == "LINEAR" or len(fc.modifiers):
            return True
    return False


def fit_strip(strip: bpy.types.NlaStrip, lo: float, hi: float) -> None:
    """Play the action's frames ``lo``-``hi`` 1:1 at the same scene frames (fractional ends kept)."""
    strip.use_sync_length = False
    strip.scale, strip.repeat = 1.0, 1.0
    # Blender keeps action_frame_start <= action_frame_end and frame_start <= frame_end while setting them one
    # at a time, and the strip length follows the action range: widen first, then move the strip into place.
    strip.action_frame_end = max(hi, strip.action_frame_end)
    strip.action_frame_start = lo
    strip.action_frame_end = hi
    if hasattr(strip, "frame_start_ui"):  # Blender 3.3+: moves the whole strip
        strip.frame_start_ui = lo
    else:
        strip.frame_end = max(strip.frame_end, lo + (hi - lo))
        strip.frame_start = lo
        strip.frame_end = lo + (hi - lo)


def push_active_action_down(
    obj: bpy.types.ID, track_name: str, extremes: tuple[str, float, float] | None = None
) -> bpy.types.NlaTrack | None:
    """Move ``obj``'s active action onto a new NLA track; return the track.

    The track is added above existing tracks (the only place the API can
    insert without a ``prev`` track, and where the active action was being
    evaluated anyway), so later baked tracks go above it. The action data
    is untouched; the strip keeps it referenced. Returns None if there is
    no active action.

    The strip plays exactly what the active action played: the keys of its own
    slot (Blender's pick at ``strips.new`` may be another slot's range), from a
    fractional first key on, and where its F-curves extrapolate or are
    modified, ``EXTEND_MARGIN`` frames beyond the keys so that shows too.

    ``extremes``: ``(action name, earliest key, latest key)`` over the F-curves the active action plays for
    ``obj``, read when it was sampled; used only while that action is still the active one.
    """
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return None
    if ad.use_tweak_mode:
        # In tweak mode ad.action is a strip's action, not a free one.
        raise RuntimeError("cannot push down while the NLA is in tweak mode")
    action = ad.action
    had_tracks = len(ad.nla_tracks) > 0
    slot = action_slot_for(action, obj)  # prefers ad.action_slot, so read it before clearing
    known = extremes[1:] if extremes is not None and extremes[0] == action.name_full else None
    lo, hi = keyed_range(action, slot, known)
    if _extrapolates(action, slot):
        lo, hi = float(np.floor(lo)) - EXTEND_MARGIN, float(np.ceil(hi)) + EXTEND_MARGIN
    track = ad.nla_tracks.new()
    track.name = track_name
    strip = add_strip(track, action, obj, int(np.floor(lo)), action.name)
    fit_strip(strip, lo, hi)
    strip.blend_type = ad.action_blend_type
    # Without other tracks Blender played the action on its own, every frame: a strip holds both ends.
    strip.extrapolation = ad.action_extrapolation if had_tracks else "HOLD"
    ad.action = None  # add_strip() already ensured the pose exists
    return track


def restore_active_action(obj: bpy.types.ID, track: bpy.types.NlaTrack) -> None:
    """Undo ``push_active_action_down``: reactivate the action, drop track."""
    if len(track.strips) != 1:
        raise ValueError("track %r must hold exactly one strip" % track.name)
    strip = track.strips[0]
    ad = obj.animation_data or obj.animation_data_create()
    if _is_slotted(strip.action):
        ensure_pose(obj)
    # Assign before removing the track so the action never drops to 0 users.
    ad.action = strip.action
    if hasattr(ad, "action_slot") and strip.action_slot is not None:
        ad.action_slot = strip.action_slot
    ad.action_blend_type = strip.blend_type
    ad.action_extrapolation = strip.extrapolation
    ad.nla_tracks.remove(track)
