"""Which bones of an armature are the body to simulate, and how they hang together.

The body is the deform skeleton as Blender evaluates it. Control rigs parent their deform bones to
mechanism bones (Rigify: ``DEF-upper_arm.L`` under ``ORG-shoulder.L``), so a deform bone's body parent
is its nearest deform ancestor, or the deform bone that an ancestor stands for: the ``DEF-`` namesake of
an ``ORG-``/``MCH-`` bone, or the deform bone copying that ancestor's transforms. Non-deform bones
(IK targets, helpers, controls, wherever they are parented) never take part. Below the head (face, eyes,
jaw) and ``_end`` marker leaves nothing is simulated: those bones follow their parent.
"""
from __future__ import annotations

import re

import numpy as np

from ..sim.body_parts import name_segment
from ..sim.errors import InvalidSkeleton

STATIC_TOLERANCE = 1e-5
_MECHANISM_PREFIX = re.compile(r"^(ORG|MCH|CTRL|CTL|DRV|TGT)[-_.]", re.IGNORECASE)
_END_MARKER = re.compile(r"(^|[^a-z])(end|end_?site|tip)$", re.IGNORECASE)
# A second deform tree is a second body, not a prop, when it has this many bones named as body segments.
BODY_SEGMENTS_FOR_A_TREE = 3
_BODY = {"pelvis", "spine", "chest", "neck", "head", "clavicle", "upper_arm", "forearm", "hand", "thigh", "shin",
         "foot"}


def choose(obj, bones, parents: list[int], pose: np.ndarray) -> tuple[list[int], list[int]]:
    """(kept bone indices parents-first, each one's parent as a position in that list, -1 at the root)."""
    deform = [i for i, b in enumerate(bones) if b.use_deform]
    if not deform:
        raise InvalidSkeleton(f"'{obj.name}' has no deform bones; tick Deform on the bones of the body "
                              "(Bone Properties > Deform)")
    chosen = getattr(getattr(obj, "stunt_double", None), "body_collection", "")
    if chosen:
        members = _collection_members(obj, chosen)
        deform = [i for i in deform if bones[i].name in members]
        if not deform:
            raise InvalidSkeleton(f"bone collection '{chosen}' of '{obj.name}' has no deform bones: pick the "
                                  "collection that holds the body's deform bones under Advanced > Body Bones, or "
                                  "clear it to simulate every deform bone")
    dparent = _deform_parents(obj, bones, parents, set(deform))
    children: dict[int, list[int]] = {i: [] for i in deform}
    for i in deform:
        if dparent[i] >= 0:
            children[dparent[i]].append(i)

    def subtree(i: int) -> list[int]:
        out, stack = [], [i]
        while stack:
            b = stack.pop()
            out.append(b)
            stack.extend(children[b])
        return out
    trees = sorted((subtree(r) for r in deform if dparent[r] < 0), key=len, reverse=True)
    bodies = [t for t in trees if sum(name_segment(bones[b].name) in _BODY for b in t) >= BODY_SEGMENTS_FOR_A_TREE]
    if len(bodies) > 1:
        listed = ", ".join(f"'{bones[t[0]].name}' ({len(t)} bones)" for t in bodies)
        raise InvalidSkeleton(
            f"the deform bones of '{obj.name}' form {len(bodies)} separate skeletons, rooted at {listed}; one "
            "armature must hold one body. Move another figure into its own armature (Edit Mode: select its "
            "bones, P > Selection), parent the roots of one body into one hierarchy (Ctrl+P > Keep Offset), or "
            "untick Deform on the bones that are not part of the figure")
    root = (bodies or trees)[0][0]
    root = _skip_containers(root, bones, children, pose)
    keep, order = [], [root]
    while order:  # breadth-first: parents before children in the body's own hierarchy
        i = order.pop(0)
        keep.append(i)
        if name_segment(bones[i].name) == "head" and i != root:
            continue  # face, eyes and jaw move with the head
        order.extend(_body_children(i, bones, children, dparent))
    keep = _parents_first(keep, dparent)
    slot = {b: k for k, b in enumerate(keep)}
    return keep, [slot[dparent[b]] if k else -1 for k, b in enumerate(keep)]


