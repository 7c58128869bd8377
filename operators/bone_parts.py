"""Refresh Body Parts: one ``Object.stunt_double.bone_parts`` entry per deform bone.

Entries keep the user's assignment by bone name; bones that no longer exist
lose theirs. The recognised part shown next to each entry comes from
``auto_part`` (the bone's name only; the simulation also uses the topology).
"""

import bpy

from ..sim.body_parts import BonePart, parse_name
from .simulate import poll_active_object


def auto_part(bone_name: str):
    """The body part (a ``sim.body_parts.GROUPS`` name) recognised from the name, or None."""
    segment, side, _ = parse_name(bone_name)
    if segment is None:
        return None
    return BonePart(segment, side).group


def refresh(obj) -> tuple[int, int, int]:
    """Rebuild ``obj.stunt_double.bone_parts`` in bone order; (entries, kept overrides, removed)."""
    props = obj.stunt_double
    old = {item.name: item.part for item in props.bone_parts}
    bones = [b.name for b in obj.data.bones if b.use_deform]
    props.bone_parts.clear()
    kept = 0
    for name in bones:
        item = props.bone_parts.add()
        item.name = name
        part = old.get(name, 'AUTO')
        item.part = part
        kept += part != 'AUTO'
    present = set(bones)
    removed = sum(1 for name, part in old.items() if part != 'AUTO' and name not in present)
    props.bone_parts_index = min(props.bone_parts_index, max(len(bones) - 1, 0))
    return len(bones), kept, removed


class STUNT_DOUBLE_OT_refresh_bone_parts(bpy.types.Operator):
    """List the active armature's deform bones for body-part assignment, keeping the assignments \
already made and dropping those of bones that no longer exist"""

    bl_idname = "stunt_double.refresh_bone_parts"
    bl_label = "Refresh Body Parts"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return poll_active_object(cls, context)

    def execute(self, context):
        obj = context.active_object
        if obj.type != 'ARMATURE':
            self.report({'ERROR'}, f"'{obj.name}' is not an armature: select the armature that carries "
                                   "the motion capture")
            return {'CANCELLED'}
        count, kept, removed = refresh(obj)
        text = f"'{obj.name}': {count} deform bones, {kept} assigned by hand"
        if removed:
            text += f", {removed} assignment{'s' if removed != 1 else ''} of missing bones dropped"
        self.report({'INFO'}, text)
        return {'FINISHED'}


CLASSES = (STUNT_DOUBLE_OT_refresh_bone_parts,)
