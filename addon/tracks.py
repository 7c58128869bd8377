"""Which NLA tracks, strips and actions are Stunt Double's own: by identity, never by name.

Tracks and strips cannot carry custom properties, so the object records what
the bake made: ``Object["_stunt_double_nla"]`` maps a role to the action it put
on the NLA (an ID pointer, so renaming a track, strip or action keeps the link,
and a user's copy of the action is not ours):

- ``result``: the baked action on the result strip, with its keyframe
  fingerprint at bake time (a changed fingerprint means the user edited it);
- ``next``: the aligned copy of the next motion;
- ``held``: a sparse capture's unkeyed channels, held under the result;
- ``capture``: the user's active action that the bake moved onto a strip, with
  the strip's name and the active-action settings to put back.

Only our own strip is ever removed; its track goes only when nothing else is
left on it. An edited result is kept as an action of the user's. Files baked
before the record existed fall back to the old names (only while the object
has no record at all).
"""
from __future__ import annotations

import bpy

from . import action_io, bake_record

RECORD = "_stunt_double_nla"  # a leading underscore keeps it out of the Custom Properties panel
NAMES = {"result": "Stunt Double", "next": "Stunt Double Next", "capture": "Stunt Double Capture",
         "held": "Stunt Double Held"}


def entry(obj, role: str):
    rec = obj.get(RECORD)
    return rec.get(role) if rec is not None else None


def _drop(obj, role: str) -> None:
    rec = obj.get(RECORD)
    if rec is not None and role in rec:
        del rec[role]


def claim(obj, role: str, action, strip, fingerprint: str | None = None, **extra) -> None:
    """Record ``action`` on ``strip`` as the bake's own for ``role`` (``fingerprint``: its
    ``edit_fingerprint`` when the caller has it already, as the bake does from what it wrote)."""
    if obj.get(RECORD) is None:
        obj[RECORD] = {}
    values = {"action": action, "strip": strip.name, **extra}
    if role in ("result", "next"):
        values["fingerprint"] = fingerprint or action_io.edit_fingerprint(action)
    obj[RECORD][role] = values


def _legacy(obj, role: str):
    """A bake from before the record: our metadata on a strip of the track with the old name."""
    ad = obj.animation_data
    for t in ad.nla_tracks:
        if t.name != NAMES[role]:
            continue
        if role == "capture":
            if obj.stunt_double.moved_action and len(t.strips) == 1 and t.strips[0].action is not None:
                return t, t.strips[0]
            continue
        for s in t.strips:
            if bake_record.read(s.action) is not None:
                return t, s
    return None, None


def find(obj, role: str = "result"):
    """(track, strip) the bake made for ``role`` on ``obj``, or (None, None)."""
    ad = getattr(obj, "animation_data", None)
    if ad is None:
        return None, None
    if obj.get(RECORD) is None:
        return _legacy(obj, role)
    e = entry(obj, role)
    action = e.get("action") if e is not None else None
    if action is None:
        return None, None
    found = [(t, s) for t in ad.nla_tracks for s in t.strips if s.action == action]
    if not found:
        return None, None
    named = [ts for ts in found if ts[1].name == e.get("strip")]
    return (named or found)[0]


def find_track(obj, role: str = "result"):
    return find(obj, role)[0]


def find_strip(obj, role: str = "result"):
    return find(obj, role)[1]


def own_strips(obj) -> list:
    """The result and next-motion strips of ``obj`` (what sampling the capture must leave out)."""
    return [s for s in (find_strip(obj, "result"), find_strip(obj, "next")) if s is not None]


def is_edited(obj, role: str) -> bool:
    e = entry(obj, role)
    _, strip = find(obj, role)
    if e is None or strip is None or "fingerprint" not in e:
        return False
    stored = e["fingerprint"]
    if stored.startswith(action_io.EDIT_FINGERPRINT):
        return action_io.edit_fingerprint(strip.action) != stored
    return action_io.action_fingerprint(strip.action) != stored  # a bake from before edit_fingerprint


def remove(obj, role: str, notes: list | None = None) -> bool:
    """Remove our strip for ``role`` (its track if nothing else is on it) and our action unless the user
    edited it: an edited action is kept, under a name saying so, and ``notes`` says where. True if found."""
    track, strip = find(obj, role)
    if strip is None:
        _drop(obj, role)
        return False
    action = strip.action
    edited = is_edited(obj, role)
    ad = obj.animation_data
    if action is not None and action_io._is_slotted(action):
        action_io.ensure_pose(obj)
    track.strips.remove(strip)
    if len(track.strips) == 0:
        ad.nla_tracks.remove(track)
    _drop(obj, role)
    if action is None:
        return True
    if edited:
        old = action.name
        bake_record.disown(action)  # the user's action now, not a bake
        action.name = f"{old} (edited)"
        action.use_fake_user = True
        if notes is not None:
            what = "result" if role == "result" else "next motion"
            notes.append(f"the Stunt Double {what} '{old}' of '{obj.name}' was edited since the bake: "
                         f"your version is kept as action '{action.name}'")
    elif action.users == 0 and bake_record.read(action) is not None:
        bpy.data.actions.remove(action)
    return True


