"""Measure what Blender PLAYS after a bake: depsgraph-evaluated poses, frame by frame.

No knowledge of sim/: every number comes from stepping the scene with
``scene.frame_set`` and reading the evaluated pose bones and objects, so the
NLA result is measured as an animator sees it, blend windows and frames after
the range included. One pass over the frames samples every armature and
collider asked for (``sample``); the checks are then numpy on those arrays.

Units: metres, world space; frames are scene frames.

The body: every bone of an armature is a capsule from its head to its tail
with a radius per bone (``segment_radius``: the add-on humanoid's capsule
radii for a 1.75 m adult, by bone-name keyword, scaled by ``figure_height``,
the body's largest extent over the sampled frames; pass ``radii=`` to use a constant such as 0.04, a dict or a callable
instead); a bone with no children is cut to ``END_LENGTH`` (Blender invents
tails for zero-length BVH end joints). A static container root (a BVH ``joint_Root`` that never moves) is
not part of the body (``body_bones``), nor are bones shorter than 1 mm with no
children (end markers).

The colliders: each mesh is its oriented bounding box (the object's local
``bound_box`` through its evaluated world matrix), so a Sphere or Capsule
collider is measured by its box (a conservative over-estimate) and a Terrain
mesh should not be passed.

Penetration depth of a capsule (segment, radius r) into a box is
``r - min over the segment of the box's signed distance`` when positive: the
overlap along the contact normal, the way MuJoCo reports a contact. A capsule
whose axis is inside the box goes deeper than r.

    pb = sample(scene, range(40, 141), armatures=[walker], colliders=[wall, car])
    depth = static_penetration(pb, "Walker")              # (F,) m, max over Static boxes
    hips = pb.armatures["Walker"].position("pelvis")      # (F, 3) m
    frames, dist = close_frames(pb, "Kicker", "foot_r", "Receiver", "head", 0.1)
    step, bone = max_displacement(pb.armatures["Walker"])  # (F-1,) m, and which bone
    hits = contact_frames(pb, "Walker", "Car")             # frames where any capsule is inside the car
    v = bone_speed(pb.armatures["Receiver"], "head", fps)  # (F-1,) m/s
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import bpy
import numpy as np

# Capsule radii (m) of the add-on's humanoid for a 1.75 m adult, per body segment (copied from the
# add-on's anthropometry table so the checks measure the same body without importing sim/).
SEGMENT_RADII = {
    "pelvis": 0.085, "spine": 0.085, "chest": 0.100, "neck": 0.050, "head": 0.095, "clavicle": 0.040,
    "upper_arm": 0.045, "forearm": 0.035, "hand": 0.030, "finger": 0.012, "thigh": 0.070, "shin": 0.050,
    "foot": 0.030, "toe": 0.018, "other": 0.030,
}
# The add-on's feet are boxes whose sole lies a ball-of-foot height under the toe joint, not capsules: a
# capsule of the foot's full width (0.045) around the ankle-to-ball line reaches a centimetre or more under
# that sole, so feet and toes are measured with their boxes' half-thickness instead.
REFERENCE_HEIGHT = 1.75
# Longest capsule (m, 1.75 m adult) of a bone with no children. Blender invents tails for zero-length
# BVH end joints (Bandai's Toes_L gets 118 mm, pointing wherever its parent pointed in the rest pose,
# and then reaches 3 cm into the floor on a swing), so end bones are cut to about the real segment.
END_LENGTH = {"toe": 0.06, "finger": 0.04, "hand": 0.10, "head": 0.12, "foot": 0.16}

# The first keyword found in the lower-cased bone name wins (specific words before those they contain).
_KEYWORDS = (
    ("thumb", "finger"), ("index", "finger"), ("middle", "finger"), ("ring", "finger"), ("pinky", "finger"),
    ("finger", "finger"), ("hipjoint", "pelvis"), ("pelvis", "pelvis"), ("hips", "pelvis"), ("hip", "thigh"),
    ("upleg", "thigh"), ("upperleg", "thigh"), ("thigh", "thigh"), ("lowerleg", "shin"), ("shin", "shin"),
    ("calf", "shin"), ("knee", "shin"), ("toe", "toe"), ("ball", "toe"), ("foot", "foot"), ("ankle", "foot"),
    ("leg", "shin"), ("clavicle", "clavicle"), ("collar", "clavicle"), ("shoulder", "clavicle"),
    ("forearm", "forearm"), ("lowerarm", "forearm"), ("elbow", "forearm"), ("upperarm", "upper_arm"),
    ("arm", "upper_arm"), ("hand", "hand"), ("wrist", "hand"), ("neck", "neck"), ("head", "head"),
    ("chest", "chest"), ("thorax", "chest"), ("upperback", "chest"), ("spine", "spine"), ("back", "spine"),
    ("abdomen", "spine"), ("torso", "spine"), ("waist", "spine"),
)


def segment_of(name: str) -> str:
    """The body segment a bone name suggests ("other" when none)."""
    low = name.lower().split(":")[-1]
    for word, segment in _KEYWORDS:
        if word in low:
            return segment
    return "other"


def side_of(name: str) -> str:
    """"L", "R" or "" from a bone name (``Foot_L``, ``LeftFoot``, ``mixamorig:LeftFoot``, ``thigh.L``,
    ``LHipJoint``)."""
    base = name.split(":")[-1]
    low = base.lower()
    if low.startswith("left") or re.search(r"(^|[._\- ])l$|(^|[._\- ])l[._\- ]|left", low):
        return "L"
    if low.startswith("right") or re.search(r"(^|[._\- ])r$|(^|[._\- ])r[._\- ]|right", low):
        return "R"
    if len(base) > 1 and base[0] in "LR" and base[1].isupper():  # CMU LHipJoint, RFoot
        return base[0]
    return ""


def segment_radius(name: str, height: float = REFERENCE_HEIGHT) -> float:
    """Capsule radius (m) for a bone of a figure ``height`` metres tall."""
    return SEGMENT_RADII[segment_of(name)] * height / REFERENCE_HEIGHT


# Sampling -----------------------------------------------------------------------------------------

@dataclass
class ArmatureTrack:
    """One armature as Blender plays it."""

    name: str
    frames: np.ndarray       # (F,) scene frames
    bone_names: tuple        # pose bone order
    heads: np.ndarray        # (F, nb, 3) world heads, m
    tails: np.ndarray        # (F, nb, 3) world tails, m
    radii: np.ndarray        # (nb,) capsule radius per bone, m
    body: np.ndarray         # (nb,) bool: the bones that count as the body (see body_bones)
    ends: np.ndarray = None  # (F, nb, 3) capsule ends: the tails, end bones cut to END_LENGTH
    starts: np.ndarray = None  # (F, nb, 3) capsule starts: the heads, but a head is a sphere (see sample)
    rotations: np.ndarray = None  # (F, nb, 3, 3) world rotation of each pose bone (unit columns)
    shapes: dict = None      # the bake's own collision shapes per bone (``body_shapes``), None without a bake

    def index(self, bone: str) -> int:
        """Index of a bone by name, or by part: "pelvis", "head", "neck", "chest", "foot_l", "hand_r",
        "toe_l", "shin_r", ... (segment and side recognised from the names)."""
        if bone in self.bone_names:
            return self.bone_names.index(bone)
        return self.bone_names.index(find_bone(self.bone_names, bone))

    def position(self, bone: str, point: str = "head") -> np.ndarray:
        """(F, 3) world position of a bone's ``head``, ``tail`` or ``mid``-point, m."""
        i = self.index(bone)
        if point == "head":
            return self.heads[:, i].copy()
        if point == "tail":
            return self.tails[:, i].copy()
        if point == "mid":
            return 0.5 * (self.heads[:, i] + self.tails[:, i])
        raise ValueError(f"point must be head, tail or mid, not {point!r}")


