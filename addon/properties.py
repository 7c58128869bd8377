"""Per-object Stunt Double settings (``Object.stunt_double``), saved with the .blend.

The strengths (joint, root, per part) are animatable and followed at every
control step (``runner.strength_schedule``). The gain mode, the settling
times, the recover window and the bone assignments are read once per run, so
they offer no keyframes; the older settings keep Blender's default (animatable,
the value at the run's start is used). The result fields are written by
``runner.SimulationJob.finish`` and are not animatable. Hard limits match ``sim.settings.SimSettings`` so the
UI can never produce a value the core rejects; soft limits keep the sliders in a useful span.

(No ``from __future__ import annotations`` here: older Blenders need the
property annotations as objects, not strings.)
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, IntVectorProperty, PointerProperty, StringProperty)

_RESULT = set()  # result fields: not animatable, still saved with the file
_STATIC = set()  # settings read once per run: no keyframe dot (a key would be ignored)

# Per-part settings, in the order of sim.body_parts.GROUPS.
PART_GROUPS = ("spine", "head", "arm_l", "arm_r", "leg_l", "leg_r")
PART_LABELS = ("Spine", "Neck/Head", "Left Arm", "Right Arm", "Left Leg", "Right Leg")


def known_unit(unit: str) -> dict:
    """``unit=...`` for a float property where this Blender knows the unit, else nothing.

    'TIME_ABSOLUTE' shows seconds whatever the frame rate; 'FREQUENCY' (Hz) is newer than Blender 4.2.
    """
    try:
        units = bpy.types.FloatProperty.bl_rna.properties["unit"].enum_items.keys()
    except (AttributeError, KeyError):
        return {}
    return {"unit": unit} if unit in units else {}


_SECONDS = known_unit('TIME_ABSOLUTE')
_KILOGRAMS = known_unit('MASS')
_HERTZ = known_unit('FREQUENCY')

GAIN_MODES = (
    ('ADAPTIVE', "Adaptive", "Gains adapt online (model-reference adaptive PD); you set a settling time"),
    ('MANUAL', "Manual", "Fixed stiffness and damping"),
)
PART_ITEMS = (
    ('AUTO', "Auto", "Recognised from the bone's name or, failing that, the skeleton's topology"),
    *((g, label, f"Treat this bone as part of the {label.lower()}") for g, label in zip(PART_GROUPS, PART_LABELS)),
)


class StuntDoubleBonePart(bpy.types.PropertyGroup):
    """One deform bone's body-part assignment (filled by Refresh Body Parts)."""

    name: StringProperty(
        name="Bone",
        description="Name of the deform bone",
        default="",
    )
    part: EnumProperty(
        name="Body Part",
        description="Body part whose strength and settling time this bone uses",
        items=PART_ITEMS, default='AUTO', options=_STATIC,
    )


class StuntDoubleImpulse(bpy.types.PropertyGroup):
    """One impulse event: a hit of ``magnitude`` N*s on ``bone`` at ``frame``.

    The direction is ``direction`` (world space), or, when ``direction_object``
    is set, that object's local +Z axis at the impulse's frame (the arrow of a
    Single Arrow empty).
    """

    frame: FloatProperty(
        name="Frame",
        description="Scene frame of the hit (must lie inside the simulated range)",
        default=1.0, precision=1, options=_STATIC,
    )
    bone: StringProperty(
        name="Bone",
        description="Simulated bone that receives the hit",
        default="", options=_STATIC,
    )
    direction: FloatVectorProperty(
        name="Direction",
        description="World direction of the hit (normalised; unused when a Direction Object is set)",
        size=3, default=(1.0, 0.0, 0.0), subtype='DIRECTION', options=_STATIC,
    )
    direction_object: PointerProperty(
        type=bpy.types.Object,
        name="Direction Object",
        description="Take the direction from this object's local +Z axis at the hit's frame (the arrow of a "
                    "Single Arrow empty); overrides Direction",
        options=_STATIC,
    )
    magnitude: FloatProperty(
        name="Magnitude",
        description="Size of the impulse in newton-seconds (a strong punch is about 20-60, a car far more); "
                    "multiplied by the receiving armature's Impact Scale",
        default=150.0, min=0.0, max=100000.0, soft_max=1000.0, precision=1, options=_STATIC,
    )


