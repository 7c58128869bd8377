"""3D viewport sidebar tab "Stunt Double": settings, actions and the last run.

Drawing never raises: anything unexpected is shown as a label instead of
breaking the sidebar.
"""
from __future__ import annotations

import textwrap

import bpy

from ..addon import runner
from ..addon.properties import PART_GROUPS, PART_LABELS
from ..operators.bone_parts import STUNT_DOUBLE_OT_refresh_bone_parts, auto_part
from ..operators.clear import STUNT_DOUBLE_OT_clear
from ..operators.export_mjcf import STUNT_DOUBLE_OT_export_mjcf
from ..operators.simulate import STUNT_DOUBLE_OT_simulate_range, active_armature


def _safe_draw(layout, draw, *args) -> None:
    try:
        draw(layout, *args)
    except Exception as ex:  # a broken draw would blank the whole tab
        layout.label(text=f"Stunt Double: {ex}", icon='ERROR')


def _range_text(scene, props) -> str:
    start, end = runner.resolve_range(scene, props)
    source = "preview range" if scene.use_preview_range else "scene range"
    return f"Frames {start} - {end} ({source})"


class _SidebarPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Stunt Double"


class _ArmatureSubPanel(_SidebarPanel):
    """A closed-by-default section under the main panel, shown while an armature is active."""

    bl_parent_id = "STUNT_DOUBLE_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return active_armature(context) is not None


class STUNT_DOUBLE_PT_main(_SidebarPanel, bpy.types.Panel):
    bl_idname = "STUNT_DOUBLE_PT_main"
    bl_label = "Stunt Double"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = True  # keyframe dots: the gains are animatable
        _safe_draw(layout, _draw_main, context)


def _draw_main(layout, context) -> None:
    obj = getattr(context, "active_object", None)
    if obj is None:
        layout.label(text="No active object", icon='INFO')
        layout.label(text="Select the armature carrying the capture")
        return
    if obj.type != 'ARMATURE':
        layout.label(text=f"'{obj.name}' is not an armature", icon='INFO')
        layout.label(text="Select the armature carrying the capture")
        if obj.stunt_double.has_result:
            layout.operator(STUNT_DOUBLE_OT_clear.bl_idname, text="Clear", icon='X')
        return

    props = obj.stunt_double
    layout.label(text=obj.name, icon='ARMATURE_DATA')

    col = layout.column(heading="Range", align=True)
    col.prop(props, "use_custom_range")
    if props.use_custom_range:
        col.prop(props, "frame_start")
        col.prop(props, "frame_end")
    else:
        row = layout.row()
        row.alignment = 'RIGHT'
        row.label(text=_range_text(context.scene, props))

    layout.separator()
    layout.prop(props, "body_mass", text="Body Mass (kg)")

    layout.separator()
    row = layout.row()
    row.use_property_split = False
    row.prop(props, "gain_mode", expand=True)
    adaptive = props.gain_mode == 'ADAPTIVE'
    col = layout.column(align=True)
    if adaptive:
        col.prop(props, "settling_time", text="Settling Time (s)")
    else:
        col.prop(props, "joint_stiffness", text="Joint Stiffness (Hz)")
        col.prop(props, "joint_damping", text="Damping Ratio")
    layout.prop(props, "joint_strength", text="Strength")

    col = layout.column(align=True)
    col.prop(props, "use_root_actuator")
    sub = col.column(align=True)
    sub.active = props.use_root_actuator
    if adaptive:
        sub.prop(props, "root_settling_time", text="Root Settling (s)")
    else:
        sub.prop(props, "root_stiffness", text="Root Stiffness (Hz)")
        sub.prop(props, "root_damping", text="Damping Ratio")
    sub.prop(props, "root_strength", text="Root Strength")
    sub.prop(props, "root_release", text="Release")
    release = sub.column(align=True)
    release.active = props.use_root_actuator and props.root_release == 'AUTO'
    release.prop(props, "release_force", text="Impact (body weights)")
    release.prop(props, "release_distance", text="Distance")
    release.prop(props, "release_tilt", text="Tilt (deg)")
    sub.prop(props, "settle_time", text="Settle After (s)")

    col = layout.column(align=True)
    col.prop(props, "recover_frames", text="Recover (frames)")
    col = layout.column(align=True)
    col.prop(props, "blend_in", text="Blend In (frames)")
    col.prop(props, "blend_out", text="Out")

    # "Advanced" as a collapsible sub-panel whose open state is props.show_advanced.
    if hasattr(layout, "panel_prop"):  # Blender 4.1+ layout panels
        header, body = layout.panel_prop(props, "show_advanced")
        header.label(text="Advanced")
    else:
        box = layout.box()
        box.prop(props, "show_advanced", emboss=False,
                 icon='TRIA_DOWN' if props.show_advanced else 'TRIA_RIGHT')
        body = box if props.show_advanced else None
    if body is not None:
        body.prop(props, "friction")
        body.prop(props, "limb_collisions")
        if hasattr(obj.data, "collections"):
            body.prop_search(props, "body_collection", obj.data, "collections")

    layout.separator()
    col = layout.column()
    col.use_property_split = False
    row = col.row()
    row.scale_y = 1.6
    row.operator(STUNT_DOUBLE_OT_simulate_range.bl_idname, text="Simulate Range", icon='PHYSICS')
    row = col.row(align=True)
    row.operator(STUNT_DOUBLE_OT_clear.bl_idname, text="Clear", icon='X')
    row.operator(STUNT_DOUBLE_OT_export_mjcf.bl_idname, text="Export MJCF", icon='EXPORT')


