"""Sidebar panels."""
from __future__ import annotations

import bpy

from . import sidebar
from . import view  # issue 6: ghost overlay and preview sub-panel
from . import object_panel  # issue 4: collider panel

CLASSES = (*sidebar.CLASSES, *view.CLASSES, *object_panel.CLASSES)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
