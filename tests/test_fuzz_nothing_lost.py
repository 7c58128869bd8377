"""Issue 12's invariants on generated cases (seeded, so every failure reproduces by its case number).

- Refusals: a random mix of valid settings plus one bad input (NaN in a setting, a layer or an impulse, a NaN
  collider, Rest Position, NLA off, an empty or outside range) is refused with one message naming the object,
  and the census and every action's fingerprint are unchanged.
- Workflows: on generated rigs (motion, bone naming, Euler order, frame rate), random sequences of Simulate, Clear and the user's own work around them (keying, assigning an
  action, strips on the result track, tracks with our names, renaming our track, editing the result) never lose
  an action, strip or track the user made, also after save and reload, and the capture plays the same outside
  the simulated range (1e-6) before, during and after.

Hypothesis is not part of the test environment, so the cases come from ``random.Random(seed)``.
"""
from __future__ import annotations

import importlib
import random

import bpy
import numpy as np
import pytest
import synth_bvh
from blend_helpers import census, import_bvh

REFUSAL_CASES = 240
WORKFLOW_CASES = 60
START, END = 10, 40
OUTSIDE = [-20, 0, 3, 8, 42, 50, 61, 80]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "walk.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=2.0, fps=30, naming="mixamo"), path)
    return path


def fresh(clip):
    bpy.ops.wm.read_homefile(use_empty=True)
    obj = import_bvh(clip, 1.0)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 61
    scene.frame_set(5)
    return obj


# Refusals ---------------------------------------------------------------------------------------------

VALID = {
    "body_mass": lambda r: r.uniform(30, 120), "joint_strength": lambda r: r.uniform(0.2, 2),
    "blend_in": lambda r: r.uniform(0, 10), "blend_out": lambda r: r.uniform(0, 10),
    "settling_time": lambda r: r.uniform(0.02, 0.5), "root_strength": lambda r: r.uniform(0, 2),
    "recover_frames": lambda r: r.uniform(0, 15), "friction": lambda r: r.uniform(0.2, 2),
    "gain_mode": lambda r: r.choice(["ADAPTIVE", "MANUAL"]),
}
NAN_SETTINGS = ("body_mass", "joint_strength", "joint_stiffness", "joint_damping", "root_stiffness", "root_damping",
                "blend_in", "blend_out", "settling_time", "root_settling_time", "root_strength", "recover_frames",
                "friction")


