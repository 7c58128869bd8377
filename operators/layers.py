"""Add, remove and reorder controller layers on the active armature (``stunt_double.layers``)."""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty

from .simulate import active_armature, poll_armature


class STUNT_DOUBLE_OT_layer_add(bpy.types.Operator):
    """Add a controller layer; the first one follows the evaluated animation, later ones an action to pick"""

    bl_idname = "stunt_double.layer_add"
    bl_label = "Add Controller Layer"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return poll_armature(cls, context, "Select the armature whose controllers you want to layer")

    def execute(self, context):
        props = active_armature(context).stunt_double
        layer = props.layers.add()
        if len(props.layers) == 1:
            layer.name, layer.source = "Animation", 'EVALUATED'
        else:
            layer.name, layer.source = f"Layer {len(props.layers)}", 'ACTION'
        props.layers_index = len(props.layers) - 1
        return {'FINISHED'}


class STUNT_DOUBLE_OT_layer_remove(bpy.types.Operator):
    """Remove the selected controller layer"""

    bl_idname = "stunt_double.layer_remove"
    bl_label = "Remove Controller Layer"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        obj = active_armature(context)
        return obj is not None and len(obj.stunt_double.layers) > 0

    def execute(self, context):
        props = active_armature(context).stunt_double
        index = props.layers_index
        if not 0 <= index < len(props.layers):
            self.report({'ERROR'}, f"there is no controller layer {index}")
            return {'CANCELLED'}
        props.layers.remove(index)
        props.layers_index = max(0, min(index, len(props.layers) - 1))
        return {'FINISHED'}


class STUNT_DOUBLE_OT_layer_move(bpy.types.Operator):
    """Move the selected controller layer up or down the stack"""

    bl_idname = "stunt_double.layer_move"
    bl_label = "Move Controller Layer"
    bl_options = {'REGISTER', 'UNDO'}

    direction: EnumProperty(name="Direction",
                            items=(('UP', "Up", "Towards the top"), ('DOWN', "Down", "Towards the bottom")),
                            default='UP', options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        obj = active_armature(context)
        return obj is not None and len(obj.stunt_double.layers) > 1

    def execute(self, context):
        props = active_armature(context).stunt_double
        index = props.layers_index
        target = index - 1 if self.direction == 'UP' else index + 1
        if not (0 <= index < len(props.layers) and 0 <= target < len(props.layers)):
            return {'CANCELLED'}
        props.layers.move(index, target)
        props.layers_index = target
        return {'FINISHED'}


CLASSES = (STUNT_DOUBLE_OT_layer_add, STUNT_DOUBLE_OT_layer_remove, STUNT_DOUBLE_OT_layer_move)
