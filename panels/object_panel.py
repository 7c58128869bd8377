"""Properties editor > Object tab: the "Stunt Double" collider panel for mesh objects."""
from __future__ import annotations

import bpy


class STUNT_DOUBLE_PT_collider(bpy.types.Panel):
    bl_idname = "STUNT_DOUBLE_PT_collider"
    bl_label = "Stunt Double"
    bl_space_type = 'PROPERTIES'
    bl_region_type = 'WINDOW'
    bl_context = "object"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        obj = getattr(context, "object", None)
        return obj is not None and obj.type == 'MESH' and hasattr(obj, "stunt_double_collider")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        try:
            _draw(layout, context)
        except Exception as ex:  # never blank the panel
            layout.label(text=f"Stunt Double: {ex}", icon='ERROR')


def _draw(layout, context) -> None:
    obj = context.object
    props = obj.stunt_double_collider
    layout.prop(props, "role")
    if props.role == 'NONE':
        layout.label(text="Not part of Stunt Double simulations", icon='INFO')
        return
    layout.prop(props, "shape")
    col = layout.column()
    col.active = props.role == 'DYNAMIC'
    col.prop(props, "mass", text="Mass (kg)")
    layout.prop(props, "friction")
    if props.role == 'KINEMATIC' and obj.animation_data is None and obj.parent is None:
        layout.label(text="Animate it: a kinematic collider follows its animation", icon='ERROR')
    if props.role == 'DYNAMIC' and obj.stunt_double.has_result:
        layout.label(text="Simulated motion baked on its \"Stunt Double\" track", icon='NLA')
    scene = getattr(context.scene, "stunt_double_scene", None)
    if scene is not None:
        layout.prop(scene, "ground")


CLASSES = (STUNT_DOUBLE_PT_collider,)
