"""Un-keyed edits survive whatever steps the scene's frames for us.

Blender re-evaluates the animation on every ``frame_set``, which overwrites a
pose the animator has set but not keyed yet. Sampling (``frame_set`` rigs,
impulse directions, layers, colliders), Export MJCF and Render Preview all
step frames, so ``kept(scene)`` snapshots every object's transform and every
pose bone's channels first and writes them back afterwards, on success and on
refusal alike.
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

_CHANNELS = (("location", 3), ("rotation_euler", 3), ("rotation_quaternion", 4), ("rotation_axis_angle", 4),
             ("scale", 3))


def _read(collection, n: int) -> dict:
    out = {}
    for name, size in _CHANNELS:
        buf = np.empty(n * size, dtype=np.float32)
        collection.foreach_get(name, buf)
        out[name] = buf
    return out


def snapshot(scene) -> list:
    """(object name, object channels, pose-bone channels or None) of every animated object in ``scene``."""
    snap = []
    for obj in scene.objects:
        if obj.animation_data is None and (obj.type != 'ARMATURE' or obj.pose is None):
            continue
        own = {name: np.array(getattr(obj, name), dtype=np.float32) for name, _ in _CHANNELS}
        bones = None
        if obj.type == 'ARMATURE' and obj.pose is not None:
            bones = _read(obj.pose.bones, len(obj.pose.bones))
        snap.append((obj.name, own, bones))
    return snap


def edits(snap: list) -> list:
    """What differs now from ``snap``: the un-keyed edits a re-evaluation threw away, as
    (object name, {channel: value}, {channel: (bone rows, values)})."""
    import bpy
    out = []
    for name, own, bones in snap:
        obj = bpy.data.objects.get(name)
        if obj is None:
            continue
        own_changed = {c: v for c, v in own.items()
                       if not np.array_equal(np.array(getattr(obj, c), dtype=np.float32), v)}
        bone_changed = {}
        if bones is not None and obj.pose is not None and len(obj.pose.bones) * 3 == len(bones["location"]):
            n = len(obj.pose.bones)
            now = _read(obj.pose.bones, n)
            for c, v in bones.items():
                rows = np.flatnonzero((now[c].reshape(n, -1) != v.reshape(n, -1)).any(axis=1))
                if len(rows):
                    bone_changed[c] = (rows, v.reshape(n, -1)[rows])
        if own_changed or bone_changed:
            out.append((name, own_changed, bone_changed))
    return out


def apply(changes: list) -> None:
    """Write ``edits`` back: only the channels (and bones) the user had changed."""
    import bpy
    for name, own, bones in changes:
        obj = bpy.data.objects.get(name)
        if obj is None:
            continue
        for c, v in own.items():
            setattr(obj, c, v.tolist())
        if bones and obj.pose is not None:
            n = len(obj.pose.bones)
            now = _read(obj.pose.bones, n)
            for c, (rows, values) in bones.items():
                if rows.max() >= n:
                    continue
                arr = now[c].reshape(n, -1)
                arr[rows] = values
                obj.pose.bones.foreach_set(c, arr.ravel())
            obj.update_tag()


@contextmanager
def kept(scene, into: list | None = None):
    """Put back the un-keyed edits that stepping frames inside the block threw away; ``into`` receives them
    (to put back again with ``settled`` after the NLA changed)."""
    snap = snapshot(scene)
    try:
        yield
    finally:
        changes = edits(snap)
        apply(changes)
        if into is not None:
            into.extend(changes)


def settled(scene, changes: list) -> None:
    """Let Blender re-evaluate the changed NLA now, then put ``changes`` back on top (a later update of its
    own would otherwise overwrite them)."""
    import bpy
    if not changes:
        return
    if bpy.context.scene == scene and bpy.context.view_layer is not None:
        bpy.context.view_layer.update()
    apply(changes)
