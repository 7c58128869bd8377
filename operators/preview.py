"""Render Preview: a Workbench contact sheet of the capture against the simulation (``addon.preview``)."""


import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..addon import pending, preview
from ..sim.errors import StuntDoubleError
from .simulate import check_editable, invoke_file_browser, poll_active_object, requested_output_path


class STUNT_DOUBLE_OT_render_preview(bpy.types.Operator, ExportHelper):
    """Render evenly spaced frames of the baked range with Workbench into a PNG contact sheet: the \
capture (blue, left) beside the simulation (orange, right) in every cell, with the colliders, seen across the \
action. The scene is left unchanged"""

    bl_idname = "stunt_double.render_preview"
    bl_label = "Render Preview"
    bl_options = {'REGISTER'}

    filename_ext = ".png"
    filepath: StringProperty(
        name="File Path", description="Where to write the contact sheet (PNG)",
        maxlen=1024, subtype='FILE_PATH',
    )
    filter_glob: StringProperty(default="*.png", options={'HIDDEN'}, maxlen=255)
    frames: IntProperty(
        name="Frames", description="Number of evenly spaced frames of the baked range",
        default=8, min=1, max=64,
    )
    resolution_x: IntProperty(name="Width", description="Width of each frame in pixels",
                              default=1280, min=16, max=7680)
    resolution_y: IntProperty(name="Height", description="Height of each frame in pixels",
                              default=720, min=16, max=4320)
    columns: IntProperty(name="Columns", description="Frames per row of the sheet", default=4, min=1, max=16)
    fit_height: BoolProperty(name="Fit Height",
                             description="Make each frame only as tall as the action needs (a long, low action "
                                         "such as a car throw then fills the frame instead of empty sky)",
                             default=False)

    @classmethod
    def poll(cls, context):
        return poll_active_object(cls, context)

    def invoke(self, context, event):
        view = getattr(context.scene, "stunt_double_view", None)
        if view is not None and not self.properties.is_property_set("frames"):
            self.frames = view.preview_frames
        return invoke_file_browser(self, context, event, "_preview")

    def execute(self, context):
        obj = context.active_object
        path = requested_output_path(self, "the preview")
        if path is None:
            return {'CANCELLED'}
        try:
            check_editable(obj)
            with pending.kept(context.scene):  # the render steps frames: un-keyed edits are put back
                result = preview.render_contact_sheet(context.scene, obj, path, frames=self.frames,
                                                      resolution=(self.resolution_x, self.resolution_y),
                                                      columns=self.columns, fit_height=self.fit_height)
        except StuntDoubleError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        except OSError as ex:
            self.report({'ERROR'}, f"cannot write {path}: {ex.strerror or ex}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Preview of {len(result.frames)} frames written to {result.filepath} "
                              f"in {result.seconds:.1f} s")
        return {'FINISHED'}


CLASSES = (STUNT_DOUBLE_OT_render_preview,)