class STUNT_DOUBLE_UL_bone_parts(bpy.types.UIList):
    """Deform bones with their body-part assignment and, for Auto, the part recognised from the name."""

    bl_idname = "STUNT_DOUBLE_UL_bone_parts"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        try:
            row = layout.row(align=True)
            row.label(text=item.name, icon='BONE_DATA')
            hint = _auto_label(item.name)
            sub = row.row(align=True)
            sub.active = item.part == 'AUTO'
            sub.label(text=hint)
            row.prop(item, "part", text="")
        except Exception as ex:  # never break the list
            layout.label(text=f"{ex}", icon='ERROR')


def _auto_label(bone_name: str) -> str:
    """The part recognised from the bone's name, as shown next to its Auto entry."""
    try:
        group = auto_part(bone_name)
    except Exception:
        group = None
    if group is None:
        return "auto: from topology"
    return "auto: " + PART_LABELS[PART_GROUPS.index(group)]


class STUNT_DOUBLE_PT_body_parts(_ArmatureSubPanel, bpy.types.Panel):
    bl_idname = "STUNT_DOUBLE_PT_body_parts"
    bl_label = "Body Parts"

    def draw(self, context):
        _safe_draw(self.layout, _draw_body_parts, context)


def _draw_body_parts(layout, context) -> None:
    obj = active_armature(context)
    if obj is None:
        return
    props = obj.stunt_double
    adaptive = props.gain_mode == 'ADAPTIVE'

    # label | strength | settling-time override (0 = the global settling time)
    col = layout.column(align=True)
    split = col.split(factor=0.34)
    split.label(text="Part")
    row = split.row(align=True)
    row.label(text="Strength")
    row.label(text="Settling (s)" if adaptive else "Settling (Adaptive)")
    for i, label in enumerate(PART_LABELS):
        split = col.split(factor=0.34, align=True)
        split.label(text=label)
        row = split.row(align=True)
        row.prop(props, "part_strength", index=i, text="")
        sub = row.row(align=True)
        sub.active = adaptive
        sub.prop(props, "part_settling_time", index=i, text="")
    if adaptive:
        note = layout.row()
        note.alignment = 'RIGHT'
        note.label(text=f"Settling 0 = auto ({props.settling_time:.3g} s)")

    # Per-bone assignments, collapsible; open state is props.show_bone_parts.
    if hasattr(layout, "panel_prop"):  # Blender 4.1+ layout panels
        header, body = layout.panel_prop(props, "show_bone_parts")
        header.label(text=f"Bone Assignments ({len(props.bone_parts)})")
    else:
        box = layout.box()
        box.prop(props, "show_bone_parts", emboss=False,
                 text=f"Bone Assignments ({len(props.bone_parts)})",
                 icon='TRIA_DOWN' if props.show_bone_parts else 'TRIA_RIGHT')
        body = box if props.show_bone_parts else None
    if body is None:
        return
    if len(props.bone_parts) == 0:
        body.label(text="No bones listed yet: Refresh lists the deform bones", icon='INFO')
    else:
        body.template_list(STUNT_DOUBLE_UL_bone_parts.bl_idname, "", props, "bone_parts",
                           props, "bone_parts_index", rows=6)
    body.operator(STUNT_DOUBLE_OT_refresh_bone_parts.bl_idname, text="Refresh", icon='FILE_REFRESH')