def remove_result(obj, notes: list | None = None) -> bool:
    """The result, the next motion placed after it and a sparse capture's held channels under it."""
    remove(obj, "held", notes)
    handed_off = remove(obj, "next", notes)
    return remove(obj, "result", notes) or handed_off


def push_capture(obj, action_keys: tuple | None = None):
    """Move the active action onto a strip (recorded as the capture) and return the track the result goes
    above: that one, or the track of an earlier push-down when there is no active action. None without either.
    ``action_keys``: the action's key extremes as sampled (``action_io.push_active_action_down``)."""
    ad = obj.animation_data
    if ad.action is None:
        return find_track(obj, "capture")
    action = ad.action
    settings = {"blend_type": ad.action_blend_type, "extrapolation": ad.action_extrapolation,
                "influence": float(ad.action_influence)}
    track = action_io.push_active_action_down(obj, NAMES["capture"], action_keys)
    claim(obj, "capture", action, track.strips[0], **settings)
    obj.stunt_double.moved_action = True
    return track


def restore_capture(obj, notes: list | None = None) -> bool:
    """Put the pushed-down capture back as the active action; True if it was.

    When the user has made or assigned another active action since the bake, that action stays where it is
    and the capture stays on its strip; ``notes`` says so.
    """
    track, strip = find(obj, "capture")
    e = entry(obj, "capture")
    settings = {k: e[k] for k in ("blend_type", "extrapolation", "influence") if k in e} if e is not None else {}
    _drop(obj, "capture")
    obj.stunt_double.moved_action = False
    if strip is None or strip.action is None:
        return False
    ad = obj.animation_data
    action = strip.action
    if ad.action is not None and ad.action != action:
        if notes is not None:
            notes.append(f"'{ad.action.name}' became the active action of '{obj.name}' after the bake and stays "
                         f"so; the capture '{action.name}' stays on NLA track '{track.name}'")
        return False
    if action_io._is_slotted(action):
        action_io.ensure_pose(obj)
    slot = getattr(strip, "action_slot", None)
    # Assign before removing the strip so the action never drops to 0 users.
    ad.action = action
    if slot is not None and ad.action_slot != slot:
        ad.action_slot = slot
    ad.action_blend_type = settings.get("blend_type", strip.blend_type)
    ad.action_extrapolation = settings.get("extrapolation", strip.extrapolation)
    if "influence" in settings:
        ad.action_influence = settings["influence"]
    track.strips.remove(strip)
    if len(track.strips) == 0:
        ad.nla_tracks.remove(track)
    return True


def new_track_above(obj, below, name: str):
    """A new track directly above ``below`` (at the top without one)."""
    ad = obj.animation_data
    track = ad.nla_tracks.new(prev=below) if below is not None else ad.nla_tracks.new()
    track.name = name
    return track


def keyed_paths(obj) -> set:
    """Data paths the user's own animation of ``obj`` keys: its active action and unmuted NLA strips,
    our own result and next motion left out."""
    ad = obj.animation_data
    if ad is None:
        return set()
    own_actions = [s.action for s in own_strips(obj)]
    actions = []
    if ad.action is not None:
        actions.append(ad.action)
    for t in ad.nla_tracks:
        if t.mute:
            continue
        for s in t.strips:
            if s.action is not None and not s.mute and all(s.action != a for a in own_actions):
                actions.append(s.action)
    paths = set()
    for a in actions:
        for fc in action_io.iter_fcurves(a):
            paths.add(fc.data_path)
    return paths


TRANSFORMS = ("location", "rotation_euler", "rotation_quaternion", "rotation_axis_angle", "scale")


def object_rest(obj) -> dict:
    """The object's own transform channels now (recorded before its first bake)."""
    return {c: [float(v) for v in getattr(obj, c)] for c in TRANSFORMS}


def recorded_rest(obj):
    e = entry(obj, "result")
    rest = e.get("rest") if e is not None else None
    return {c: list(rest[c]) for c in rest} if rest is not None else None


def put_back_rest(obj, rest) -> None:
    """Object channels the user's animation does not key go back to where they were before the first bake
    (a dynamic prop the bake keyed stays toppled otherwise, and the next run would start from there)."""
    if not rest:
        return
    keyed = keyed_paths(obj)
    for c, value in rest.items():
        if c not in keyed:
            setattr(obj, c, value)


def _mute_targets(obj) -> list:
    """What to mute to silence our strips: the whole track where only ours are on it (a muted strip still
    makes Blender's NLA reset the channels it keys to their defaults), else just our strips."""
    out = []
    for strip in own_strips(obj):
        track = next((t for t in obj.animation_data.nla_tracks if any(s == strip for s in t.strips)), None)
        if track is not None and all(s in own_strips(obj) for s in track.strips):
            if all(t is not track for t in out):
                out.append(track)
        else:
            out.append(strip)
    return out


def mute_own(objects) -> list:
    """Silence our result and next-motion strips; returns what to hand to ``unmute``."""
    done = [(t, t.mute) for obj in objects for t in _mute_targets(obj)]
    for t, _ in done:
        t.mute = True
    return done


def unmute(done: list) -> None:
    for t, was in done:
        t.mute = was