@dataclass
class BoxTrack:
    """One collider's oriented bounding box as Blender plays it."""

    name: str
    role: str                # the collider role ("STATIC", "DYNAMIC", "KINEMATIC") or "NONE"
    frames: np.ndarray       # (F,)
    centres: np.ndarray      # (F, 3) world, m
    axes: np.ndarray         # (F, 3, 3) unit box axes as columns
    half: np.ndarray         # (F, 3) half extents along the axes, m


@dataclass
class Playback:
    frames: np.ndarray
    armatures: dict = field(default_factory=dict)   # name -> ArmatureTrack
    boxes: dict = field(default_factory=dict)       # name -> BoxTrack

    def static_boxes(self) -> list:
        return [b for b in self.boxes.values() if b.role == 'STATIC']


def find_bone(names, part: str) -> str:
    """The bone of ``names`` for a part: "pelvis"/"hips", "head", "neck", or a segment with a side
    ("foot_l", "hand_r", "toe_l", "shin_r", "thigh_l", "forearm_r", ...). The first match in order."""
    key = part.lower()
    if key == "hips":
        key = "pelvis"
    segment, side = (key[:-2], key[-1].upper()) if key[-2:] in ("_l", "_r") else (key, "")
    matches = [n for n in names if segment_of(n) == segment and (not side or side_of(n) == side)]
    if segment == "pelvis":  # CMU's LHipJoint/RHipJoint are pelvis pieces; the unsided bone is the pelvis
        matches = sorted(matches, key=lambda n: side_of(n) != "")
    if not matches:
        raise KeyError(f"no bone for {part!r} among {len(names)} bones")
    return matches[0]