class STUNT_DOUBLE_PT_last_run(_SidebarPanel, bpy.types.Panel):
    bl_idname = "STUNT_DOUBLE_PT_last_run"
    bl_label = "Last Run"
    bl_parent_id = "STUNT_DOUBLE_PT_main"

    @classmethod
    def poll(cls, context):
        obj = active_armature(context)
        return obj is not None and obj.stunt_double.has_result

    def draw(self, context):
        _safe_draw(self.layout, _draw_last_run, context)


def _draw_last_run(layout, context) -> None:
    obj = active_armature(context)
    if obj is None:
        return
    props = obj.stunt_double
    col = layout.column(align=True)
    col.label(text=f"Frames {props.last_range[0]} - {props.last_range[1]}", icon='PREVIEW_RANGE')
    col.label(text=f"Mean tracking error: {props.last_mean_error:.1f} mm")
    col.label(text=f"Max tracking error: {props.last_max_error:.1f} mm")
    col.label(text=f"Time taken: {props.last_seconds:.2f} s", icon='TIME')
    for note in filter(None, getattr(props, "last_notes", "").split("\n")):
        box = layout.box().column(align=True)
        for k, line in enumerate(textwrap.wrap(note[:1].upper() + note[1:], 48)):
            box.label(text=line, icon='INFO' if k == 0 else 'BLANK1')


class STUNT_DOUBLE_UL_impulses(bpy.types.UIList):
    """Impulse events: frame, bone and magnitude."""

    bl_idname = "STUNT_DOUBLE_UL_impulses"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        try:
            row = layout.row(align=True)
            row.label(text=f"{item.frame:g}", icon='FORCE_FORCE')
            row.label(text=item.bone or "(no bone)", icon='BONE_DATA')
            row.label(text=f"{item.magnitude:g} N*s")
        except Exception as ex:  # never break the list
            layout.label(text=f"{ex}", icon='ERROR')


class STUNT_DOUBLE_PT_impulses(_ArmatureSubPanel, bpy.types.Panel):
    bl_idname = "STUNT_DOUBLE_PT_impulses"
    bl_label = "Impulses"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        _safe_draw(layout, _draw_impulses, context)