def _body_children(i: int, bones, children: dict[int, list[int]], dparent: dict[int, int]) -> list[int]:
    """Bone i's children in the body: end markers left out, a limb's twist segments (``DEF-thigh.L.001``
    under ``DEF-thigh.L``) merged into it, their own children hanging from i (``dparent`` updated)."""
    out = []
    for c in sorted(children[i]):
        if _end_marker(bones[c], children[c]):
            continue
        if _twist_segment(bones[i].name, bones[c].name):
            for g in _body_children(c, bones, children, dparent):
                dparent[g] = i
                out.append(g)
            continue
        out.append(c)
    return out


_TWIST_SUFFIX = re.compile(r"^(.*?)(\.\d{3})?$")
_LIMBS = {"upper_arm", "forearm", "thigh", "shin"}


def _twist_segment(parent: str, child: str) -> bool:
    """A B-bone or twist segment of a limb bone: the same name with a Blender number (``.001``) after it."""
    base_p, base_c = _TWIST_SUFFIX.match(parent).group(1), _TWIST_SUFFIX.match(child).group(1)
    return base_p == base_c and child != parent and name_segment(child) in _LIMBS


def _collection_members(obj, name: str) -> set[str]:
    collections = getattr(obj.data, "collections_all", None) or getattr(obj.data, "collections", None)
    coll = collections.get(name) if collections is not None else None
    if coll is None:
        names = ", ".join(repr(c.name) for c in (collections or ())) or "none"
        raise InvalidSkeleton(f"Body Bones names bone collection '{name}', which '{obj.data.name}' does not have "
                              f"(its collections: {names}); pick one or clear the field")
    return {b.name for b in coll.bones}


def _parents_first(keep: list[int], dparent: dict[int, int]) -> list[int]:
    """The armature's own bone order where it already puts every body parent first, else a stable sort."""
    ordered, placed, pending = [], set(), sorted(keep)
    while pending:
        rest = []
        for b in pending:
            if b == keep[0] or dparent[b] in placed:
                ordered.append(b)
                placed.add(b)
            else:
                rest.append(b)
        if len(rest) == len(pending):
            raise AssertionError("body bones without a kept parent")
        pending = rest
    return ordered


def _deform_parents(obj, bones, parents: list[int], deform: set[int]) -> dict[int, int]:
    index = {b.name: i for i, b in enumerate(bones)}
    copies: dict[int, int] = {}  # a bone -> the deform bone copying its transforms
    for i in deform:
        pb = obj.pose.bones.get(bones[i].name)
        for con in (pb.constraints if pb is not None else ()):
            if con.type == 'COPY_TRANSFORMS' and getattr(con, "target", None) == obj and con.subtarget in index:
                copies.setdefault(index[con.subtarget], i)

    def stands_for(a: int) -> int:
        if a in deform:
            return a
        m = _MECHANISM_PREFIX.match(bones[a].name)
        if m:
            twin = index.get("DEF-" + bones[a].name[m.end():])
            if twin is not None and twin in deform:
                return twin
        return copies.get(a, -1)

    def ancestors(i: int):
        a = parents[i]
        while a >= 0:
            yield a
            a = parents[a]

    out: dict[int, int] = {}
    for i in deform:
        out[i] = -1
        for a in ancestors(i):
            d = stands_for(a)
            # A stand-in must not hang below the bone itself (that would close a loop).
            if d >= 0 and d != i and i not in set(ancestors(d)):
                out[i] = d
                break
    # Break any loop the stand-ins still made.
    for i in deform:
        seen, b = set(), i
        while b >= 0 and b not in seen:
            seen.add(b)
            b = out[b]
        if b >= 0:
            out[i] = -1
    return out


def _skip_containers(root: int, bones, children: dict[int, list[int]], pose: np.ndarray) -> int:
    """Step past static container roots (a BVH ``joint_Root``) to the figure's own root."""
    while len(children[root]) == 1 and name_segment(bones[root].name) != "pelvis":
        static = np.ptp(pose[:, root, :3, :], axis=0).max() < STATIC_TOLERANCE
        named_root = name_segment(bones[children[root][0]].name) == "pelvis"
        if not (static or named_root):
            break
        root = children[root][0]
    return root


def _end_marker(bone, children: list[int]) -> bool:
    """An importer's leaf marker (FBX ``Head_end``, Mixamo ``HeadTop_End``): a joint, not a body."""
    return not children and bool(_END_MARKER.search(bone.name))
