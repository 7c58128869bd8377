"""A MuJoCo humanoid built from a skeleton with ``mujoco.MjSpec``.

Every bone becomes a body whose frame is the bone's rest frame (origin at the
head, +Y towards the tail), so a ball joint's quaternion is exactly the
bone's rotation relative to its rest pose. The root bone gets a free joint
and a 6-axis "virtual actuator": position actuators whose site transmission
is measured against a mocap body that carries the captured root pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import anthropometry as anth
from .anthropometry import ROOT_FORCE_G, ROOT_TORQUE
from . import quat
from .body_parts import BonePart, bone_groups, recognise
from .engine import GEOM_SOLMIX
from .errors import InvalidSetting, InvalidSkeleton
from .skeleton import Skeleton
from . import world as world_mod
from .collision import FOOT_PRIORITY, MAX_CHARACTERS, character_bits, world_bits
from .stance import CaptureStance, geom_bottoms_along, soles_along, stance_from_soles

ROOT_TARGET = "stunt_double_root_target"
FLOOR = "floor"
FLOOR_BODY = "floor_body"
FOOT_SOLREF = [0.005, 1.0]
FOOT_SOLIMP = [0.95, 0.99, 0.001, 0.5, 2.0]
CONTACT_SOLREF = [0.01, 1.0]  # stiffer than MuJoCo's 0.02 s so landings sink millimetres, not centimetres


@dataclass
class Humanoid:
    """One figure in a compiled model: where its bones, joints and actuators sit, and its body.

    Index arrays point into ``model`` (a scene's model when several figures share it). Fields not
    commented below:

    Attributes:
        spec: the spec the model was compiled from.
        model: the compiled model.
        skeleton: the simulated bones.
        parts: (n,) what each bone is, recognised from names and topology.
        foot_geoms: MuJoCo geoms of the soles (foot and toe bones).
        floor_geom: the floor plane's geom, -1 with no floor.
        floor_height: the floor's z, m (0 unless it stands at the capture's floor).
        figure_height: the figure's captured height plus the head's top, m.
        substeps: physics steps per control step.
        control_dt: the control step, s.
    """

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    skeleton: Skeleton
    parts: list[BonePart]
    groups: list[str]             # body part per bone for gains (recognised, then the user's overrides)
    body_ids: np.ndarray          # (n,) MuJoCo body of each bone
    joint_zero: np.ndarray        # (n-1, 4) rest-relative rotation at which each ball joint reads identity
    joint_ids: np.ndarray         # (n-1,) ball joint of bones 1..n-1
    joint_qpos: np.ndarray        # (n-1, 4) qpos indices of each ball joint
    joint_dofs: np.ndarray        # (n-1, 3) dof indices of each ball joint
    root_qpos: np.ndarray         # (7,)
    root_dofs: np.ndarray         # (6,)
    root_actuators: np.ndarray    # (6,) x, y, z, rx, ry, rz
    mocap_id: int
    masses: np.ndarray            # (n,) kg
    torque_limits: np.ndarray     # (n-1,) N*m
    foot_geoms: np.ndarray
    floor_geom: int
    floor_height: float
    figure_height: float
    substeps: int
    control_dt: float
    floor_mocap: int = -1         # the floor's mocap body when it follows the capture's stance height
    stance: CaptureStance | None = None  # where the captured feet stand, per control step
    # (K+1, n-1, 4) the input's joint_quats measured from joint_zero, as the ball joints read them
    zeroed_joint_quats: np.ndarray | None = None

    @property
    def total_mass(self) -> float:
        """The figure's mass, kg."""
        return float(self.masses.sum())

    @property
    def own_geoms(self) -> np.ndarray:
        """(ngeom,) bool over the model's geoms (a scene's, when it holds more): those on this figure's bodies."""
        return np.isin(self.model.geom_bodyid, self.body_ids)

    def to_xml(self) -> str:
        """The spec as MJCF.

        Returns:
            The MJCF XML text of the whole model.
        """
        return self.spec.to_xml()

    def body_shapes(self, model: mujoco.MjModel | None = None) -> dict[str, dict[str, list]]:
        """The collision shapes of each bone, in its body frame (the bone's head and world rotation).

        Args:
            model: a compiled model holding this figure (a scene's); the figure's own by default.

        Returns:
            Per bone name: ``kind`` (MuJoCo geom types: 2 sphere, 3 capsule, 6 box), ``size`` (3 per
            shape: radius; radius and half-length; half-sizes), ``pos`` (3 per shape) and ``quat`` (4 per
            shape, w first), all flat lists of floats, metres.
        """
        model = self.model if model is None else model
        out = {}
        for name, body in zip(self.skeleton.names, self.body_ids.tolist()):
            geoms = [g for g in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body])
                     if model.geom_contype[g] or model.geom_conaffinity[g]]
            if geoms:
                out[name] = {"kind": model.geom_type[geoms].astype(int).tolist(),
                             "size": model.geom_size[geoms].ravel().tolist(),
                             "pos": model.geom_pos[geoms].ravel().tolist(),
                             "quat": model.geom_quat[geoms].ravel().tolist()}
        return out


