"""Simulate Range: run the physics double over the frame range and bake it onto the NLA.

From the UI the operator is modal: the simulation advances in ~30 ms slices on a
timer, the progress shows in the cursor, the status bar and the area header, and
Esc / right-click cancels with the scene untouched. In background mode, or when
``execute()`` is called directly (scripts, redo), it runs synchronously.
All the work is in ``addon.runner``; this module only schedules and reports.
"""

import logging
import time

import bpy
from bpy.props import IntProperty

from ..addon import runner
from ..sim.errors import StuntDoubleError

log = logging.getLogger(__package__)

# Work per timer tick: steps run in small chunks until the slice is used up.
_SLICE_SECONDS = 0.03
_CHUNK = 5
_TIMER_INTERVAL = 0.01

# Events the modal lets through so the viewport stays navigable; everything
# else is swallowed so the scene cannot be edited under the running job.
_PASS_THROUGH = frozenset({
    'MOUSEMOVE', 'INBETWEEN_MOUSEMOVE', 'MIDDLEMOUSE', 'WHEELUPMOUSE', 'WHEELDOWNMOUSE',
    'TRACKPADPAN', 'TRACKPADZOOM', 'MOUSEROTATE', 'NDOF_MOTION', 'WINDOW_DEACTIVATE',
})
_CANCEL_EVENTS = frozenset({'ESC', 'RIGHTMOUSE'})


def check_editable(obj) -> None:
    """Raise a user-facing error for states the core cannot handle (used by every operator)."""
    if obj is None:
        raise StuntDoubleError("no active object: select the armature that carries the motion capture")
    if obj.type == 'ARMATURE' and obj.mode == 'EDIT':
        raise StuntDoubleError(f"'{obj.name}' is in Edit Mode: switch to Object or Pose Mode first")
    ad = obj.animation_data
    if ad is not None and ad.use_tweak_mode:
        raise StuntDoubleError(f"the NLA of '{obj.name}' is in tweak mode: exit it first "
                               "(Tab in the NLA editor)")


def poll_active_object(cls, context) -> bool:
    if getattr(context, "active_object", None) is not None:
        return True
    if hasattr(cls, "poll_message_set"):  # Blender 3.0+
        cls.poll_message_set("Select the armature that carries the motion capture")
    return False


def active_armature(context):
    """The active object if it is an armature, else None."""
    obj = getattr(context, "active_object", None)
    return obj if obj is not None and obj.type == 'ARMATURE' else None


def poll_armature(cls, context, message: str) -> bool:
    """An armature is active; otherwise say ``message`` in the button's tooltip."""
    if active_armature(context) is not None:
        return True
    if hasattr(cls, "poll_message_set"):  # Blender 3.0+
        cls.poll_message_set(message)
    return False


def default_output_path(context, suffix: str, ext: str) -> str:
    """``<object><suffix><ext>`` beside the saved .blend (or relative, if it was never saved)."""
    import os
    folder = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else ""
    name = bpy.path.clean_name(context.active_object.name) + suffix + ext
    return os.path.join(folder, name) if folder else name


def resolve_output_path(filepath: str, ext: str) -> str:
    """Absolute path, with ``ext`` added when the user typed none."""
    import os
    path = bpy.path.abspath(filepath)
    return path if os.path.splitext(path)[1] else path + ext


def invoke_file_browser(op, context, event, suffix: str):
    """An exporter's invoke: straight to execute without a window, else the file browser at a default path."""
    from bpy_extras.io_utils import ExportHelper
    if bpy.app.background or context.window is None:
        return op.execute(context)
    if not op.filepath:
        op.filepath = default_output_path(context, suffix, op.filename_ext)
    return ExportHelper.invoke(op, context, event)


def requested_output_path(op, what: str) -> str | None:
    """The exporter's absolute output path, or None after reporting that none was given."""
    import os
    if not op.filepath:
        op.report({'ERROR'}, f"no file path given: choose where to write {what}")
        return None
    if op.filepath.startswith("//") and not bpy.data.filepath:
        op.report({'ERROR'}, f"'{op.filepath}' is relative to the .blend file, which has never been saved: save the "
                             f"file first or choose an absolute path for {what}")
        return None
    path = bpy.path.abspath(op.filepath)
    if os.path.isdir(path) or op.filepath.endswith(("/", "\\")):
        op.report({'ERROR'}, f"'{op.filepath}' is a folder: give a file name for {what}")
        return None
    return resolve_output_path(op.filepath, op.filename_ext)


def _console(message: str) -> None:
    # Progress lines only: the summary reaches the console through self.report (printed as
    # "Info: ..." in background mode), so printing it here too would duplicate it.
    if message.startswith("Stunt Double:"):
        print(message, flush=True)


