"""Stunt Double: simulate an armature's motion capture with a MuJoCo humanoid and bake it onto the NLA.

Installed as an extension (Blender 4.2+) this package lives at
``bl_ext.<repository>.stunt_double``; it also loads as a legacy add-on
(``bl_info``), so everything inside uses relative imports and 4.2+ APIs are
feature-checked.
"""

bl_info = {
    "name": "Stunt Double",
    "author": "Stunt Double developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > Stunt Double",
    "description": "Simulate an armature's motion capture with a MuJoCo physics humanoid and bake the "
                   "result onto an NLA track",
    "category": "Animation",
}

# Submodules are imported on register(), so importing this package (e.g. a test runner
# collecting the repository) needs neither bpy nor mujoco.
# bl_info["version"] stays a literal (Blender reads it without running this file); the code reads the
# version from blender_manifest.toml (addon/version.py), and tests/test_habits.py checks they agree.
_cli_handle = None
_mujoco_warnings = None


def _modules():
    from . import operators, panels
    from .addon import collider_props, overlay, properties

    # overlay: Scene.stunt_double_view and the capture ghost's draw/load handlers (issue 6)
    return (properties, collider_props, overlay, operators, panels)


def register():
    global _cli_handle, _mujoco_warnings
    import bpy

    from .addon import cli
    from .sim import engine

    _mujoco_warnings = engine.route_warnings()
    for module in _modules():
        module.register()
    if hasattr(bpy.utils, "register_cli_command"):  # Blender 4.2+
        _cli_handle = bpy.utils.register_cli_command("stunt_double", cli.execute)


def unregister():
    global _cli_handle
    import bpy

    from .sim import engine

    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    for module in reversed(_modules()):
        module.unregister()
    engine.restore_warnings(_mujoco_warnings)