def figure_height(world_heads: np.ndarray) -> float:
    """Largest extent of the captured pose along any world axis, over the clip.

    The rest pose can be anything (Bandai's lies along X), so it is measured
    on the capture; upright frames give the standing height.

    Args:
        world_heads: (F, n, 3) captured bone heads, world, m.

    Returns:
        The largest head-to-head extent along x, y or z in any frame, m (no head top added).
    """
    # Bones first, so the extremes are elementwise maxima over the bones' frame arrays (5x np.ptp's axis-1 pass;
    # the same values, max and min pick them exactly).
    by_bone = np.ascontiguousarray(np.moveaxis(np.asarray(world_heads, dtype=float), 1, 0))
    return float(np.max(by_bone.max(axis=0) - by_bone.min(axis=0)))


@dataclass
class CharacterModelInput:
    """One figure to put in a scene: its skeleton, its capture and its body settings."""

    skeleton: Skeleton
    world_rot: np.ndarray      # (F, n, 3, 3) captured bone frames
    world_heads: np.ndarray    # (F, n, 3)
    joint_quats: np.ndarray    # (K+1, n-1, 4) reference, rest-relative, control steps 0..K
    root_qpos: np.ndarray      # (K+1, 7)
    body_mass: float = 70.0
    friction: float = 1.0
    part_overrides: dict | None = None
    limb_collisions: str = "NONE"   # self-collision pairs: NONE, LEGS or LIMBS
    height: float | None = None     # figure_height(world_heads) + the head's top, m, when the caller has it