LAYER_SOURCES = (
    ('EVALUATED', "Evaluated Animation", "What the armature plays now: its action and NLA, as the animator sees it"),
    ('ACTION', "Action", "Any action in the file, played on this armature"),
)
LAYER_PART_ITEMS = tuple((g.upper(), label, f"This layer drives the {label.lower()}", 1 << i)
                         for i, (g, label) in enumerate(zip(PART_GROUPS, PART_LABELS)))
ALL_LAYER_PARTS = {item[0] for item in LAYER_PART_ITEMS}


class StuntDoubleLayer(bpy.types.PropertyGroup):
    """One controller layer: a captured motion whose targets (and gains) mix into the figure's controllers."""

    name: StringProperty(
        name="Name",
        description="Name of the layer",
        default="Layer",
    )
    mute: BoolProperty(
        name="Mute",
        description="Leave this layer out of the mix",
        default=False, options=_STATIC,
    )
    source: EnumProperty(
        name="Source",
        description="Where this layer's targets come from",
        items=LAYER_SOURCES, default='EVALUATED', options=_STATIC,
    )
    action: PointerProperty(
        type=bpy.types.Action,
        name="Action",
        description="Captured motion this layer follows (bones are matched by name)",
        options=_STATIC,
    )
    weight: FloatProperty(
        name="Weight",
        description="Share of this layer in the mix, relative to the other layers (animatable, followed at "
                    "every control step)",
        default=1.0, min=0.0, max=10.0, soft_max=1.0, precision=3,
    )
    parts: EnumProperty(
        name="Body Parts",
        description="Body parts this layer drives; a part no layer drives follows every layer by weight",
        items=LAYER_PART_ITEMS, options={'ENUM_FLAG'}, default=ALL_LAYER_PARTS,
    )
    drives_root: BoolProperty(
        name="Root Motion",
        description="This layer drives the root's position and orientation (the path through the world)",
        default=True, options=_STATIC,
    )
    bone_collection: StringProperty(
        name="Bone Collection",
        description="Also drive every bone of this bone collection (Blender 4.0+), whatever its body part",
        default="", options=_STATIC,
    )
    frame_offset: FloatProperty(
        name="Offset",
        description="Frames the layer's motion is shifted by: at the range's first frame it plays frame "
                    "start + offset",
        default=0.0, soft_min=-1000.0, soft_max=1000.0, precision=1, options=_STATIC,
    )
    speed: FloatProperty(
        name="Speed",
        description="Playback speed of the layer's motion (1 = as captured)",
        default=1.0, min=0.05, max=10.0, soft_max=3.0, precision=2, options=_STATIC,
    )
    gain_scale: FloatProperty(
        name="Gain Scale",
        description="Multiplies the gains of the joints this layer drives, mixed by weight like the targets",
        default=1.0, min=0.0, max=10.0, soft_max=3.0, precision=2, options=_STATIC,
    )


def _next_action_changed(self, context) -> None:
    """Keep the hand-off frame inside a newly picked next motion."""
    action = self.next_action
    if action is not None:
        lo, hi = action.frame_range
        if not lo <= self.next_frame <= hi:
            self.next_frame = lo