class STUNT_DOUBLE_OT_simulate_range(bpy.types.Operator):
    """Simulate the active armature's motion capture with a physics humanoid and bake the result \
onto a "Stunt Double" NLA track (the capture itself is never edited; Esc cancels)"""

    bl_idname = "stunt_double.simulate_range"
    bl_label = "Simulate Range"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(
        name="Start",
        description="First frame to simulate (unset: the object's custom range, else the preview or scene range)",
        default=1, options={'SKIP_SAVE'},
    )
    frame_end: IntProperty(
        name="End",
        description="Last frame to simulate (unset: the object's custom range, else the preview or scene range)",
        default=250, options={'SKIP_SAVE'},
    )

    _job = None
    _timer = None
    _object_name = ""
    _progress_started = False
    _area = None

    @classmethod
    def poll(cls, context):
        return poll_active_object(cls, context)

    # Shared set-up ----------------------------------------------------------------------------

    def _inputs(self, context, obj):
        """(start, end, settings) for ``obj``; raises StuntDoubleError with a user-facing message."""
        check_editable(obj)
        props = obj.stunt_double
        start, end = runner.resolve_range(context.scene, props)
        if self.properties.is_property_set("frame_start"):
            start = self.frame_start
        if self.properties.is_property_set("frame_end"):
            end = self.frame_end
        settings = runner.settings_from_props(props)
        # Record the range used so the redo panel shows (and re-runs) what was simulated.
        self.frame_start, self.frame_end = start, end
        return start, end, settings

    # Synchronous ------------------------------------------------------------------------------

    def execute(self, context):
        obj = context.active_object
        try:
            start, end, settings = self._inputs(context, obj)
            summary = runner.simulate(context.scene, obj, start, end, settings, report=_console)
        except StuntDoubleError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        self.report({'INFO'}, summary.text())
        return {'FINISHED'}

    # Modal ------------------------------------------------------------------------------------

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        return self._start_modal(context)

    def _start_modal(self, context):
        obj = context.active_object
        try:
            start, end, settings = self._inputs(context, obj)
            self._job = runner.SimulationJob(context.scene, obj, start, end, settings)
        except StuntDoubleError as ex:
            self._job = None
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        self._object_name = obj.name
        self._area = context.area
        wm = context.window_manager
        self._timer = wm.event_timer_add(_TIMER_INTERVAL, window=context.window)
        wm.progress_begin(0, 100)
        self._progress_started = True
        self._show_progress(context, 0)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type in _CANCEL_EVENTS and event.value == 'PRESS':
            self._cleanup(context)
            self.report({'WARNING'}, "Simulate Range cancelled, scene unchanged")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'} if event.type in _PASS_THROUGH else {'RUNNING_MODAL'}
        if self._job is None:  # already cleaned up
            return {'CANCELLED'}

        try:
            deadline = time.perf_counter() + _SLICE_SECONDS
            more = True
            while more and time.perf_counter() < deadline:
                more = self._job.step(_CHUNK)
            if more:
                self._show_progress(context, int(self._job.progress * 100))
                return {'RUNNING_MODAL'}
            obj = bpy.data.objects.get(self._object_name)
            if obj is None:
                raise StuntDoubleError(f"'{self._object_name}' was removed during the simulation; nothing was baked")
            summary = self._job.finish(obj)
        except StuntDoubleError as ex:
            self._cleanup(context)
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        except Exception as ex:  # never leave the timer, progress cursor or status text behind
            log.exception("Simulate Range failed unexpectedly")
            self._cleanup(context)
            self.report({'ERROR'}, f"Simulate Range failed unexpectedly: {ex}")
            return {'CANCELLED'}
        self._cleanup(context)
        self.report({'INFO'}, summary.text())
        return {'FINISHED'}

    def cancel(self, context):
        # Called by Blender when it ends the modal itself (file load, window closed).
        self._cleanup(context)

    def _show_progress(self, context, pct: int) -> None:
        pct = max(0, min(100, pct))
        if self._progress_started:
            context.window_manager.progress_update(pct)
        text = f"Stunt Double: simulating '{self._object_name}' {pct}%  (Esc to cancel)"
        workspace = getattr(context, "workspace", None)
        if workspace is not None and hasattr(workspace, "status_text_set"):
            workspace.status_text_set(text)
        if self._area is not None:
            try:
                self._area.header_text_set(text)
            except ReferenceError:  # area closed meanwhile
                self._area = None

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        if self._progress_started:
            wm.progress_end()
            self._progress_started = False
        workspace = getattr(context, "workspace", None)
        if workspace is not None and hasattr(workspace, "status_text_set"):
            workspace.status_text_set(None)
        if self._area is not None:
            try:
                self._area.header_text_set(None)
            except ReferenceError:
                pass
            self._area = None
        self._job = None
        screen = getattr(context, "screen", None)
        if screen is not None:
            for area in screen.areas:
                area.tag_redraw()


CLASSES = (STUNT_DOUBLE_OT_simulate_range,)