def new_spec(control_dt: float, substeps: int) -> mujoco.MjSpec:
    """An empty scene spec with the physics options every model uses (implicitfast, elliptic cones, a light).

    Args:
        control_dt: the control step, s.
        substeps: physics steps per control step; the timestep is ``control_dt / substeps``.

    Returns:
        The spec, angles in radians.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "stunt_double"
    spec.compiler.degree = False
    spec.option.timestep = control_dt / substeps
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    spec.worldbody.add_light(pos=[0, 0, 6], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    return spec


def build_humanoid(skeleton: Skeleton, world_rot: np.ndarray, world_heads: np.ndarray,
                   joint_quats: np.ndarray, root_qpos: np.ndarray, *, body_mass: float = 70.0,
                   control_dt: float = 0.01, substeps: int = 4, friction: float = 1.0,
                   part_overrides: dict[str, str] | None = None, limb_collisions: str = "NONE") -> Humanoid:
    """One figure on its capture's floor (see ``build_scene`` for several, with props).

    Args:
        skeleton: the bones to simulate.
        world_rot: (F, n, 3, 3) captured bone rotations at scene rate, world.
        world_heads: (F, n, 3) captured bone heads at scene rate, world, m.
        joint_quats: (K+1, n-1, 4) rest-relative joint rotations at control rate (``Reference.joint_quats``).
        root_qpos: (K+1, 7) root position (m) and quaternion per control step.
        body_mass: the figure's mass, kg.
        control_dt: the control step, s.
        substeps: physics steps per control step.
        friction: sliding friction coefficient of the figure's geoms and the floor.
        part_overrides: bone name -> body-part group, on top of the recognised ones.
        limb_collisions: self-collision pairs, ``"NONE"``, ``"LEGS"`` or ``"LIMBS"``.

    Returns:
        The figure, its model compiled.
    """
    inp = CharacterModelInput(skeleton, world_rot, world_heads, joint_quats, root_qpos, body_mass, friction,
                              part_overrides, limb_collisions)
    return build_scene([inp], control_dt=control_dt, substeps=substeps)[0][0]


def build_scene(characters: list[CharacterModelInput], colliders=(), *, control_dt: float = 0.01,
                substeps: int = 4, ground: str = "CAPTURE") -> tuple[list[Humanoid], object]:
    """Figures, props and ground in one model; returns (humanoids, world).

    ``ground``: "CAPTURE" puts the plane at the first figure's capture floor
    (the lowest point of its foot geometry over the clip), "ZERO" at z = 0,
    "NONE" leaves only the colliders.

    Args:
        characters: the figures, 1 to ``MAX_CHARACTERS``; with several, their names get ``c<i>_`` prefixes.
        colliders: ``world.Collider`` objects: static, kinematic or dynamic props.
        control_dt: the control step, s.
        substeps: physics steps per control step.
        ground: ``"CAPTURE"``, ``"ZERO"`` or ``"NONE"``.

    Returns:
        ``(humanoids, world)``: one ``Humanoid`` per character, in order, all on one compiled model, and the
        resolved ``world.World`` of the colliders.

    Raises:
        InvalidSetting: no characters, too many, or an unknown ``ground``.
    """
    if not characters:
        raise InvalidSetting("a simulation needs at least one character")
    if len(characters) > MAX_CHARACTERS:
        raise InvalidSetting(f"at most {MAX_CHARACTERS} characters fit in one simulation, got {len(characters)}")
    if ground not in world_mod.GROUNDS:
        raise InvalidSetting.choice("ground", ground, world_mod.GROUNDS)
    spec = new_spec(control_dt, substeps)
    count = len(characters)
    prefixes = [""] if count == 1 else [f"c{i}_" for i in range(count)]
    pending = [_add_character(spec, inp, prefixes[i], character_bits(i, count)) for i, inp in enumerate(characters)]
    world = world_mod.add_colliders(spec, list(colliders), count, max(inp.friction for inp in characters))
    floor = None
    if ground != "NONE":
        ct, ca = world_bits(count, dynamic=False)
        # Alone on its capture's floor, a figure's floor follows the height its captured feet stand at
        # (a capture's floor drifts by centimetres); with props or other figures it stays put.
        moving = ground == "CAPTURE" and count == 1 and not colliders
        floor_parent = spec.worldbody.add_body(name=FLOOR_BODY, mocap=True) if moving else spec.worldbody
        floor = floor_parent.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                                        contype=ct, conaffinity=ca,
                                        friction=[characters[0].friction, 0.005, 0.0001],
                                        rgba=[0.5, 0.55, 0.6, 1], solref=CONTACT_SOLREF)
        # The floor takes the other geom's softness: a figure's is the floor's own, a prop's is the prop
        # stiffness of world.PROP_SOLREF. Mixed, a box leaning on its edge creeps at mm/s and never sleeps.
        if GEOM_SOLMIX:
            floor.solmix = 0.0
        else:
            world_mod.pair_props_with_floor(spec, list(colliders), FLOOR, characters[0].friction)
    model = spec.compile()
    # The capture's stance, once per figure: the floor stands where the first one's feet do, and each run
    # carries its figure's weight on its feet by it.
    stances = [_capture_stance(model, p, control_dt) for p in pending]
    floor_z = 0.0
    if ground == "CAPTURE":
        floor_z = _floor_height(model, pending[0], stances[0])
        head = characters[0].skeleton.heads[0]
        floor.pos = [float(head[0]), float(head[1]), floor_z]
        model = spec.compile()
    humanoids = [_resolve(model, spec, p, floor_z, substeps, control_dt, st) for p, st in zip(pending, stances)]
    world.resolve(model)
    return humanoids, world


@dataclass
class _Pending:
    inp: CharacterModelInput
    prefix: str
    parts: list
    groups: list
    center: np.ndarray
    joint_quats: np.ndarray
    torque_limits: np.ndarray
    foot_geoms: list
    height: float


def _add_character(spec: mujoco.MjSpec, inp: CharacterModelInput, prefix: str, bits: tuple[int, int]) -> _Pending:
    skeleton, world_rot, world_heads = inp.skeleton, inp.world_rot, inp.world_heads
    joint_quats, root_qpos, body_mass, friction = inp.joint_quats, inp.root_qpos, inp.body_mass, inp.friction
    n = len(skeleton)
    if n < 2:
        raise InvalidSkeleton("a humanoid needs at least two simulated bones below its root")
    height = figure_height(world_heads) + anth.HEAD_TOP if inp.height is None else inp.height
    scale = height / anth.REFERENCE_HEIGHT
    parts = recognise(skeleton.names, skeleton.parents, world_heads[0])
    groups = bone_groups(parts, skeleton.names, inp.part_overrides)

    rest = skeleton.rest_rotations
    geoms_per_bone = [_bone_geoms(i, skeleton, parts, scale, world_rot, world_heads) for i in range(n)]
    masses = _distribute_mass(parts, geoms_per_bone, body_mass)
    # Joint zero = the capture's mean pose, so the anatomical cone limits sit
    # around a natural pose whatever the rig's rest pose is (Bandai's lies flat).
    center = _mean_quats(joint_quats)
    joint_quats = quat.mul(quat.conj(center)[None], joint_quats)
    observed = np.degrees(quat.angle_from_identity(joint_quats))
    observed_max = observed.max(axis=0) if len(observed) else np.zeros(n - 1)
    mass_scale = body_mass / anth.REFERENCE_MASS
    contype, conaffinity = bits

    bodies: list = []
    torque_limits = np.zeros(n - 1)
    foot_geom_names: list[str] = []
    placements = []  # each body's position and rotation in its parent's frame
    for i in range(n):
        p = int(skeleton.parents[i])
        if p < 0:
            # The free joint's zero is the capture's first frame, so an export opens in pose.
            placements.append((root_qpos[0, :3], quat.to_matrix(root_qpos[0, 3:])))
        else:
            placements.append((rest[p].T @ (skeleton.heads[i] - skeleton.heads[p]),
                               rest[p].T @ rest[i] @ quat.to_matrix(center[i - 1])))
    # One conversion for every body (row by row the same numbers as one call per body).
    body_quats = quat.from_matrix(np.stack([rot for _, rot in placements]))
    for i in range(n):
        p = int(skeleton.parents[i])
        parent_body = spec.worldbody if p < 0 else bodies[p]
        body = parent_body.add_body(name=_body_name(prefix + skeleton.names[i]), pos=placements[i][0],
                                    quat=body_quats[i])
        bodies.append(body)
        part = parts[i]
        seg = anth.SEGMENTS[part.segment]
        if p < 0:
            body.add_freejoint(name=prefix + "root")
            body.add_site(name=prefix + "root_site")
        else:
            limit = min(175.0, max(seg.range_deg, observed_max[i - 1] + 10.0))
            body.add_joint(name=_body_name(prefix + skeleton.names[i]), type=mujoco.mjtJoint.mjJNT_BALL,
                           limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[0.0, np.radians(limit)],
                           armature=0.002 * mass_scale)
            torque_limits[i - 1] = seg.torque_limit * mass_scale
        shapes = geoms_per_bone[i]
        volumes = np.array([sh.volume for sh in shapes])
        for k, shape in enumerate(shapes):
            name = f"{_body_name(prefix + skeleton.names[i])}_geom{k}"
            g = body.add_geom(name=name, type=shape.kind, size=shape.size, pos=shape.pos, quat=shape.quat,
                              mass=masses[i] * volumes[k] / volumes.sum(),
                              contype=contype, conaffinity=conaffinity, friction=[friction, 0.005, 0.0001],
                              solref=CONTACT_SOLREF)
            if shape.kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                g.fromto = shape.fromto
            if part.segment in ("foot", "toe"):
                foot_geom_names.append(name)
                g.priority = FOOT_PRIORITY  # the foot's friction (which follows the capture's grip) wins
                # Feet carry the body: a stiffer contact keeps a loaded sole or a pivoting edge out of the floor.
                g.solref, g.solimp = FOOT_SOLREF, FOOT_SOLIMP
            g.rgba = _part_colour(groups[i])

    target = spec.worldbody.add_body(name=prefix + ROOT_TARGET, mocap=True, pos=root_qpos[0, :3], quat=root_qpos[0, 3:])
    target.add_site(name=prefix + "root_target_site", size=[0.02, 0, 0], rgba=[1, 0.5, 0, 0.5])
    for axis, label in enumerate(("x", "y", "z", "rx", "ry", "rz")):
        gear = [0.0] * 6
        gear[axis] = 1.0
        act = spec.add_actuator(name=f"{prefix}root_{label}", trntype=mujoco.mjtTrn.mjTRN_SITE,
                                target=prefix + "root_site", refsite=prefix + "root_target_site", gear=gear)
        act.set_to_position(kp=1.0, kv=0.0)
        limit = (ROOT_FORCE_G * 9.81 * body_mass) if axis < 3 else (ROOT_TORQUE * mass_scale)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-limit, limit]
    _add_limb_pairs(spec, skeleton, parts, prefix, geoms_per_bone, inp.limb_collisions, friction)
    return _Pending(inp, prefix, parts, groups, center, joint_quats, torque_limits, foot_geom_names, height)


LIMB_COLLISIONS = ("NONE", "LEGS", "LIMBS")
_LOWER_LEG = ("shin", "foot", "toe")
_FOREARM = ("forearm", "hand")
_TRUNK_AND_LEGS = ("spine", "chest", "thigh", "shin")


def _add_limb_pairs(spec: mujoco.MjSpec, skeleton: Skeleton, parts: list[BonePart], prefix: str,
                    geoms_per_bone: list, mode: str, friction: float) -> None:
    """A figure never collides with itself, except these opt-in pairs (legs crossing, hands on the body).

    Bones next to each other in the tree overlap at their joint by design, so the pairs are chosen
    between segments that only meet when the pose makes them.
    """
    if mode not in LIMB_COLLISIONS:
        raise InvalidSetting.choice("limb_collisions", mode, LIMB_COLLISIONS)
    if mode == "NONE":
        return

    def geoms(pred) -> list[str]:
        return [f"{_body_name(prefix + skeleton.names[i])}_geom{k}"
                for i, part in enumerate(parts) if pred(part) for k in range(len(geoms_per_bone[i]))]
    pairs = []
    left = geoms(lambda p: p.segment in _LOWER_LEG and p.side == "L")
    right = geoms(lambda p: p.segment in _LOWER_LEG and p.side == "R")
    pairs += [(a, b) for a in left for b in right]
    if mode == "LIMBS":
        for side in ("L", "R"):
            hands = geoms(lambda p, side=side: p.segment in _FOREARM and p.side == side)
            body = geoms(lambda p: p.segment in _TRUNK_AND_LEGS)
            pairs += [(a, b) for a in hands for b in body]
        pairs += [(a, b) for a in geoms(lambda p: p.segment in _FOREARM and p.side == "L")
                  for b in geoms(lambda p: p.segment in _FOREARM and p.side == "R")]
    for a, b in pairs:
        pair = spec.add_pair(geomname1=a, geomname2=b)
        pair.condim = 3
        pair.friction = [friction, friction, 0.005, 0.0001, 0.0001]
        pair.solref = CONTACT_SOLREF


def _resolve(model: mujoco.MjModel, spec: mujoco.MjSpec, p: _Pending, floor_z: float, substeps: int,
             control_dt: float, stance: CaptureStance) -> Humanoid:
    def oid(kind, name):
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise AssertionError(f"{name} missing from the compiled model")
        return i
    names = p.inp.skeleton.names
    body_ids = np.array([oid(mujoco.mjtObj.mjOBJ_BODY, _body_name(p.prefix + nm)) for nm in names])
    joint_ids = np.array([oid(mujoco.mjtObj.mjOBJ_JOINT, _body_name(p.prefix + nm)) for nm in names[1:]], dtype=int)
    qadr = model.jnt_qposadr[joint_ids]
    dadr = model.jnt_dofadr[joint_ids]
    root_joint = oid(mujoco.mjtObj.mjOBJ_JOINT, p.prefix + "root")
    r_q, r_d = model.jnt_qposadr[root_joint], model.jnt_dofadr[root_joint]
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR)
    floor_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, FLOOR_BODY)
    return Humanoid(
        spec=spec, model=model, skeleton=p.inp.skeleton, parts=p.parts, groups=p.groups, body_ids=body_ids,
        joint_zero=p.center, joint_ids=joint_ids,
        joint_qpos=qadr[:, None] + np.arange(4), joint_dofs=dadr[:, None] + np.arange(3),
        root_qpos=r_q + np.arange(7), root_dofs=r_d + np.arange(6),
        root_actuators=np.array([oid(mujoco.mjtObj.mjOBJ_ACTUATOR, f"{p.prefix}root_{a}")
                                 for a in ("x", "y", "z", "rx", "ry", "rz")]),
        mocap_id=int(model.body_mocapid[oid(mujoco.mjtObj.mjOBJ_BODY, p.prefix + ROOT_TARGET)]),
        masses=np.array([model.body_mass[b] for b in body_ids]), torque_limits=p.torque_limits,
        foot_geoms=np.array([oid(mujoco.mjtObj.mjOBJ_GEOM, g) for g in p.foot_geoms], dtype=int),
        floor_geom=floor, floor_height=floor_z, figure_height=p.height, substeps=substeps, control_dt=control_dt,
        floor_mocap=int(model.body_mocapid[floor_body]) if floor_body >= 0 else -1, stance=stance,
        zeroed_joint_quats=p.joint_quats,
    )


def _mean_quats(q: np.ndarray) -> np.ndarray:
    """Per-joint mean rotation of a (K, J, 4) track, sign-aligned to the first sample."""
    aligned = np.where((np.sum(q * q[:1], axis=-1) < 0)[..., None], -q, q)
    return quat.normalize(aligned.mean(axis=0))


def _body_name(bone: str) -> str:
    return "b_" + bone


@dataclass
class _Shape:
    kind: int
    size: list
    pos: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    quat: list = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    fromto: list = field(default_factory=lambda: [0.0] * 6)
    volume: float = 0.0


def _capsule(a: np.ndarray, b: np.ndarray, r: float) -> _Shape:
    length = float(np.linalg.norm(b - a))
    if length < 0.5 * r:
        return _sphere((a + b) / 2, r)
    vol = np.pi * r * r * length + 4.0 / 3.0 * np.pi * r ** 3
    return _Shape(mujoco.mjtGeom.mjGEOM_CAPSULE, [r, 0.0, 0.0], fromto=[*map(float, a), *map(float, b)], volume=vol)


def _sphere(c: np.ndarray, r: float) -> _Shape:
    return _Shape(mujoco.mjtGeom.mjGEOM_SPHERE, [r, 0.0, 0.0], pos=[*map(float, c)], volume=4.0 / 3.0 * np.pi * r ** 3)


def _box(center: np.ndarray, half: np.ndarray, axes: np.ndarray) -> _Shape:
    return _Shape(mujoco.mjtGeom.mjGEOM_BOX, [*map(float, half)], pos=[*map(float, center)],
                  quat=[*map(float, quat.from_matrix(axes))], volume=float(8.0 * np.prod(half)))


def _local(skel: Skeleton, i: int, point: np.ndarray) -> np.ndarray:
    return skel.rest_rotations[i].T @ (point - skel.heads[i])


def _bone_geoms(i: int, skel: Skeleton, parts: list[BonePart], scale: float, world_rot: np.ndarray,
                world_heads: np.ndarray) -> list[_Shape]:
    part = parts[i]
    r = anth.SEGMENTS[part.segment].radius * scale
    children = skel.children(i)
    tail = _local(skel, i, skel.tails[i])
    length = float(np.linalg.norm(tail))
    origin = np.zeros(3)
    seg = part.segment

    if skel.parents[i] < 0:
        # A sided pelvis bone is a hip socket only if a leg hangs from it (CMU LHipJoint), not a leaf
        # helper (Rigify's DEF-pelvis.L).
        sockets = [c for c in children if parts[c].side and (parts[c].segment == "thigh" or (
            parts[c].segment == "pelvis" and skel.children(c)))]
        shapes = []
        if len(sockets) >= 2:
            pts = [_local(skel, i, skel.tails[c]) if parts[c].segment == "pelvis" else _local(skel, i, skel.heads[c])
                   for c in sockets]
            left = [p for p, c in zip(pts, sockets) if parts[c].side == "L"]
            right = [p for p, c in zip(pts, sockets) if parts[c].side == "R"]
            if left and right:
                shapes.append(_capsule(left[0], right[0], r))
        up = [c for c in children if parts[c].segment in ("spine", "chest")]
        end = _local(skel, i, skel.heads[up[0]]) if up else tail
        shapes.append(_capsule(origin, end, r * 0.9) if np.linalg.norm(end) > r * 0.5 else _sphere(origin, r))
        return shapes
    if seg == "foot":
        return [_foot_box(i, skel, parts, scale, world_rot, world_heads)]
    if seg == "toe":
        return [_toe_box(i, skel, parts, scale, world_rot, world_heads)]
    if seg == "head":
        direction = tail if length > 0.01 * scale else _local(skel, i, 2 * skel.heads[i] - skel.heads[skel.parents[i]])
        direction = direction / max(np.linalg.norm(direction), 1e-9)
        return [_sphere(direction * max(0.8 * r, 0.5 * length), r)]
    if seg == "hand" and length < 0.06 * scale:
        # Zero-length end sites leave the hand a stub: give it a palm's length.
        direction = tail / max(length, 1e-9) if length > 1e-4 else np.array([0.0, 1.0, 0.0])
        tail = direction * 0.09 * scale
    if seg in ("spine", "chest", "neck") and children:
        # Reach the next spine bone so the trunk has no gaps.
        nxt = [c for c in children if parts[c].segment in ("spine", "chest", "neck", "head")]
        if nxt:
            tail = _local(skel, i, skel.heads[nxt[0]])
    r = min(r, max(0.25 * float(np.linalg.norm(tail)), 0.6 * r)) if seg not in ("spine", "chest", "pelvis") else r
    return [_capsule(origin, tail, r)]


def _foot_frame(up: np.ndarray, forward_hint: np.ndarray) -> np.ndarray:
    up = up / np.linalg.norm(up)
    fwd = forward_hint - np.dot(forward_hint, up) * up
    if np.linalg.norm(fwd) < 1e-6:
        fwd = np.cross(up, [1.0, 0.0, 0.0])
    fwd /= np.linalg.norm(fwd)
    side = np.cross(fwd, up)
    return np.column_stack([side, fwd, up])


def _foot_box(i: int, skel: Skeleton, parts: list[BonePart], scale: float, world_rot: np.ndarray,
              world_heads: np.ndarray) -> _Shape:
    """Ankle-to-ball box whose sole lies flat on the ground in the capture's stance.

    End sites are often missing or zero (Blender then invents a tail), so the
    sole is placed a ball-of-foot height below the toe joint, not at a tail.
    """
    toes = [c for c in skel.children(i) if parts[c].segment == "toe"]
    ball = _local(skel, i, skel.heads[toes[0]]) if toes else _local(skel, i, skel.tails[i])
    up = _up_at_stance(i, world_rot, world_heads)
    axes = _foot_frame(up, ball)
    sole = max(-float(np.dot(ball, up)), 0.0) + anth.BALL_HEIGHT * scale
    fwd_len = float(np.dot(ball, axes[:, 1])) + (0.0 if toes else anth.BALL_HEIGHT * scale)
    back = anth.HEEL_BACK * scale
    half = np.array([anth.FOOT_WIDTH * scale / 2, (fwd_len + back) / 2, sole / 2])
    center = axes[:, 1] * (fwd_len - back) / 2 - axes[:, 2] * (sole / 2)
    return _box(center, half, axes)


def _toe_box(i: int, skel: Skeleton, parts: list[BonePart], scale: float, world_rot: np.ndarray,
             world_heads: np.ndarray) -> _Shape:
    """From the ball of the foot forward, its sole level with the foot's."""
    tail = _local(skel, i, skel.tails[i])
    up = _up_at_stance(i, world_rot, world_heads)
    axes = _foot_frame(up, tail if np.linalg.norm(tail) > 1e-4 else np.array([0.0, 1.0, 0.0]))
    length = float(np.clip(np.dot(tail, axes[:, 1]), 0.04 * scale, 0.08 * scale))
    h = anth.BALL_HEIGHT * scale
    half = np.array([anth.FOOT_WIDTH * scale / 2, length / 2, h / 2])
    center = axes[:, 1] * length / 2 - axes[:, 2] * (h / 2)
    return _box(center, half, axes)


