"""Operators: thin wrappers over addon/ functions."""
from __future__ import annotations

import bpy

from . import bone_parts, clear, export_mjcf, simulate
from . import preview  # issue 6: Render Preview
from . import impulses  # issue 4: impulse events
from . import layers  # issue 5: controller layers

CLASSES = (*simulate.CLASSES, *clear.CLASSES, *export_mjcf.CLASSES, *bone_parts.CLASSES,
           *preview.CLASSES, *impulses.CLASSES, *layers.CLASSES)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