def _draw_impulses(layout, context) -> None:
    from ..addon import scene_colliders
    obj = active_armature(context)
    if obj is None:
        return
    props = obj.stunt_double
    layout.prop(props, "enabled")
    layout.prop(props, "impact_scale")
    scene_props = getattr(context.scene, "stunt_double_scene", None)
    if scene_props is not None:
        layout.prop(scene_props, "ground")
    others = [o.name for o in context.scene.objects
              if o.type == 'ARMATURE' and o is not obj and o.stunt_double.enabled]
    colliders = scene_colliders.collider_objects(context.scene)
    if others or colliders:
        row = layout.row()
        row.alignment = 'RIGHT'
        row.label(text=f"Scene: {len(others) + 1} figure(s), {len(colliders)} collider(s)", icon='SCENE_DATA')
    row = layout.row()
    row.template_list(STUNT_DOUBLE_UL_impulses.bl_idname, "", props, "impulses", props, "impulses_index", rows=3)
    col = row.column(align=True)
    col.operator("stunt_double.impulse_add", text="", icon='ADD')
    col.operator("stunt_double.impulse_remove", text="", icon='REMOVE')
    if 0 <= props.impulses_index < len(props.impulses):
        item = props.impulses[props.impulses_index]
        col = layout.column(align=True)
        col.prop(item, "frame")
        col.prop_search(item, "bone", obj.data, "bones")
        col.prop(item, "magnitude", text="Magnitude (N*s)")
        col.prop(item, "direction_object")
        sub = col.column(align=True)
        sub.active = item.direction_object is None
        sub.prop(item, "direction")


class STUNT_DOUBLE_UL_layers(bpy.types.UIList):
    """Controller layers: name, source and weight."""

    bl_idname = "STUNT_DOUBLE_UL_layers"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        try:
            row = layout.row(align=True)
            row.prop(item, "name", text="", emboss=False, icon='NLA')
            source = (item.action.name if item.action else "(no action)") if item.source == 'ACTION' else "Evaluated"
            row.label(text=source)
            row.prop(item, "weight", text="")
            row.prop(item, "mute", text="", icon='HIDE_ON' if item.mute else 'HIDE_OFF', emboss=False)
        except Exception as ex:  # never break the list
            layout.label(text=f"{ex}", icon='ERROR')


class STUNT_DOUBLE_PT_layers(_ArmatureSubPanel, bpy.types.Panel):
    bl_idname = "STUNT_DOUBLE_PT_layers"
    bl_label = "Controller Layers"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = True  # layer weights are animatable
        _safe_draw(layout, _draw_layers, context)


def _draw_layers(layout, context) -> None:
    obj = active_armature(context)
    if obj is None:
        return
    props = obj.stunt_double
    row = layout.row()
    row.template_list(STUNT_DOUBLE_UL_layers.bl_idname, "", props, "layers", props, "layers_index", rows=3)
    col = row.column(align=True)
    col.operator("stunt_double.layer_add", text="", icon='ADD')
    col.operator("stunt_double.layer_remove", text="", icon='REMOVE')
    col.separator()
    col.operator("stunt_double.layer_move", text="", icon='TRIA_UP').direction = 'UP'
    col.operator("stunt_double.layer_move", text="", icon='TRIA_DOWN').direction = 'DOWN'
    if not props.layers:
        layout.label(text="No layers: the figure tracks its animation", icon='INFO')
    elif 0 <= props.layers_index < len(props.layers):
        item = props.layers[props.layers_index]
        col = layout.column()
        col.prop(item, "source")
        if item.source == 'ACTION':
            col.prop(item, "action")
        col.prop(item, "weight")
        col.prop(item, "gain_scale")
        col.prop(item, "frame_offset")
        col.prop(item, "speed")
        col.prop(item, "drives_root")
        grid = col.column(heading="Body Parts")
        grid.prop(item, "parts")
        if hasattr(obj.data, "collections"):
            col.prop_search(item, "bone_collection", obj.data, "collections")
    layout.separator()
    col = layout.column()
    col.prop(props, "end_target")
    if props.end_target == 'NEXT_MOTION':
        col.prop(props, "next_action")
        col.prop(props, "next_frame")
        col.prop(props, "recover_frames", text="Hand-off Frames")


CLASSES = (STUNT_DOUBLE_UL_bone_parts, STUNT_DOUBLE_PT_main, STUNT_DOUBLE_PT_body_parts, STUNT_DOUBLE_PT_last_run,
           STUNT_DOUBLE_UL_impulses, STUNT_DOUBLE_PT_impulses, STUNT_DOUBLE_UL_layers, STUNT_DOUBLE_PT_layers)