def _up_at_stance(i: int, world_rot: np.ndarray, world_heads: np.ndarray) -> np.ndarray:
    """World up in bone i's frame, averaged over the frames where the bone is at its lowest (flat stance)."""
    z = world_heads[:, i, 2]
    stance = z <= z.min() + 0.01 * max(float(np.ptp(z)), 1e-6) + 0.005
    up = world_rot[stance, i, 2, :].mean(axis=0)  # row 2 of R is world z in bone axes
    return up / np.linalg.norm(up)


def _distribute_mass(parts: list[BonePart], geoms: list[list[_Shape]], body_mass: float) -> np.ndarray:
    """Mass per bone from the segment pools, shared by volume inside a pool."""
    pools: dict[tuple[str, str], list[int]] = {}
    for i, part in enumerate(parts):
        pool = anth.SEGMENTS[part.segment].mass_pool
        side = part.side if pool in anth.PAIRED else ""
        pools.setdefault((pool, side), []).append(i)
    fractions = dict(anth.MASS_POOLS)
    present = {pool for pool, _ in pools}
    for pool in list(fractions):
        if pool in present or pool == "other":
            continue
        target = anth.FALLBACK_POOL.get(pool)
        seen = set()
        while target is not None and target not in present and target not in seen:
            seen.add(target)
            target = anth.FALLBACK_POOL.get(target)
        if target in present:
            fractions[target] += fractions[pool]
        fractions[pool] = 0.0
    mass = np.zeros(len(parts))
    for (pool, _side), bones in pools.items():
        share = fractions[pool] if pool != "other" else fractions["other"] * len(bones)
        vols = np.array([sum(s.volume for s in geoms[b]) for b in bones])
        mass[bones] = share * vols / vols.sum()
    return mass / mass.sum() * body_mass


