"""Export MJCF: write the humanoid Simulate Range would build, for MuJoCo's own tools."""

import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from ..addon import runner
from ..sim.errors import StuntDoubleError
from .simulate import check_editable, invoke_file_browser, poll_active_object, requested_output_path


class STUNT_DOUBLE_OT_export_mjcf(bpy.types.Operator, ExportHelper):
    """Write the MuJoCo humanoid (MJCF XML) that Simulate Range would build for the active \
armature, e.g. to inspect it in MuJoCo's viewer"""

    bl_idname = "stunt_double.export_mjcf"
    bl_label = "Export MJCF"
    bl_options = {'REGISTER'}

    filename_ext = ".xml"
    filepath: StringProperty(
        name="File Path",
        description="Where to write the MJCF file",
        maxlen=1024, subtype='FILE_PATH',
    )
    filter_glob: StringProperty(default="*.xml", options={'HIDDEN'}, maxlen=255)

    @classmethod
    def poll(cls, context):
        return poll_active_object(cls, context)

    def invoke(self, context, event):
        return invoke_file_browser(self, context, event, "_humanoid")

    def execute(self, context):
        obj = context.active_object
        path = requested_output_path(self, "the MJCF file")
        if path is None:
            return {'CANCELLED'}
        folder = os.path.dirname(path) or "."
        if not os.path.isdir(folder):
            self.report({'ERROR'}, f"cannot write {path}: the folder {folder} does not exist")
            return {'CANCELLED'}
        try:
            check_editable(obj)
            props = obj.stunt_double
            start, end = runner.resolve_range(context.scene, props)
            runner.export_mjcf(context.scene, obj, start, end, runner.settings_from_props(props), path)
        except StuntDoubleError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        except OSError as ex:
            self.report({'ERROR'}, f"cannot write {path}: {ex.strerror or ex}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported the humanoid of '{obj.name}' (frames {start}-{end}) to {path}")
        return {'FINISHED'}


CLASSES = (STUNT_DOUBLE_OT_export_mjcf,)
