"""Per-object Stunt Double settings (``Object.stunt_double``), saved with the .blend.

The simulation settings are animatable (the Blender default for PropertyGroup
properties), the result fields are written by ``runner.SimulationJob.finish``
and are not. Hard limits match ``sim.settings.SimSettings`` so the UI can never
produce a value the core rejects; soft limits keep the sliders in a useful span.

(No ``from __future__ import annotations`` here: older Blenders need the
property annotations as objects, not strings.)
"""

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, IntVectorProperty, PointerProperty

_RESULT = set()  # result fields: not animatable, still saved with the file


class StuntDoubleSettings(bpy.types.PropertyGroup):
    # Frame range ----------------------------------------------------------------------------
    use_custom_range: BoolProperty(
        name="Custom Range",
        description="Simulate the frames below instead of the scene's preview range (if on) or frame range",
        default=False,
    )
    frame_start: IntProperty(
        name="Start",
        description="First frame to simulate when Custom Range is on",
        default=1, soft_min=0,
    )
    frame_end: IntProperty(
        name="End",
        description="Last frame to simulate when Custom Range is on (must come after the start)",
        default=250, soft_min=0,
    )

    # Body -----------------------------------------------------------------------------------
    body_mass: FloatProperty(
        name="Body Mass",
        description="Total mass of the simulated humanoid in kilograms, spread over the body parts "
                    "by standard anthropometric ratios",
        default=70.0, min=1.0, max=1000.0, soft_min=20.0, soft_max=200.0, step=100, precision=1,
    )

    # Joint servos ---------------------------------------------------------------------------
    joint_stiffness: FloatProperty(
        name="Joint Stiffness",
        description="Natural frequency of the joint servos in Hz: higher follows the capture more "
                    "tightly, lower looks looser and heavier",
        default=10.0, min=0.0, max=40.0, soft_max=25.0, precision=2,
    )
    joint_damping: FloatProperty(
        name="Joint Damping",
        description="Damping ratio of the joint servos: 1 is critically damped, below 1 overshoots "
                    "and wobbles, above 1 is sluggish",
        default=1.0, min=0.0, max=10.0, soft_max=3.0, precision=2,
    )
    joint_strength: FloatProperty(
        name="Joint Strength",
        description="Multiplier on all servo gains (joints and root); 0 makes a limp ragdoll",
        default=1.0, min=0.0, max=10.0, soft_min=0.0, soft_max=2.0, precision=2,
    )

    # Root actuator --------------------------------------------------------------------------
    use_root_actuator: BoolProperty(
        name="Root Actuator",
        description="Steer the hips towards the capture with an external force (a 'hand of god'); "
                    "off leaves balance entirely to the joint servos",
        default=True,
    )
    root_stiffness: FloatProperty(
        name="Root Stiffness",
        description="Natural frequency of the root actuator in Hz",
        default=5.0, min=0.0, max=40.0, soft_max=20.0, precision=2,
    )
    root_damping: FloatProperty(
        name="Root Damping",
        description="Damping ratio of the root actuator: 1 is critically damped",
        default=1.0, min=0.0, max=10.0, soft_max=3.0, precision=2,
    )

    # Contact --------------------------------------------------------------------------------
    friction: FloatProperty(
        name="Friction",
        description="Sliding friction coefficient between the feet and the floor",
        default=1.0, min=0.0, max=5.0, soft_max=2.0, precision=2,
    )

    # Blending onto the NLA ------------------------------------------------------------------
    blend_in: FloatProperty(
        name="Blend In",
        description="Frames over which the baked strip fades in from the capture",
        default=5.0, min=0.0, max=10000.0, soft_max=50.0, precision=1,
    )
    blend_out: FloatProperty(
        name="Blend Out",
        description="Frames over which the baked strip fades back out to the capture",
        default=5.0, min=0.0, max=10000.0, soft_max=50.0, precision=1,
    )

    # Result of the last run (written by the simulation) -------------------------------------
    has_result: BoolProperty(
        name="Has Result",
        description="A simulation has been baked onto this object's \"Stunt Double\" NLA track",
        default=False, options=_RESULT,
    )
    last_mean_error: FloatProperty(
        name="Mean Tracking Error",
        description="Mean distance between the simulated and the captured joints in the last run, in mm",
        default=0.0, min=0.0, precision=1, options=_RESULT,
    )
    last_max_error: FloatProperty(
        name="Max Tracking Error",
        description="Largest distance between a simulated and a captured joint in the last run, in mm",
        default=0.0, min=0.0, precision=1, options=_RESULT,
    )
    last_seconds: FloatProperty(
        name="Time Taken",
        description="Wall-clock time of the last run in seconds",
        default=0.0, min=0.0, precision=2, options=_RESULT,
    )
    last_range: IntVectorProperty(
        name="Simulated Range",
        description="First and last frame of the last run",
        size=2, default=(0, 0), options=_RESULT,
    )
    moved_action: BoolProperty(
        name="Moved Action",
        description="The bake moved the original active action onto an NLA strip; Clear puts it back",
        default=False, options={'HIDDEN'},
    )

    # UI state ---------------------------------------------------------------------------------
    show_advanced: BoolProperty(
        name="Advanced",
        description="Show the advanced settings",
        default=False, options=_RESULT,
    )


CLASSES = (StuntDoubleSettings,)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.stunt_double = PointerProperty(
        type=StuntDoubleSettings, name="Stunt Double",
        description="Physics stunt double settings and last result",
    )


def unregister() -> None:
    try:
        del bpy.types.Object.stunt_double
    except AttributeError:
        pass
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