def _bad_input(r: random.Random, obj):
    """Make one input bad; returns the words the refusal must contain."""
    kind = r.choice(["setting", "setting", "layer", "impulse", "collider", "rest", "nla", "range", "next"])
    if kind == "setting":
        name = r.choice(NAN_SETTINGS)
        setattr(obj.stunt_double, name, float("nan"))
        return obj.stunt_double.bl_rna.properties[name].name
    if kind == "layer":
        assert bpy.ops.stunt_double.layer_add() == {"FINISHED"}
        setattr(obj.stunt_double.layers[-1], r.choice(["frame_offset", "speed", "weight", "gain_scale"]), float("nan"))
        return "controller layer"
    if kind == "impulse":
        item = obj.stunt_double.impulses.add()
        item.bone = "mixamorig:Spine"
        item.direction = (1.0, 0.0, 0.0)
        item.frame = r.choice([float("nan"), 5.0, 41.0, 100.0])
        return "impulse 1"
    if kind == "collider":
        mesh = bpy.data.meshes.new("Crate")
        mesh.from_pydata([(x, y, z) for x in (-.2, .2) for y in (-.2, .2) for z in (0, .4)], [],
                         [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
        crate = bpy.data.objects.new("Crate", mesh)
        bpy.context.scene.collection.objects.link(crate)
        crate.location = (4.0, 4.0, 0.0)
        crate.location[r.randrange(3)] = float("nan")
        crate.stunt_double_collider.role = r.choice(["STATIC", "DYNAMIC"])
        return "collider 'Crate'"
    if kind == "rest":
        obj.data.pose_position = 'REST'
        return "Rest Position"
    if kind == "nla":
        obj.animation_data.use_nla = False
        return "switched off"
    if kind == "next":
        props = obj.stunt_double
        props.end_target, props.next_action = 'NEXT_MOTION', bpy.data.actions["walk"]
        props.next_frame = r.choice([float("nan"), 500.0, -50.0])
        return "next frame"
    return "range"


@pytest.mark.parametrize("case", range(REFUSAL_CASES))
def test_refusal_changes_nothing(clip, case):
    r = random.Random(1200 + case)
    obj = fresh(clip)
    for name in r.sample(sorted(VALID), r.randrange(len(VALID))):
        setattr(obj.stunt_double, name, VALID[name](r))
    if r.random() < 0.3:  # a previous result in place
        assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    words = _bad_input(r, obj)
    start, end = (START, END) if words != "range" else r.choice([(30, 30), (40, 20), (10, 500), (-90, -60)])
    if words == "range":
        words = "range"
    before = census()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end)
    text = str(info.value)
    assert words in text, text
    assert "Traceback" not in text and "sampler" not in text, text
    assert text.count("Error:") == 1, text
    assert census() == before


# Workflows --------------------------------------------------------------------------------------------

def _poses(obj, frames=OUTSIDE) -> np.ndarray:
    scene = bpy.context.scene
    keep = scene.frame_current
    out = np.empty((len(frames), len(obj.pose.bones) * 16))
    for i, f in enumerate(frames):
        scene.frame_set(f)
        obj.pose.bones.foreach_get("matrix", out[i])
    scene.frame_set(keep)
    return out


class World:
    """The user's own things, by what they are (never by what the add-on calls its own)."""

    def __init__(self, obj, addon_name: str) -> None:
        self.name = obj.name
        self.actions: set[str] = set()
        self.strips: dict[str, str] = {}      # strip name -> action name
        self.tracks: dict[str, str] = {}      # a strip that marks the user's track -> track name at creation
        self.edited: list[str] = []           # results the user edited: kept under "<name> (edited)"
        self.mod = lambda m: importlib.import_module(f"{addon_name}.addon.{m}")
        self.n = 0

    @property
    def obj(self):
        return bpy.data.objects[self.name]

    def uid(self, prefix: str) -> str:
        self.n += 1
        return f"{prefix}{self.n}"

    def user_action(self) -> str:
        """An action keying a custom property only: the pose plays as before."""
        obj = self.obj
        name = self.uid("UserAct")
        act = bpy.data.actions.new(name)
        obj["mine"] = 1.0
        ad = obj.animation_data
        keep = ad.action
        ad.action = act
        obj.keyframe_insert('["mine"]', frame=3)
        ad.action = keep
        self.actions.add(name)
        return name

    def check(self, baseline: np.ndarray, where: str) -> None:
        obj = self.obj
        ad = obj.animation_data
        for name in self.actions:
            act = bpy.data.actions.get(name)
            assert act is not None and act.users > 0, f"{where}: user action {name} lost"
        strips = {s.name: (t.name, s.action.name if s.action else None) for t in ad.nla_tracks for s in t.strips}
        for strip, action in self.strips.items():
            assert strip in strips and strips[strip][1] == action, f"{where}: user strip {strip} lost"
        for strip in self.tracks:
            assert strip in strips, f"{where}: user track holding {strip} lost"
        for name in self.edited:
            assert bpy.data.actions.get(name) is not None or bpy.data.actions.get(f"{name} (edited)") is not None, \
                f"{where}: edited result {name} lost"
        during = _poses(obj)
        assert np.abs(during - baseline).max() < 1e-6, f"{where}: the capture plays differently outside the range"


def _op(w: World, r: random.Random) -> str:
    obj = w.obj
    ad = obj.animation_data
    bake = w.mod("bake")
    result = bake.find_track(obj)
    choices = ["simulate", "simulate", "clear", "user_track"]
    if ad.action is None or ad.action.name in w.actions:
        choices += ["key"]
    if ad.action is None:  # replacing an active action would drop it: the user's own doing, not ours
        choices += ["assign"]
    if result is not None:
        choices += ["strip_on_result", "rename_result", "edit_result"]
    op = r.choice(choices)
    if op == "simulate":
        assert bpy.ops.stunt_double.simulate_range(frame_start=START, frame_end=END) == {"FINISHED"}
    elif op == "clear":
        bpy.ops.stunt_double.clear()
    elif op == "key":
        obj["mine"] = r.random()
        created = ad.action is None
        obj.keyframe_insert('["mine"]', frame=r.randrange(1, 60))
        if created:
            w.actions.add(ad.action.name)
    elif op == "assign":
        ad.action = bpy.data.actions[w.user_action()]
    elif op == "user_track":
        t = ad.nla_tracks.new()
        t.name = r.choice(["Stunt Double", "Stunt Double Capture", "Stunt Double Next", "Mine"])
        strip = t.strips.new(w.uid("UserTrackStrip"), 500 + 100 * w.n, bpy.data.actions[w.user_action()])
        w.tracks[strip.name] = t.name
        w.strips[strip.name] = strip.action.name
    elif op == "strip_on_result":
        act = w.user_action()
        strip = result.strips.new(w.uid("UserStrip"), 500 + 100 * w.n, bpy.data.actions[act])
        w.strips[strip.name] = act
    elif op == "rename_result":
        result.name = w.uid("Renamed")
    elif op == "edit_result":
        action = bake.result_strip(obj).action
        fc = w.mod("action_io").iter_fcurves(action)[0]
        fc.keyframe_points[r.randrange(len(fc.keyframe_points))].co.y += 0.25
        w.edited.append(action.name)
    return op


@pytest.mark.parametrize("case", range(WORKFLOW_CASES))
def test_workflow_loses_nothing(addon, tmp_path, case):
    r = random.Random(5200 + case)
    # A rig of its own: motion, naming convention, Euler order and frame rate vary.
    clip = tmp_path / "clip.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion=r.choice(["walk", "run", "idle"]), duration=2.0,
                                           fps=r.choice([24, 30, 60]), naming=r.choice(synth_bvh.NAMINGS),
                                           order=r.choice(synth_bvh.ORDERS), seed=case), clip)
    obj = fresh(clip)
    if r.random() < 0.3:
        action = obj.animation_data.action
        for fc in w_fcurves(addon, action):
            fc.extrapolation = 'LINEAR'
    if r.random() < 0.3:
        for fc in w_fcurves(addon, obj.animation_data.action):
            for k in fc.keyframe_points:
                k.co.x += 0.5
                k.handle_left.x += 0.5
                k.handle_right.x += 0.5
    baseline = _poses(obj)
    w = World(obj, addon.__name__)
    steps = []
    for _ in range(r.randrange(3, 8)):
        steps.append(_op(w, r))
        w.check(baseline, f"case {case} after {' > '.join(steps)}")
    path = str(tmp_path / "fuzz.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    bpy.context.view_layer.objects.active = w.obj
    w.check(baseline, f"case {case} after {' > '.join(steps)} > reload")
    bpy.ops.stunt_double.clear()
    w.check(baseline, f"case {case} after {' > '.join(steps)} > reload > clear")


def w_fcurves(addon, action):
    return importlib.import_module(f"{addon.__name__}.addon.action_io").iter_fcurves(action)
