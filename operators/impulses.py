"""Add and remove impulse events on the active armature (``stunt_double.impulses``)."""
from __future__ import annotations

import bpy
from bpy.props import IntProperty

from .simulate import poll_active_object


def _armature(context):
    obj = getattr(context, "active_object", None)
    return obj if obj is not None and obj.type == 'ARMATURE' else None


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
        if _armature(context) is not None:
            return True
        poll_active_object(cls, context)
        if hasattr(cls, "poll_message_set"):
            cls.poll_message_set("Select the armature that receives the hit")
        return False

    def execute(self, context):
        obj = _armature(context)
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
        obj = _armature(context)
        return obj is not None and len(obj.stunt_double.impulses) > 0

    def execute(self, context):
        props = _armature(context).stunt_double
        index = props.impulses_index if self.index < 0 else self.index
        if not 0 <= index < len(props.impulses):
            self.report({'ERROR'}, f"there is no impulse {index}")
            return {'CANCELLED'}
        props.impulses.remove(index)
        props.impulses_index = max(0, min(index, len(props.impulses) - 1))
        return {'FINISHED'}


CLASSES = (STUNT_DOUBLE_OT_impulse_add, STUNT_DOUBLE_OT_impulse_remove)
