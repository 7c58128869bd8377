"""Sidebar sub-panel "View": the capture ghost overlay and the rendered preview."""
from __future__ import annotations

import bpy

from ..addon import bake
from ..operators.preview import STUNT_DOUBLE_OT_render_preview


class STUNT_DOUBLE_PT_view(bpy.types.Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Stunt Double"
    bl_idname = "STUNT_DOUBLE_PT_view"
    bl_label = "View"
    bl_parent_id = "STUNT_DOUBLE_PT_main"

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "stunt_double_view", None) is not None

    def draw(self, context):
        layout = self.layout
        try:
            draw_view(layout, context)
        except Exception as ex:  # never blank the tab
            layout.label(text=f"Stunt Double: {ex}", icon='ERROR')


def draw_view(layout, context) -> None:
    view = context.scene.stunt_double_view
    layout.use_property_split = True
    layout.use_property_decorate = False
    layout.prop(view, "show_ghost")
    col = layout.column(align=True)
    col.active = view.show_ghost
    col.prop(view, "ghost_offset", text="Offset")
    col.prop(view, "error_scale")
    col.prop(view, "line_width")
    layout.separator()
    obj = getattr(context, "active_object", None)
    baked = obj is not None and obj.type == 'ARMATURE' and bake.find_track(obj) is not None
    layout.prop(view, "preview_frames", text="Preview Frames")
    row = layout.row()
    row.enabled = baked
    op = row.operator(STUNT_DOUBLE_OT_render_preview.bl_idname, text="Render Preview", icon='RENDER_STILL')
    op.frames = view.preview_frames


CLASSES = (STUNT_DOUBLE_PT_view,)