END_TARGETS = (
    ('CAPTURE', "Capture", "Return to the original animation at the range's last frame"),
    ('NEXT_MOTION', "Next Motion", "Hand off into another action, aligned to where the figure ends"),
)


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
        **_KILOGRAMS,
    )

    # Joint servos ---------------------------------------------------------------------------
    joint_stiffness: FloatProperty(
        name="Joint Stiffness",
        description="Manual gains: natural frequency of the joint servos in Hz: higher follows the capture more "
                    "tightly, lower looks looser and heavier",
        default=10.0, min=0.0, max=40.0, soft_max=25.0, precision=2, **_HERTZ,
    )
    joint_damping: FloatProperty(
        name="Joint Damping",
        description="Manual gains: damping ratio of the joint servos: 1 is critically damped, below 1 overshoots "
                    "and wobbles, above 1 is sluggish",
        default=1.0, min=0.0, max=10.0, soft_max=3.0, precision=2,
    )
    joint_strength: FloatProperty(
        name="Joint Strength",
        description="Multiplier on all servo gains (joints and root); 0 makes a limp ragdoll. Key it "
                    "to go limp and recover during the range",
        default=1.0, min=0.0, max=10.0, soft_min=0.0, soft_max=2.0, precision=2,
    )

    # Gain mode ------------------------------------------------------------------------------
    gain_mode: EnumProperty(
        name="Gains",
        description="How the servo gains are chosen",
        items=GAIN_MODES, default='ADAPTIVE', options=_STATIC,
    )
    settling_time: FloatProperty(
        name="Settling Time",
        description="Adaptive gains: time in seconds for a joint to settle (2 %) onto the capture after a "
                    "disturbance; shorter follows the capture, longer lets the world push the figure around "
                    "(the 100 Hz controller holds 0.06 s at the shortest)",
        default=0.1, min=0.02, max=5.0, soft_min=0.03, soft_max=1.0, step=1, precision=3,
        options=_STATIC, **_SECONDS,
    )
    root_settling_time: FloatProperty(
        name="Root Settling Time",
        description="Adaptive gains: time in seconds for the root (hips) to settle (2 %) onto the capture "
                    "after a disturbance; shorter holds the figure on the capture's path, longer lets it "
                    "be pushed off it",
        default=0.2, min=0.02, max=5.0, soft_min=0.03, soft_max=1.0, step=1, precision=3,
        options=_STATIC, **_SECONDS,
    )

    # Root actuator --------------------------------------------------------------------------
    use_root_actuator: BoolProperty(
        name="Root Actuator",
        description="Steer the hips towards the capture with an external force (a 'hand of god'); "
                    "off leaves balance entirely to the joint servos",
        default=True,
    )
    root_release: EnumProperty(
        name="Root Release",
        description="When the root actuator lets go of the figure",
        items=(
            ('AUTO', "Auto", ("Release the root when the world wins: a hard blow, the ground gone from under "
                              "the feet, the centre of mass held out past the feet (a trip), or pushed too far "
                              "off the capture; it takes hold again once the figure stands supported, upright "
                              "and near the capture's path")),
            ('KEYED', "Keyed", "The root holds as Root Strength says (key it to release it); no automatic release"),
            ('NEVER', "Never", "The root always holds (the figure is steered onto the capture whatever hits it)"),
        ),
        default='AUTO', options=_STATIC,
    )
    release_force: FloatProperty(
        name="Release Impact",
        description="Auto release: a blow (contact or impulse event) harder than this many body weights "
                    "releases the root. Key it to make the figure tougher or easier to knock over during the range",
        default=0.5, min=0.0, max=100.0, soft_max=5.0, precision=2,
    )
    release_distance: FloatProperty(
        name="Release Distance",
        description="Auto release: pushed this far off where the root actuator pulls it releases the root "
                    "(keyable)",
        default=0.3, min=0.01, max=100.0, soft_max=2.0, precision=2, subtype='DISTANCE', unit='LENGTH',
    )
    release_tilt: FloatProperty(
        name="Release Tilt",
        description="Auto release: tipped this many degrees off the capture's hips releases the root (keyable)",
        default=35.0, min=1.0, max=180.0, precision=1,
    )
    settle_time: FloatProperty(
        name="Settle",
        description="A figure the root could not take hold of again (fallen, blocked) and props still moving "
                    "simulate on past the range until they rest, for at most this many seconds; the bake "
                    "then holds",
        default=3.0, min=0.0, max=60.0, soft_max=10.0, precision=1, options=_STATIC, **_SECONDS,
    )
    root_stiffness: FloatProperty(
        name="Root Stiffness",
        description="Manual gains: natural frequency of the root actuator in Hz",
        default=5.0, min=0.0, max=40.0, soft_max=20.0, precision=2, **_HERTZ,
    )
    root_damping: FloatProperty(
        name="Root Damping",
        description="Manual gains: damping ratio of the root actuator: 1 is critically damped",
        default=1.0, min=0.0, max=10.0, soft_max=3.0, precision=2,
    )
    root_strength: FloatProperty(
        name="Root Strength",
        description="Multiplier on the root virtual actuator (on top of Joint Strength); 0 lets the hips "
                    "go wherever the joints and the world take them",
        default=1.0, min=0.0, max=10.0, soft_min=0.0, soft_max=2.0, precision=2,
    )

    # Body parts -----------------------------------------------------------------------------
    part_strength: FloatVectorProperty(
        name="Part Strength",
        description="Multiplier on the servos of each body part (spine, neck/head, left arm, right arm, "
                    "left leg, right leg), on top of Joint Strength; 0 makes that part limp",
        size=6, default=(1.0,) * 6, min=0.0, max=10.0, soft_min=0.0, soft_max=2.0, precision=2,
        subtype='NONE',
    )
    part_settling_time: FloatVectorProperty(
        name="Part Settling Time",
        description="Adaptive gains: settling time in seconds for each body part (spine, neck/head, left "
                    "arm, right arm, left leg, right leg); 0 uses the global Settling Time",
        size=6, default=(0.0,) * 6, min=0.0, max=5.0, soft_min=0.0, soft_max=1.0, step=1, precision=3,
        subtype='NONE', options=_STATIC,
    )
    bone_parts: CollectionProperty(
        type=StuntDoubleBonePart,
        name="Bone Parts",
        description="Body-part assignment per deform bone; bones left on Auto are recognised automatically",
    )
    bone_parts_index: IntProperty(
        name="Active Bone Part",
        description="Selected row of the bone list",
        default=0, min=0, options=_RESULT,
    )

    # Recovery -------------------------------------------------------------------------------
    recover_frames: FloatProperty(
        name="Recover",
        description="Frames before the range's end over which the figure is brought back onto the capture "
                    "(stiffer servos, a smooth path to the captured pose at the end frame); 0 turns it off",
        default=10.0, min=0.0, max=10000.0, soft_max=50.0, precision=1, options=_STATIC,
    )

    # Contact --------------------------------------------------------------------------------
    friction: FloatProperty(
        name="Friction",
        description="Sliding friction coefficient between the feet and the floor",
        default=1.0, min=0.0, max=5.0, soft_max=2.0, precision=2,
    )
    body_collection: StringProperty(
        name="Body Bones",
        description="Simulate the deform bones of this bone collection (Blender 4.0+) instead of every deform "
                    "bone, e.g. to leave out accessories, or to pick one figure of several in one armature",
        default="", options=_STATIC,
    )
    limb_collisions: EnumProperty(
        name="Limb Collisions",
        description="A figure never collides with itself unless asked: legs crossing, or also forearms and "
                    "hands against the body",
        items=(('NONE', "None", "No self-collision"),
               ('LEGS', "Legs", "Shins and feet of the two legs collide"),
               ('LIMBS', "Limbs", "Legs, and forearms and hands against the trunk, the legs and each other")),
        default='NONE', options=_STATIC,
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

    # Scene simulations and impacts -------------------------------------------------------
    enabled: BoolProperty(
        name="Include in Scene",
        description="Include this armature in scene simulations: Simulate Range on any armature then "
                    "simulates every enabled armature (and the active one) together with the scene's colliders",
        default=False, options=_STATIC,
    )
    impact_scale: FloatProperty(
        name="Impact Scale",
        description="Multiplies the impulses this figure receives: its impulse events and the contact impulses "
                    "of other figures and moving props (1 = physical, 2 = a hit twice as hard)",
        default=1.0, min=0.0, max=100.0, soft_max=5.0, precision=2, options=_STATIC,
    )
    impulses: CollectionProperty(
        type=StuntDoubleImpulse,
        name="Impulses",
        description="Impulse events applied to this figure during the simulation",
    )
    impulses_index: IntProperty(
        name="Active Impulse",
        description="Selected row of the impulse list",
        default=0, min=0, options=_RESULT,
    )

    # Controller layers and the hand-off --------------------------------------------------------
    layers: CollectionProperty(
        type=StuntDoubleLayer,
        name="Controller Layers",
        description="Motions whose controllers mix to drive the figure; empty = the evaluated animation",
    )
    layers_index: IntProperty(
        name="Active Layer",
        description="Selected row of the layer list",
        default=0, min=0, options=_RESULT,
    )
    end_target: EnumProperty(
        name="End Into",
        description="What the figure returns to over the recover window at the end of the range",
        items=END_TARGETS, default='CAPTURE', options=_STATIC,
    )
    next_action: PointerProperty(
        type=bpy.types.Action,
        name="Next Motion",
        description="Action the range hands off into; it is placed on the NLA after the range, aligned in "
                    "position and heading to where the simulated figure ends",
        options=_STATIC, update=_next_action_changed,
    )
    next_frame: FloatProperty(
        name="Next Frame",
        description="Frame of the next motion the figure reaches at the range's last frame",
        default=1.0, precision=1, options=_STATIC,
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
    last_notes: StringProperty(
        name="Notes",
        description="What looked wrong with the rig or the scene in the last run (units, up axis, frame rate, "
                    "range), one note per line",
        default="", options=_RESULT,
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
    show_bone_parts: BoolProperty(
        name="Bone Assignments",
        description="Show the per-bone body-part assignments",
        default=False, options=_RESULT,
    )


CLASSES = (StuntDoubleBonePart, StuntDoubleImpulse, StuntDoubleLayer, StuntDoubleSettings)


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
