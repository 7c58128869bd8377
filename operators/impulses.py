"""Add and remove impulse events on the active armature (``stunt_double.impulses``)."""
from __future__ import annotations

import bpy
from bpy.props import IntProperty

from .simulate import active_armature, poll_armature


def _default_bone(obj) -> str:
    """The active bone if there is one, else a head or chest bone, else the first bone with a parent."""
    active = obj.data.bones.active
    if active is not None:
        return active.name
    for key in ("head", "chest", "spine"):
        for b in obj.data.bones:
            if key in b.name.lower():
                return b.name
    for b in obj.data.bones:
        if b.parent is not None:
            return b.name
    return obj.data.bones[0].name if len(obj.data.bones) else ""


class STUNT_DOUBLE_OT_impulse_add(bpy.types.Operator):
    """Add an impulse event at the current frame on the active (or a head/chest) bone"""

    bl_idname = "stunt_double.impulse_add"
    bl_label = "Add Impulse"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return poll_armature(cls, context, "Select the armature that receives the hit")

    def execute(self, context):
        obj = active_armature(context)
        props = obj.stunt_double
        item = props.impulses.add()
        item.frame = float(context.scene.frame_current)
        item.bone = _default_bone(obj)
        props.impulses_index = len(props.impulses) - 1
        self.report({'INFO'}, f"Impulse of {item.magnitude:g} N*s on '{item.bone}' at frame {item.frame:g}")
        return {'FINISHED'}


class STUNT_DOUBLE_OT_impulse_remove(bpy.types.Operator):
    """Remove the selected impulse event"""

    bl_idname = "stunt_double.impulse_remove"
    bl_label = "Remove Impulse"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", description="Impulse to remove (-1: the selected one)", default=-1,
                       options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        obj = active_armature(context)
        return obj is not None and len(obj.stunt_double.impulses) > 0

    def execute(self, context):
        props = active_armature(context).stunt_double
        index = props.impulses_index if self.index < 0 else self.index
        if not 0 <= index < len(props.impulses):
            self.report({'ERROR'}, f"there is no impulse {index}")
            return {'CANCELLED'}
        props.impulses.remove(index)
        props.impulses_index = max(0, min(index, len(props.impulses) - 1))
        return {'FINISHED'}


CLASSES = (STUNT_DOUBLE_OT_impulse_add, STUNT_DOUBLE_OT_impulse_remove)