def body_bones(obj, heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """(nb,) bool over ``obj.pose.bones``: the bones that count as the body.

    Not counted: a static container root (a parentless bone, not a pelvis, with a single child, whose
    head and tail never move over the sampled ``heads``/``tails``, (F, nb, 3); the bake's recorded
    ``root_bone`` decides first when there is one) and childless bones under 1 mm (end markers).
    """
    pose = obj.pose.bones
    names = [pb.name for pb in pose]
    keep = np.ones(len(names), dtype=bool)
    root = _recorded_root(obj)
    if root is not None:
        inside = {root} | {b.name for b in obj.data.bones[root].children_recursive}
        keep = np.array([n in inside for n in names])
    else:
        for b in obj.data.bones:
            if b.parent is not None:
                continue
            while len(b.children) == 1 and segment_of(b.name) != "pelvis":
                i = names.index(b.name)
                if np.ptp(heads[:, i], axis=0).max() > 1e-5 or np.ptp(tails[:, i], axis=0).max() > 1e-5:
                    break
                keep[i] = False
                b = b.children[0]
    for i, b in enumerate(obj.data.bones[n] for n in names):
        if b.length < 1e-3 and not b.children:
            keep[i] = False
    return keep


def _bake_record(obj):
    """The bake's record on the "Stunt Double" strip's action, or None."""
    ad = obj.animation_data
    track = ad.nla_tracks.get("Stunt Double") if ad is not None else None
    if track is None or not len(track.strips) or track.strips[0].action is None:
        return None
    return track.strips[0].action.get("stunt_double")


def _recorded_root(obj) -> str | None:
    meta = _bake_record(obj)
    root = meta.get("root_bone") if meta is not None else None
    return root if isinstance(root, str) and root in obj.data.bones else None


def recorded_shapes(obj) -> dict | None:
    """The bake record's ``body_shapes`` (bone -> kind, size, pos, quat in the bone's frame), or None."""
    meta = _bake_record(obj)
    shapes = meta.get("body_shapes") if meta is not None else None
    if shapes is None:
        return None
    return {bone: {key: np.asarray(list(value[key]), dtype=float) for key in ("kind", "size", "pos", "quat")}
            for bone, value in shapes.items()}


def figure_height(heads: np.ndarray, body: np.ndarray) -> float:
    """Largest extent (m) of the body's bone heads along any world axis over the sampled frames (the
    add-on measures its figure the same way: a rest pose can lie along X, upright frames give the
    standing height)."""
    pts = heads[:, body] if body.any() else heads
    return max(float(np.max(np.ptp(pts, axis=1))), 0.1)


def _radii(obj, radii, height: float) -> np.ndarray:
    names = [pb.name for pb in obj.pose.bones]
    if radii is None:
        return np.array([segment_radius(n, height) for n in names])
    if callable(radii):
        return np.array([float(radii(n)) for n in names])
    if isinstance(radii, dict):
        default = radii.get("*", SEGMENT_RADII["other"])
        return np.array([float(radii.get(n, default)) for n in names])
    return np.full(len(names), float(radii))


def _capsule_ends(obj, heads: np.ndarray, tails: np.ndarray, height: float) -> np.ndarray:
    ends = tails.copy()
    for i, pb in enumerate(obj.pose.bones):
        cap = END_LENGTH.get(segment_of(pb.name)) if not pb.bone.children else None
        if cap is None:
            continue
        d = tails[:, i] - heads[:, i]
        length = np.linalg.norm(d, axis=-1, keepdims=True)
        limit = cap * height / REFERENCE_HEIGHT
        ends[:, i] = heads[:, i] + d * np.minimum(1.0, limit / np.maximum(length, 1e-12))
    return ends


def _head_spheres(obj, track: ArmatureTrack) -> None:
    """The head as the add-on builds it: a sphere of the head's radius, its centre max(0.8 r, half the
    bone's length) along the bone, not a capsule fat from the neck joint up."""
    starts, ends = track.heads.copy(), track.ends.copy()
    for i, pbone in enumerate(obj.pose.bones):
        if segment_of(pbone.name) != "head":
            continue
        d = track.tails[:, i] - track.heads[:, i]
        length = np.linalg.norm(d, axis=-1, keepdims=True)
        along = np.maximum(0.8 * track.radii[i], 0.5 * length)
        centre = track.heads[:, i] + d / np.maximum(length, 1e-12) * along
        starts[:, i] = ends[:, i] = centre
    track.starts, track.ends = starts, ends


def sample(scene, frames, armatures=(), colliders=(), radii=None) -> Playback:
    """Step ``scene`` through ``frames`` once and record every armature's bones and every collider's box.

    ``colliders`` defaults to none; pass ``scene_colliders(scene)`` for all of them. ``radii``: None
    (``segment_radius``), a number, a dict (bone -> m, "*" for the rest) or a callable(name) -> m.
    The scene's current frame is restored.
    """
    frames = np.asarray(list(frames), dtype=int)
    F = len(frames)
    arms = list(armatures)
    cols = list(colliders)
    nbs = [len(o.pose.bones) for o in arms]
    heads = [np.empty((F, n, 3)) for n in nbs]
    tails = [np.empty((F, n, 3)) for n in nbs]
    bufs = [np.empty(n * 3) for n in nbs]
    mats = [np.empty((F, n, 3, 3)) for n in nbs]
    mbufs = [np.empty(n * 16) for n in nbs]
    cm = np.empty((len(cols), F, 4, 4))
    boxes = np.empty((len(cols), F, 8, 3))
    keep = scene.frame_current, scene.frame_subframe
    try:
        for k, f in enumerate(frames):
            scene.frame_set(int(f))
            for a, obj in enumerate(arms):
                m = np.array(obj.matrix_world)
                obj.pose.bones.foreach_get("head", bufs[a])
                heads[a][k] = bufs[a].reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
                obj.pose.bones.foreach_get("tail", bufs[a])
                tails[a][k] = bufs[a].reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
                obj.pose.bones.foreach_get("matrix", mbufs[a])  # column-major 4x4 per bone, armature space
                mats[a][k] = m[:3, :3] @ mbufs[a].reshape(-1, 4, 4).transpose(0, 2, 1)[:, :3, :3]
            if cols:
                depsgraph = bpy.context.evaluated_depsgraph_get() if scene == bpy.context.scene else \
                    scene.view_layers[0].depsgraph
                for c, obj in enumerate(cols):
                    ev = obj.evaluated_get(depsgraph)
                    cm[c, k] = np.array(ev.matrix_world)
                    boxes[c, k] = np.array([tuple(v) for v in ev.bound_box])
    finally:
        scene.frame_set(keep[0], subframe=keep[1])
    pb = Playback(frames=frames)
    for a, obj in enumerate(arms):
        body = body_bones(obj, heads[a], tails[a])
        height = figure_height(heads[a], body)
        pb.armatures[obj.name] = ArmatureTrack(
            name=obj.name, frames=frames, bone_names=tuple(b.name for b in obj.pose.bones), heads=heads[a],
            tails=tails[a], radii=_radii(obj, radii, height), body=body,
            ends=_capsule_ends(obj, heads[a], tails[a], height),
            rotations=mats[a] / np.maximum(np.linalg.norm(mats[a], axis=-2, keepdims=True), 1e-12),
            shapes=recorded_shapes(obj))
        _head_spheres(obj, pb.armatures[obj.name])
    for c, obj in enumerate(cols):
        lo, hi = boxes[c].min(axis=1), boxes[c].max(axis=1)           # (F, 3) local
        centre_local, half_local = (lo + hi) / 2, (hi - lo) / 2
        rot = cm[c, :, :3, :3]
        scale = np.linalg.norm(rot, axis=1)                              # (F, 3) column norms
        props = getattr(obj, "stunt_double_collider", None)
        pb.boxes[obj.name] = BoxTrack(
            name=obj.name, role=props.role if props is not None else "NONE", frames=frames,
            centres=np.einsum("fij,fj->fi", rot, centre_local) + cm[c, :, :3, 3],
            axes=rot / np.maximum(scale[:, None, :], 1e-12), half=half_local * scale)
    return pb


def scene_colliders(scene, roles=('STATIC', 'DYNAMIC', 'KINEMATIC')) -> list:
    """Mesh objects of ``scene`` with a Stunt Double collider role among ``roles``, by name."""
    out = [o for o in scene.objects if o.type == 'MESH' and getattr(o, "stunt_double_collider", None) is not None
           and o.stunt_double_collider.role in roles]
    return sorted(out, key=lambda o: o.name)


def result_frames(obj, after: int = 30, before: int = 0) -> np.ndarray:
    """Scene frames of ``obj``'s Stunt Double strip (blend windows included), ``before`` earlier and
    ``after`` later (what plays once the bake ends)."""
    track = obj.animation_data.nla_tracks["Stunt Double"]
    lo = min(s.frame_start for s in track.strips)
    hi = max(s.frame_end for s in track.strips)
    return np.arange(int(np.floor(lo)) - before, int(np.ceil(hi)) + after + 1)


# Geometry -----------------------------------------------------------------------------------------

def box_sdf(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance (m) of ``points`` (..., 3) to oriented boxes broadcast against them (centre (..., 3),
    axes (..., 3, 3) columns, half (..., 3)): negative inside."""
    q = np.abs(np.einsum("...ji,...j->...i", axes, points - centre)) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0)


def segment_box_distance(a: np.ndarray, b: np.ndarray, centre, axes, half, iterations: int = 60) -> np.ndarray:
    """Minimal signed distance (m) from segments ``a``-``b`` (..., 3) to boxes; negative where the segment
    enters the box. The box's signed distance is convex along a line, so a golden-section search on the
    segment parameter finds its minimum (to about 1e-12 of the segment length)."""
    g = (np.sqrt(5.0) - 1.0) / 2.0
    lo = np.zeros(a.shape[:-1])
    hi = np.ones(a.shape[:-1])
    d = b - a

    def f(t):
        return box_sdf(a + t[..., None] * d, centre, axes, half)
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        left = f1 < f2          # the minimum lies in [lo, x2]: x1 becomes the new x2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new = np.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
        fn = f(new)
        x1, x2 = np.where(left, new, x2), np.where(left, x1, new)
        f1, f2 = np.where(left, fn, f2), np.where(left, f1, fn)
    ends = np.minimum(box_sdf(a, centre, axes, half), box_sdf(b, centre, axes, half))
    return np.minimum(np.minimum(f1, f2), ends)


def segment_distance(p0, p1, q0, q1) -> np.ndarray:
    """Distance (m) between segments p0-p1 and q0-q1, (..., 3) each, broadcast."""
    p0, p1, q0, q1 = (np.asarray(x, dtype=float) for x in (p0, p1, q0, q1))
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    # Ericson, Real-Time Collision Detection 5.1.9: s on the infinite lines (0 when parallel), t for that
    # s clamped to the segment, then s again for the clamped t.
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = np.clip(np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0), 0.0, 1.0)
    s = np.where(a > eps, np.clip((t * b - c) / np.where(a > eps, a, 1.0), 0.0, 1.0), 0.0)
    closest_p = p0 + s[..., None] * d1
    closest_q = q0 + t[..., None] * d2
    return np.linalg.norm(closest_p - closest_q, axis=-1)


# The checks ---------------------------------------------------------------------------------------

def penetration_by_bone(track: ArmatureTrack, box: BoxTrack) -> np.ndarray:
    """(F, nb) penetration depth (m, 0 when apart) of every body capsule into ``box`` at every frame."""
    assert np.array_equal(track.frames, box.frames), "sample the armature and the box together"
    starts = track.heads if track.starts is None else track.starts
    dist = segment_box_distance(starts, track.ends, box.centres[:, None], box.axes[:, None],
                                box.half[:, None])
    depth = np.maximum(track.radii[None, :] - dist, 0.0)
    depth[:, ~track.body] = 0.0
    return depth


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


BOX_SURFACE_STEPS = 7  # points per edge of a body box's surface grid, probed against a collider's box


def shape_poses(track: ArmatureTrack):
    """Per recorded shape: (bone index, MuJoCo kind, size (3,), centres (F, 3), rotations (F, 3, 3)), placed by
    the played bones' heads and rotations, the way the bake's own physics placed them."""
    if track.shapes is None:
        raise ValueError(f"'{track.name}' has no Stunt Double bake with body shapes")
    out = []
    for bone, sh in track.shapes.items():
        if bone not in track.bone_names:
            continue
        i = track.bone_names.index(bone)
        rot_b, head = track.rotations[:, i], track.heads[:, i]
        for j, kind in enumerate(sh["kind"].astype(int)):
            local_r = _quat_matrix(sh["quat"][4 * j:4 * j + 4])
            centre = head + np.einsum("fij,j->fi", rot_b, sh["pos"][3 * j:3 * j + 3])
            out.append((i, int(kind), sh["size"][3 * j:3 * j + 3], centre, rot_b @ local_r))
    return out


def exact_penetration_by_shape(track: ArmatureTrack, box: BoxTrack) -> list[tuple[str, np.ndarray]]:
    """(bone, (F,) depth m) for every collision shape of the bake's figure into ``box``: spheres and capsules
    exactly, body boxes by a surface grid and the collider's corners (to well under a millimetre here)."""
    assert np.array_equal(track.frames, box.frames), "sample the armature and the box together"
    out = []
    c_box, a_box, h_box = box.centres, box.axes, box.half
    for i, kind, size, centre, rot in shape_poses(track):
        if kind == 2:    # sphere
            depth = size[0] - box_sdf(centre, c_box, a_box, h_box)
        elif kind == 3:  # capsule along its local z
            axis = rot[:, :, 2] * size[1]
            depth = size[0] - segment_box_distance(centre - axis, centre + axis, c_box, a_box, h_box)
        elif kind == 6:  # box: its surface points into the collider, the collider's corners into it
            n = BOX_SURFACE_STEPS
            g = np.linspace(-1.0, 1.0, n)
            grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
            grid = grid[np.abs(grid).max(axis=1) == 1.0] * size                     # (P, 3) on the surface
            points = centre[:, None] + np.einsum("fij,pj->fpi", rot, grid)
            into = -box_sdf(points, c_box[:, None], a_box[:, None], h_box[:, None]).min(axis=1)
            corners = np.stack(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij"), -1).reshape(-1, 3) * h_box[:, None]
            corner_points = c_box[:, None] + np.einsum("fij,fpj->fpi", a_box, corners)
            back = -box_sdf(corner_points, centre[:, None], rot[:, None], np.broadcast_to(size, centre.shape)[:, None])
            depth = np.maximum(into, back.max(axis=1))
        else:
            raise ValueError(f"no penetration test for geom kind {kind}")
        out.append((track.bone_names[i], np.maximum(depth, 0.0)))
    return out


def exact_static_penetration(pb: Playback, armature: str) -> tuple[np.ndarray, list]:
    """(F,) deepest penetration (m) of the bake's own body shapes into any Static box per frame, and per frame
    "bone -> box" of the deepest (None where nothing touches)."""
    track = pb.armatures[armature]
    deepest = np.zeros(len(pb.frames))
    where = [None] * len(pb.frames)
    for b in pb.static_boxes():
        for bone, depth in exact_penetration_by_shape(track, b):
            for f in np.flatnonzero(depth > deepest):
                deepest[f], where[f] = depth[f], f"{bone} -> {b.name}"
    return deepest, where


def penetration(track: ArmatureTrack, box: BoxTrack) -> np.ndarray:
    """(F,) maximal penetration depth (m) of the body into ``box`` per frame."""
    return penetration_by_bone(track, box).max(axis=1)


def static_penetration(pb: Playback, armature: str, boxes=None) -> dict:
    """Per Static box (or the named ``boxes``): (F,) maximal penetration depth (m) of ``armature``'s body."""
    track = pb.armatures[armature]
    chosen = pb.static_boxes() if boxes is None else [pb.boxes[n] for n in boxes]
    return {b.name: penetration(track, b) for b in chosen}


def max_static_penetration(pb: Playback, armature: str) -> tuple[np.ndarray, list]:
    """(F,) deepest penetration (m) into any Static box per frame, and per frame "bone -> box" of the
    deepest (None where nothing touches)."""
    track = pb.armatures[armature]
    boxes = pb.static_boxes()
    if not boxes:
        return np.zeros(len(pb.frames)), [None] * len(pb.frames)
    per = np.stack([penetration_by_bone(track, b) for b in boxes])     # (B, F, nb)
    flat = per.transpose(1, 0, 2).reshape(len(pb.frames), -1)
    k = np.argmax(flat, axis=1)
    depth = flat[np.arange(len(k)), k]
    nb = len(track.bone_names)
    where = [f"{track.bone_names[j % nb]} -> {boxes[j // nb].name}" if d > 0 else None for j, d in zip(k, depth)]
    return depth, where


def contact_frames(pb: Playback, armature: str, box: str, depth: float = 0.0) -> np.ndarray:
    """Frames where any body capsule of ``armature`` is more than ``depth`` m inside ``box`` (use it on
    a Kinematic or Dynamic collider's evaluated box for a contact-free check)."""
    return pb.frames[penetration(pb.armatures[armature], pb.boxes[box]) > depth]


def bone_positions(pb: Playback, armature: str, bones=("pelvis", "head", "foot_l", "foot_r", "hand_l", "hand_r"),
                   point: str = "head") -> dict:
    """{bone or part: (F, 3) world position, m} of named bones or parts (see ``ArmatureTrack.index``)."""
    track = pb.armatures[armature]
    return {b: track.position(b, point) for b in bones}


def bone_distance(pb: Playback, armature_a: str, bone_a: str, armature_b: str, bone_b: str) -> np.ndarray:
    """(F,) distance (m) between two bones' capsule axes (head to capsule end, radii not subtracted)."""
    a, b = pb.armatures[armature_a], pb.armatures[armature_b]
    i, j = a.index(bone_a), b.index(bone_b)
    sa = a.heads if a.starts is None else a.starts
    sb = b.heads if b.starts is None else b.starts
    return segment_distance(sa[:, i], a.ends[:, i], sb[:, j], b.ends[:, j])


def close_frames(pb: Playback, armature_a: str, bone_a: str, armature_b: str, bone_b: str,
                 within: float) -> tuple[np.ndarray, np.ndarray]:
    """(frames, distances): the frames where the two bones' segments are within ``within`` m of each other
    (a kicker's foot and a receiver's head: pass the sum of their radii plus a tolerance), and the
    distance at every sampled frame."""
    dist = bone_distance(pb, armature_a, bone_a, armature_b, bone_b)
    return pb.frames[dist <= within], dist


def max_displacement(track: ArmatureTrack, body_only: bool = True) -> tuple[np.ndarray, list]:
    """(F-1,) largest move (m) of any bone head or tail from one sampled frame to the next, and the bone
    that made it. Sample consecutive frames for a per-frame speed (m/frame)."""
    idx = np.flatnonzero(track.body) if body_only else np.arange(len(track.bone_names))
    moves = np.maximum(np.linalg.norm(np.diff(track.heads[:, idx], axis=0), axis=-1),
                       np.linalg.norm(np.diff(track.tails[:, idx], axis=0), axis=-1))   # (F-1, n)
    k = np.argmax(moves, axis=1)
    return moves[np.arange(len(k)), k], [track.bone_names[idx[j]] for j in k]


def bone_speed(track: ArmatureTrack, bone: str, fps: float, point: str = "head") -> np.ndarray:
    """(F-1,) speed (m/s) of a bone's head, tail or mid-point between sampled frames (any spacing),
    ``fps`` the scene's frames per second (``scene.render.fps / scene.render.fps_base``)."""
    p = track.position(bone, point)
    dt = np.diff(track.frames).astype(float) / float(fps)
    return np.linalg.norm(np.diff(p, axis=0), axis=-1) / dt
