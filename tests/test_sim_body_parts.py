"""sim/body_parts.py: bone names and, failing them, topology -> segment and side."""
from __future__ import annotations

import numpy as np
import pytest

from sim_fixtures import body_parts, clip_capture, synth_bvh

CASES = {
    # CMU
    "LeftUpLeg": ("thigh", "L"), "RightUpLeg": ("thigh", "R"), "LHipJoint": ("pelvis", "L"),
    "RHipJoint": ("pelvis", "R"), "LowerBack": ("spine", ""), "Spine1": ("spine", ""), "Neck1": ("neck", ""),
    "Head": ("head", ""), "LeftForeArm": ("forearm", "L"), "RightHand": ("hand", "R"),
    "LThumb": ("finger", "L"), "RightHandIndex1": ("finger", "R"), "LeftFingerBase": ("finger", "L"),
    "LeftToeBase": ("toe", "L"), "RightLeg": ("shin", "R"), "LeftFoot": ("foot", "L"),
    "LeftShoulder": ("clavicle", "L"), "RightArm": ("upper_arm", "R"),
    # Mixamo
    "mixamorig:Hips": ("pelvis", ""), "mixamorig:LeftArm": ("upper_arm", "L"),
    "mixamorig:RightForeArm": ("forearm", "R"), "mixamorig:LeftLeg": ("shin", "L"),
    "mixamorig:RightUpLeg": ("thigh", "R"), "mixamorig:Spine2": ("spine", ""),
    "mixamorig:LeftShoulder": ("clavicle", "L"), "mixamorig:RightToeBase": ("toe", "R"),
    "mixamorig:LeftHandThumb1": ("finger", "L"), "mixamorig:Neck": ("neck", ""), "mixamorig:Head": ("head", ""),
    # Rigify deform bones
    "DEF-thigh.L": ("thigh", "L"), "DEF-thigh.L.001": ("thigh", "L"), "DEF-shin.R": ("shin", "R"),
    "DEF-upper_arm.L": ("upper_arm", "L"), "DEF-forearm.R": ("forearm", "R"), "DEF-hand.R": ("hand", "R"),
    "DEF-shoulder.L": ("clavicle", "L"), "DEF-foot.L": ("foot", "L"), "DEF-toe.R": ("toe", "R"),
    "DEF-f_index.01.L": ("finger", "L"), "DEF-spine": ("spine", ""), "DEF-spine.003": ("spine", ""),
    # Unity / Bandai
    "UpperLeg_L": ("thigh", "L"), "LowerLeg_R": ("shin", "R"), "UpperArm_L": ("upper_arm", "L"),
    "LowerArm_R": ("forearm", "R"), "Shoulder_L": ("clavicle", "L"), "Hand_R": ("hand", "R"),
    "Foot_L": ("foot", "L"), "Toes_R": ("toe", "R"), "Hips": ("pelvis", ""), "Chest": ("chest", ""),
    "UpperChest": ("chest", ""), "Spine": ("spine", ""), "Neck": ("neck", ""),
    # Side spelling variants
    "thigh.L": ("thigh", "L"), "thigh.l": ("thigh", "L"), "thigh_L": ("thigh", "L"), "Thigh.R": ("thigh", "R"),
    "thigh_r": ("thigh", "R"), "LeftThigh": ("thigh", "L"), "RightThigh": ("thigh", "R"),
    "Thigh_Left": ("thigh", "L"), "Thigh_Right": ("thigh", "R"), "L_Thigh": ("thigh", "L"),
    "lThigh": ("thigh", "L"), "rShin": ("shin", "R"), "calf_l": ("shin", "L"), "upperarm_r": ("upper_arm", "R"),
    "Bip01 L Thigh": ("thigh", "L"), "Bip01 R Calf": ("shin", "R"), "Bip01 Pelvis": ("pelvis", ""),
    "Left elbow": ("forearm", "L"), "Right knee": ("shin", "R"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_parse_name(name):
    segment, side, _ = body_parts.parse_name(name)
    assert (segment, side) == CASES[name], name


def test_parse_name_numbers():
    assert body_parts.parse_name("mixamorig:Spine2")[2] == 2
    assert body_parts.parse_name("DEF-spine.003")[2] == 3
    assert body_parts.parse_name("Spine")[2] is None


@pytest.mark.parametrize("name", ["j00", "j13", "Bone.001", "root", "Jaw"])
def test_parse_name_unknown_gives_none(name):
    assert body_parts.parse_name(name)[0] is None


def test_forearm_is_not_upper_arm_and_upleg_is_not_shin():
    """Specific keywords win over the words they contain."""
    assert body_parts.parse_name("LeftForeArm")[0] == "forearm"
    assert body_parts.parse_name("LeftUpLeg")[0] == "thigh"
    assert body_parts.parse_name("LowerLeg_L")[0] == "shin"
    assert body_parts.parse_name("LeftHandPinky2")[0] == "finger"


def test_rigify_spine_numbering():
    names = ("DEF-spine", "DEF-spine.001", "DEF-spine.002", "DEF-spine.003", "DEF-spine.004", "DEF-spine.005",
             "DEF-spine.006")
    parents = np.arange(-1, 6)
    heads = np.column_stack([np.zeros(7), np.zeros(7), 1.0 + 0.1 * np.arange(7)])
    segs = [p.segment for p in body_parts.recognise(names, parents, heads)]
    assert segs == ["pelvis", "spine", "spine", "chest", "neck", "neck", "head"]


def test_group_property():
    BP = body_parts.BonePart
    assert BP("forearm", "R").group == "arm_r"
    assert BP("hand", "L").group == "arm_l"
    assert BP("toe", "R").group == "leg_r"
    assert BP("thigh", "L").group == "leg_l"
    assert BP("neck", "").group == "head"
    assert BP("chest", "").group == "spine"


# Expected segment per canonical synth role (the roles name what each joint really is).
ROLE_SEGMENT = {
    "hips": "pelvis", "spine": "spine", "chest": ("spine", "chest"), "upper_chest": ("spine", "chest"), "neck": "neck",
    "head": "head", "shoulder": "clavicle", "upper_arm": "upper_arm", "lower_arm": "forearm", "hand": "hand",
    "upper_leg": "thigh", "lower_leg": "shin", "foot": "foot", "toes": "toe",
}


def _expected(role: str) -> tuple[tuple[str, ...], str]:
    side, _, part = role.partition("_")
    if side in ("left", "right"):
        return (ROLE_SEGMENT[part],), side[0].upper()
    seg = ROLE_SEGMENT[role]
    return (seg if isinstance(seg, tuple) else (seg,)), ""


@pytest.fixture(scope="module", params=["unity", "mixamo", "cmu", "rigify", "unknown"])
def recognised(request):
    cap = clip_capture("walk", request.param)
    return request.param, body_parts.recognise(cap.skeleton.names, cap.skeleton.parents, cap.world_heads[0])


def test_recognise_segments(recognised):
    """Every naming, including none at all (topology fallback), gives legs, arms, spine and head."""
    naming, parts = recognised
    got = {role: p.segment for role, p in zip(synth_bvh.ROLES, parts)}
    wrong = {role: seg for role, seg in got.items() if seg not in _expected(role)[0]}
    assert not wrong, f"{naming}: mis-labelled {wrong}"


@pytest.mark.parametrize("naming", ["mixamo", "cmu"])
def test_recognise_spine_bone_carrying_the_arms_is_chest(naming):
    cap = clip_capture("walk", naming)
    parts = body_parts.recognise(cap.skeleton.names, cap.skeleton.parents, cap.world_heads[0])
    assert parts[synth_bvh.ROLES.index("upper_chest")].segment == "chest"


def _check_sides(naming, parts):
    got = {role: p.side for role, p in zip(synth_bvh.ROLES, parts)}
    wrong = {role: side for role, side in got.items() if side != _expected(role)[1]}
    assert not wrong, f"{naming}: wrong sides {wrong}"


@pytest.mark.parametrize("naming", ["unity", "mixamo", "cmu", "rigify"])
def test_recognise_sides_from_names(naming):
    cap = clip_capture("walk", naming)
    _check_sides(naming, body_parts.recognise(cap.skeleton.names, cap.skeleton.parents, cap.world_heads[0]))


@pytest.mark.parametrize("motion", ["walk", "idle"])
def test_recognise_sides_from_topology(motion):
    """Unnamed bones of a Blender-oriented figure (faces -Y, left is +X) get their sides from position."""
    cap = clip_capture(motion, "unknown")
    _check_sides("unknown", body_parts.recognise(cap.skeleton.names, cap.skeleton.parents, cap.world_heads[0]))


def test_recognise_sides_minimal_unnamed_figure():
    names = ("root", "up", "top", "a", "b", "c", "d")
    parents = np.array([-1, 0, 1, 0, 3, 0, 5])
    heads = np.array([[0, 0, 1.0], [0, 0, 1.2], [0, 0, 1.5], [0.1, 0, 0.95], [0.1, 0, 0.5],
                      [-0.1, 0, 0.95], [-0.1, 0, 0.5]])
    parts = body_parts.recognise(names, parents, heads)
    assert [p.segment for p in parts] == ["pelvis", "spine", "head", "thigh", "shin", "thigh", "shin"]
    assert [p.side for p in parts[3:]] == ["L", "L", "R", "R"]


def test_recognise_unnamed_limbs_inherit_named_sides():
    """A side-less bone below a sided one takes its side (e.g. Mixamo-like 'Knee' under 'LeftUpLeg')."""
    names = ("Hips", "Spine", "Head", "LeftUpLeg", "Knee", "RightUpLeg", "Knee.001")
    parents = np.array([-1, 0, 1, 0, 3, 0, 5])
    heads = np.array([[0, 0, 1.0], [0, 0, 1.2], [0, 0, 1.5], [0.1, 0, 0.95], [0.1, 0, 0.5],
                      [-0.1, 0, 0.95], [-0.1, 0, 0.5]])
    parts = body_parts.recognise(names, parents, heads)
    assert [(p.segment, p.side) for p in parts[3:]] == [("thigh", "L"), ("shin", "L"), ("thigh", "R"), ("shin", "R")]


def test_recognise_root_is_pelvis_whatever_its_name():
    names = ("Armature_root", "Spine", "Head")
    parts = body_parts.recognise(names, np.array([-1, 0, 1]), np.array([[0, 0, 1.0], [0, 0, 1.2], [0, 0, 1.5]]))
    assert parts[0].segment == "pelvis"