def _capture_stance(model: mujoco.MjModel, p: _Pending, control_dt: float) -> CaptureStance:
    """Where a figure's captured feet stand at every control step (see stance.py), for the floor and the run."""
    names = p.inp.skeleton.names
    root = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, p.prefix + "root")]
    qadr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, _body_name(p.prefix + nm))]
                     for nm in names[1:]], dtype=int)
    bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, _body_name(p.prefix + nm)) for nm in names])
    feet = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in p.foot_geoms], dtype=int)
    rows = trajectory_qpos(model, root + np.arange(7), qadr[:, None] + np.arange(4), p.inp.root_qpos, p.joint_quats)
    sole, xy, com = soles_along(model, rows, feet, bodies)
    bone_of_body = {int(b): i for i, b in enumerate(bodies)}
    sides = np.array([1 if p.parts[bone_of_body[int(model.geom_bodyid[g])]].side == "R" else 0 for g in feet],
                     dtype=int)
    return stance_from_soles(sole, xy, com, control_dt, sides)


def _floor_height(model: mujoco.MjModel, p: _Pending, stance: CaptureStance) -> float:
    """Where a figure's captured feet stand: the median stance sole over its motion.

    A floor at the lowest point the feet ever reach leaves the stance feet hovering above it (the
    capture's floor is never perfectly flat), and then the root force carries the whole body. A figure
    without recognised feet stands on the lowest point of any of its geometry.
    """
    if len(p.foot_geoms):
        return stance.floor_height
    names = p.inp.skeleton.names
    root = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, p.prefix + "root")]
    qadr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, _body_name(p.prefix + nm))]
                     for nm in names[1:]], dtype=int)
    bodies = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, _body_name(p.prefix + nm)) for nm in names}
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]
    rows = trajectory_qpos(model, root + np.arange(7), qadr[:, None] + np.arange(4), p.inp.root_qpos, p.joint_quats)
    return float(geom_bottoms_along(model, rows, geoms).min())


def trajectory_qpos(model: mujoco.MjModel, root_qpos: np.ndarray, joint_qpos: np.ndarray,
                    root: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Full qpos rows (K, nq) of one figure's trajectory, the rest of the model at qpos0.

    Args:
        model: the compiled model.
        root_qpos: (7,) qpos indices of the figure's free joint.
        joint_qpos: (n-1, 4) qpos indices of its ball joints.
        root: (K, 7) root position (m) and quaternion per row.
        joints: (K, n-1, 4) ball-joint quaternions per row.

    Returns:
        (K, nq) qpos rows.
    """
    rows = np.repeat(model.qpos0[None], len(root), axis=0)
    rows[:, root_qpos] = root
    rows[:, joint_qpos] = joints
    return rows


def _part_colour(group: str) -> list[float]:
    return {"spine": [0.8, 0.6, 0.4, 1], "head": [0.9, 0.75, 0.6, 1], "arm_l": [0.3, 0.5, 0.9, 1],
            "arm_r": [0.9, 0.35, 0.3, 1], "leg_l": [0.3, 0.6, 0.95, 1], "leg_r": [0.95, 0.45, 0.35, 1]}[group]
