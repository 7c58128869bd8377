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


def restore(scene, snap: list) -> None:
    import bpy
    for name, own, bones in snap:
        obj = bpy.data.objects.get(name)
        if obj is None:
            continue
        for channel, value in own.items():
            if not np.array_equal(np.array(getattr(obj, channel), dtype=np.float32), value):
                setattr(obj, channel, value.tolist())
        if bones is not None and obj.pose is not None and len(obj.pose.bones) * 3 == len(bones["location"]):
            now = _read(obj.pose.bones, len(obj.pose.bones))
            for channel, value in bones.items():
                if not np.array_equal(now[channel], value):
                    obj.pose.bones.foreach_set(channel, value)
            obj.update_tag()


@contextmanager
def kept(scene):
    snap = snapshot(scene)
    try:
        yield
    finally:
        restore(scene, snap)
