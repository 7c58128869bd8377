"""Recognise what each bone is, from its name or, failing that, the topology.

Naming conventions covered: CMU (``LeftUpLeg``, ``LHipJoint``), Mixamo
(``mixamorig:LeftForeArm``), Rigify deform bones (``DEF-thigh.L``,
``DEF-spine.003``), Unity/Bandai (``UpperLeg_L``) and ``.L``/``_L``/``Left``
side variants.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .errors import InvalidSetting

SEGMENTS = (
    "pelvis", "spine", "chest", "neck", "head", "clavicle", "upper_arm", "forearm",
    "hand", "finger", "thigh", "shin", "foot", "toe", "other",
)
GROUPS = ("spine", "head", "arm_l", "arm_r", "leg_l", "leg_r")

_PREFIXES = ("mixamorig", "def", "org", "bip01", "bip001", "cc", "base", "bone", "b", "j", "jnt", "joint")
_SIDE_LEFT = {"l", "left", "lft"}
_SIDE_RIGHT = {"r", "right", "rgt", "rt"}

# Checked in order: the first keyword found in the joined name wins, so
# specific words come before the words they contain ("forearm" before "arm").
_KEYWORDS: tuple[tuple[str, str], ...] = (
    ("thumb", "finger"), ("index", "finger"), ("middle", "finger"), ("ring", "finger"),
    ("pinky", "finger"), ("little", "finger"), ("finger", "finger"), ("palm", "finger"),
    ("hipjoint", "pelvis"), ("pelvis", "pelvis"), ("hips", "pelvis"), ("hip", "thigh"),
    ("upleg", "thigh"), ("upperleg", "thigh"), ("thigh", "thigh"), ("femur", "thigh"),
    ("lowerleg", "shin"), ("shin", "shin"), ("calf", "shin"), ("knee", "shin"), ("tibia", "shin"),
    ("toe", "toe"), ("ball", "toe"), ("foot", "foot"), ("ankle", "foot"), ("heel", "foot"),
    ("leg", "shin"),
    ("clavicle", "clavicle"), ("collar", "clavicle"), ("shoulder", "clavicle"),
    ("forearm", "forearm"), ("lowerarm", "forearm"), ("elbow", "forearm"),
    ("upperarm", "upper_arm"), ("humerus", "upper_arm"), ("arm", "upper_arm"),
    ("hand", "hand"), ("wrist", "hand"),
    ("neck", "neck"), ("head", "head"), ("skull", "head"),
    ("chest", "chest"), ("thorax", "chest"), ("upperback", "chest"),
    ("lowerback", "spine"), ("spine", "spine"), ("abdomen", "spine"), ("torso", "spine"),
    ("waist", "spine"), ("back", "spine"),
)


@dataclass(frozen=True)
class BonePart:
    """What a bone is: its segment kind and its side.

    Attributes:
        segment: one of ``SEGMENTS``.
        side: ``"L"``, ``"R"`` or ``""`` (on the midline, or unknown).
    """

    segment: str   # one of SEGMENTS
    side: str      # "L", "R" or ""

    @property
    def group(self) -> str:
        """The coarse body part used for per-part gains."""
        if self.segment in ("clavicle", "upper_arm", "forearm", "hand", "finger"):
            return "arm_l" if self.side != "R" else "arm_r"
        if self.segment in ("thigh", "shin", "foot", "toe"):
            return "leg_l" if self.side != "R" else "leg_r"
        if self.segment in ("neck", "head"):
            return "head"
        return "spine"


def _tokens(name: str) -> list[str]:
    s = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", name)
    s = re.sub(r"([A-Z])([A-Z][a-z])", r"\1 \2", s)
    return [t for t in re.split(r"[^A-Za-z0-9]+", s.lower()) if t]


def parse_name(name: str) -> tuple[str | None, str, int | None]:
    """(segment or None, side, trailing number) from a bone name alone.

    Args:
        name: the bone's name, e.g. ``"mixamorig:LeftForeArm"`` or ``"DEF-spine.003"``.

    Returns:
        ``(segment, side, number)``: one of ``SEGMENTS`` or None when no keyword matches; ``"L"``, ``"R"``
        or ``""``; the name's last number (``3`` for ``spine.003``) or None.
    """
    tokens = _tokens(name)
    while tokens and tokens[0] in _PREFIXES and len(tokens) > 1:
        tokens = tokens[1:]
    side = ""
    words = []
    number = None
    for t in tokens:
        if t in _SIDE_LEFT:
            side = side or "L"
        elif t in _SIDE_RIGHT:
            side = side or "R"
        elif t.isdigit():
            number = int(t)
        else:
            m = re.fullmatch(r"([a-z]+?)(\d+)", t)
            if m:
                words.append(m.group(1))
                number = int(m.group(2))
            else:
                words.append(t)
    joined = "".join(words)
    # "lthigh"/"rleg" style single-letter side prefixes glued to the word.
    if not side and len(joined) > 2 and joined[0] in "lr" and any(joined[1:].startswith(k) for k, _ in _KEYWORDS):
        side, joined = joined[0].upper(), joined[1:]
    segment = None
    for keyword, seg in _KEYWORDS:
        if keyword in joined:
            segment = seg
            break
    if segment == "pelvis" and joined.startswith("hip") and side:
        segment = "pelvis"  # CMU LHipJoint: the pelvis' hip-socket offset bone
    return segment, side, number


def name_segment(name: str) -> str | None:
    """The segment a bone's name alone gives (Rigify's numbered spine included), or None.

    Args:
        name: the bone's name.

    Returns:
        One of ``SEGMENTS``, or None when the name says nothing.
    """
    return _rigify_spine(name, parse_name(name))


def _rigify_spine(name: str, parsed: tuple[str | None, str, int | None]) -> str | None:
    """Rigify numbers its whole spine: spine(.000)=pelvis ... .004/.005 neck, .006 head."""
    if parsed[0] == "spine" and name.lower().startswith("def-spine"):
        k = parsed[2] or 0
        return "pelvis" if k == 0 else "spine" if k <= 2 else "chest" if k == 3 else "neck" if k <= 5 else "head"
    return parsed[0]


def recognise(names: tuple[str, ...], parents: np.ndarray, heads: np.ndarray) -> list[BonePart]:
    """Segment and side for every bone: names first, topology for the rest.

    ``heads`` are world positions in a representative (captured) pose; the
    topology fallback uses them to tell up from down and left from right.

    Args:
        names: (n,) bone names, parents first.
        parents: (n,) parent index per bone, -1 for the root (bone 0).
        heads: (n, 3) bone heads, world, m.

    Returns:
        One part per bone, in bone order; the root is always the pelvis, and unrecognised bones are
        ``"other"``.
    """
    n = len(names)
    parsed = [parse_name(nm) for nm in names]
    segments: list[str | None] = [p[0] for p in parsed]
    sides = [p[1] for p in parsed]

    for i, nm in enumerate(names):
        segments[i] = _rigify_spine(nm, parsed[i])
    segments[0] = segments[0] if segments[0] == "pelvis" else "pelvis"

    children = [[c for c in range(n) if parents[c] == i] for i in range(n)]
    if any(s is None for s in segments):
        _fill_from_topology(segments, sides, parents, children, heads)

    # The spine bone that carries the shoulders and neck is the chest.
    for i in range(n):
        if segments[i] == "spine" and any(segments[c] in ("clavicle", "neck", "upper_arm") for c in children[i]):
            segments[i] = "chest"
    side_axis = _side_axis(heads, parents, segments, sides)
    for i in range(n):
        seg = segments[i] or "other"
        segments[i] = seg
        if not sides[i] and seg not in ("pelvis", "spine", "chest", "neck", "head", "other"):
            p = int(parents[i])
            while p >= 0 and not sides[p] and segments[p] not in ("pelvis", "spine", "chest"):
                p = int(parents[p])
            sides[i] = sides[p] if p >= 0 and sides[p] else _side_from_position(heads[i], heads[0], side_axis)
    return [BonePart(segments[i] or "other", sides[i]) for i in range(n)]


def _side_axis(heads: np.ndarray, parents: np.ndarray, segments: list, sides: list) -> np.ndarray:
    """World direction pointing to the figure's left.

    From the named sides if there are any, else from the feet (toes point
    forward, left = up x forward), else Blender's convention of a figure
    facing -Y, whose left is +X.
    """
    left = [heads[i] for i in range(len(heads)) if sides[i] == "L"]
    right = [heads[i] for i in range(len(heads)) if sides[i] == "R"]
    if left and right:
        axis = np.mean(left, axis=0) - np.mean(right, axis=0)
        axis[2] = 0.0
        if np.linalg.norm(axis) > 1e-6:
            return axis / np.linalg.norm(axis)
    forward = np.zeros(3)
    for i, seg in enumerate(segments):
        if seg == "toe" and parents[i] >= 0 and segments[parents[i]] == "foot":
            forward += heads[i] - heads[parents[i]]
    forward[2] = 0.0
    if np.linalg.norm(forward) > 1e-6:
        left_axis = np.cross([0.0, 0.0, 1.0], forward)
        return left_axis / np.linalg.norm(left_axis)
    return np.array([1.0, 0.0, 0.0])


def _side_from_position(head: np.ndarray, root: np.ndarray, side_axis: np.ndarray) -> str:
    d = float(np.dot(head - root, side_axis))
    return "" if abs(d) < 1e-3 else ("L" if d > 0 else "R")


def _chain_down(start: int, children: list[list[int]], heads: np.ndarray) -> list[int]:
    chain = [start]
    while children[chain[-1]]:
        chain.append(max(children[chain[-1]], key=lambda c: _subtree_size(c, children)))
    return chain


def _subtree_size(i: int, children: list[list[int]]) -> int:
    return 1 + sum(_subtree_size(c, children) for c in children[i])


def _fill_from_topology(segments: list, sides: list, parents: np.ndarray,
                        children: list[list[int]], heads: np.ndarray) -> None:
    """Label unnamed bones: root branches going down are legs, the one going up is the spine."""
    root = 0
    branches = children[root]
    if not branches:
        return
    def reach(i: int) -> tuple[float, float]:
        zs = [heads[i][2]]
        stack = list(children[i])
        while stack:
            c = stack.pop()
            zs.append(heads[c][2])
            stack.extend(children[c])
        return min(zs), max(zs)
    spine_branch = max(branches, key=lambda b: reach(b)[1])
    for b in branches:
        if b == spine_branch:
            continue
        chain = _chain_down(b, children, heads)
        labels = _leg_labels(len(chain))
        for bone, label in zip(chain, labels):
            if segments[bone] is None:
                segments[bone] = label
        _label_rest(b, children, segments, "toe")
    # Spine branch: the chain to the highest leaf is spine..neck..head; the
    # other branches off it are arms.
    chain = [spine_branch]
    while children[chain[-1]]:
        chain.append(max(children[chain[-1]], key=lambda c: reach(c)[1]))
    m = len(chain)
    for k, bone in enumerate(chain):
        if segments[bone] is None:
            segments[bone] = ("head" if k == m - 1 else "neck" if k == m - 2 and m >= 4
                              else "chest" if k == m - 3 else "spine")
    for bone in chain:
        for c in children[bone]:
            if c in chain:
                continue
            arm = _chain_down(c, children, heads)
            for b2, label in zip(arm, _arm_labels(len(arm))):
                if segments[b2] is None:
                    segments[b2] = label
            _label_rest(c, children, segments, "finger")


def _label_rest(start: int, children: list[list[int]], segments: list, label: str) -> None:
    stack = [start]
    while stack:
        i = stack.pop()
        if segments[i] is None:
            segments[i] = label
        stack.extend(children[i])


def _leg_labels(n: int) -> list[str]:
    base = ["thigh", "shin", "foot", "toe"]
    if n > 4:  # a hip-socket offset bone first
        return ["pelvis"] * (n - 4) + base
    return base[:n]


def _arm_labels(n: int) -> list[str]:
    base = ["clavicle", "upper_arm", "forearm", "hand"]
    if n >= 4:
        return base + ["finger"] * (n - 4)
    return base[4 - n:]


def bone_groups(parts: list[BonePart], names: tuple[str, ...], overrides: dict[str, str] | None = None) -> list[str]:
    """Each bone's body-part group (GROUPS): its recognised part's, with the user's assignments on top.

    Args:
        parts: (n,) the recognised part of each bone (``recognise``).
        names: (n,) the bone names, in the same order.
        overrides: bone name -> group (one of ``GROUPS``); names of bones not simulated are ignored.

    Returns:
        (n,) one of ``GROUPS`` per bone.

    Raises:
        InvalidSetting: an override names a group outside ``GROUPS``.
    """
    groups = [p.group for p in parts]
    index = {n: i for i, n in enumerate(names)}
    for bone, group in (overrides or {}).items():
        if group not in GROUPS:
            raise InvalidSetting.choice(f"body part of bone '{bone}'", group, GROUPS)
        if bone in index:  # bones that are not simulated have nothing to assign
            groups[index[bone]] = group
    return groups
