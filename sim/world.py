"""Props and obstacles: what the double meets on the way.

Roles: STATIC geometry (walls, ledges) never moves; DYNAMIC props are rigid
bodies the figure can push over, and their motion is recorded for the bake;
KINEMATIC movers (a car, a swinging bar) follow their animation and push
whatever is in the way: a heavy, gravity-compensated free body whose pose and
velocity are set from the path every control step, so contacts see its
real speed instead of a teleport.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import quat
from .collision import FIXED_PRIORITY, world_bits
from .engine import GEOM_SOLMIX
from .errors import InvalidSetting
from .spans import consecutive

GROUNDS = ("CAPTURE", "ZERO", "NONE")
ROLES = ("STATIC", "DYNAMIC", "KINEMATIC")
SHAPES = ("BOX", "SPHERE", "CAPSULE", "HULL")
KINEMATIC_MASS = 1e5  # kg: nothing a figure does slows it down
# Obstacles must not feel spongy: a foot swinging at 3.5 m/s sinks about v * timeconst into them.
# 2.5 ms is below MuJoCo's "2 timesteps" safety floor, so scenes with colliders lift that floor
# (stable here because the figure's own contacts keep the default softness).
CONTACT_SOLREF = [0.0025, 1.0]
CONTACT_SOLIMP = [0.95, 0.99, 0.001, 0.5, 2.0]
PROP_SOLREF = [0.005, 1.0]  # two 2.5 ms substeps; a longer step keeps props at two of its own
SOLVER_TOLERANCE = 1e-5  # Newton's stop with colliders (MuJoCo's default 1e-8 is kept by a figure alone)


def _prop_solref(spec: mujoco.MjSpec) -> list[float]:
    """A dynamic prop's contact time constant: never stiffer than two physics steps.

    Between two dynamic props a stiffer contact is unstable: a stack of 0.3 m boxes at one substep launches
    a box 28 m into the air before anyone touches it. Static and kinematic colliders keep CONTACT_SOLREF, so
    walls still do not give.
    """
    return [max(PROP_SOLREF[0], 2.0 * spec.option.timestep), PROP_SOLREF[1]]


@dataclass(frozen=True)
class Collider:
    """One scene object. ``size``: BOX half extents; SPHERE (radius,); CAPSULE (radius, half length) along local Z.

    ``path`` (F, 7) world poses [x y z qw qx qy qz] at scene ``path_frames``
    drive a KINEMATIC collider; ``position``/``quaternion`` are the pose at
    the range's first frame.
    """

    name: str
    role: str
    shape: str
    size: tuple = (0.5, 0.5, 0.5)
    position: tuple = (0.0, 0.0, 0.0)
    quaternion: tuple = (1.0, 0.0, 0.0, 0.0)
    vertices: np.ndarray | None = None
    mass: float = 10.0
    friction: float = 0.8
    path_frames: np.ndarray | None = None
    path: np.ndarray | None = None

    def check(self) -> None:
        """Raise ``InvalidSetting`` for an unknown role or shape, a degenerate size or hull, a dynamic prop
        without mass, or a kinematic one without a path of at least two frames."""
        if self.role not in ROLES:
            raise InvalidSetting.choice(f"role of '{self.name}'", self.role, ROLES)
        if self.shape not in SHAPES:
            raise InvalidSetting.choice(f"shape of '{self.name}'", self.shape, SHAPES)
        if self.shape == "HULL":
            if self.vertices is None or len(self.vertices) < 4:
                raise InvalidSetting(f"'{self.name}' needs at least 4 vertices for a convex hull")
        elif (not all(np.isfinite(self.size))
              or min(self.size[: {"BOX": 3, "SPHERE": 1, "CAPSULE": 2}[self.shape]]) <= 0):
            raise InvalidSetting(f"'{self.name}' has a degenerate {self.shape.lower()} size {tuple(self.size)}")
        if self.role == "DYNAMIC" and not self.mass > 0:
            raise InvalidSetting(f"dynamic '{self.name}' needs a positive mass, got {self.mass}")
        if self.role == "KINEMATIC" and (self.path is None or self.path_frames is None or len(self.path) < 2):
            raise InvalidSetting(f"kinematic '{self.name}' needs an animation path of at least two frames")


@dataclass
class World:
    """The colliders added to a spec and, once the model is compiled, where their bodies sit in it.

    Attributes:
        colliders: every collider, in the order added.
        body_names: collider name -> MuJoCo body name, movers (kinematic and dynamic) only.
        body_ids: collider name -> MuJoCo body id (after ``resolve``).
        qpos_adr: collider name -> first qpos index of its free joint (after ``resolve``).
        dof_adr: collider name -> first dof index of its free joint (after ``resolve``).
        geom_ids: collider name -> MuJoCo geom id, every collider (after ``resolve``).
    """

    colliders: list[Collider]
    body_names: dict = field(default_factory=dict)   # collider name -> MuJoCo body (movers only)
    body_ids: dict = field(default_factory=dict)
    qpos_adr: dict = field(default_factory=dict)
    dof_adr: dict = field(default_factory=dict)
    geom_ids: dict = field(default_factory=dict)

    def resolve(self, model: mujoco.MjModel) -> None:
        """Look every collider's geom, and the movers' bodies and free joints, up in the compiled model.

        Args:
            model: the model compiled from the spec the colliders were added to.
        """
        for name, body in self.body_names.items():
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
            j = model.body_jntadr[b]
            self.body_ids[name] = b
            self.qpos_adr[name] = int(model.jnt_qposadr[j])
            self.dof_adr[name] = int(model.jnt_dofadr[j])
        for c in self.colliders:
            self.geom_ids[c.name] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, _geom_name(c))

    @property
    def movers(self) -> list[Collider]:
        """The colliders with a body of their own: kinematic and dynamic, in order."""
        return [c for c in self.colliders if c.role != "STATIC"]


def _geom_name(c: Collider) -> str:
    return "geom_" + c.name


def add_colliders(spec: mujoco.MjSpec, colliders: list[Collider], characters: int,
                  figure_friction: float = 0.0) -> World:
    """The colliders' bodies and geoms; ``figure_friction``: the largest friction of the figures' geoms.

    Args:
        spec: the scene spec; its options change too (no warm start and no reference safety with colliders,
            sleep with dynamic props).
        colliders: the scene objects, checked here; names must be unique.
        characters: how many figures the scene holds, for the collision bits.
        figure_friction: the largest friction of the figures' geoms (fixed geometry takes the larger one).

    Returns:
        The world, to ``resolve`` once the spec is compiled.

    Raises:
        InvalidSetting: a collider fails ``Collider.check``, or two share a name.
    """
    world = World(colliders)
    if colliders:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_REFSAFE
        # Among changing contacts the previous step's solution is a poor start: Newton from the
        # unconstrained acceleration converges to the same solution in less time (about 7 % of the
        # stepping in a scene with a pile of boxes).
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_WARMSTART
        # Newton stops at a relative improvement of SOLVER_TOLERANCE instead of MuJoCo's 1e-8: the last
        # iterations refine the contact forces far below what the contacts' own softness decides, and
        # every iteration refactors the Hessian of a figure with the props it touches.
        spec.option.tolerance = SOLVER_TOLERANCE
    if any(c.role == "DYNAMIC" for c in colliders):
        # A prop at rest (a box on the floor, a stack before anyone comes by) sleeps: MuJoCo drops it from
        # collision and the solver until something awake touches it or a force is applied to it. The
        # figures never sleep (their root actuator keeps them awake), nor do kinematic movers.
        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
    prop_friction = max((c.friction for c in colliders if c.role == "DYNAMIC"), default=0.0)
    seen = set()
    for c in colliders:
        c.check()
        if c.name in seen:
            raise InvalidSetting(f"two colliders are called '{c.name}'")
        seen.add(c.name)
        ct, ca = world_bits(characters, dynamic=c.role == "DYNAMIC")
        if c.role == "STATIC":
            parent = spec.worldbody
            pos, q = c.position, c.quaternion
        else:
            body_name = "prop_" + c.name
            parent = spec.worldbody.add_body(name=body_name, pos=c.position, quat=c.quaternion)
            parent.add_freejoint(name=body_name)
            if c.role == "KINEMATIC":
                parent.gravcomp = 1.0
                parent.sleep = mujoco.mjtSleepPolicy.mjSLEEP_NEVER  # moved by setting its state, not by forces
            world.body_names[c.name] = body_name
            pos, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
        kind = {"BOX": mujoco.mjtGeom.mjGEOM_BOX, "SPHERE": mujoco.mjtGeom.mjGEOM_SPHERE,
                "CAPSULE": mujoco.mjtGeom.mjGEOM_CAPSULE, "HULL": mujoco.mjtGeom.mjGEOM_MESH}[c.shape]
        # Fixed geometry is as stiff as the step allows; a prop resting on a prop is not (a stack of
        # boxes at one-substep stiffness launches itself), so props stay at two substeps.
        solref = CONTACT_SOLREF if c.role != "DYNAMIC" else _prop_solref(spec)
        friction = c.friction
        if not GEOM_SOLMIX and c.role != "DYNAMIC":
            # The higher-priority geom gives the friction too: keep MuJoCo's usual larger-of-the-two.
            friction = max(c.friction, figure_friction, prop_friction)
        geom = parent.add_geom(name=_geom_name(c), type=kind, pos=pos, quat=q, contype=ct, conaffinity=ca,
                               friction=[friction, 0.005, 0.0001], solref=solref, solimp=CONTACT_SOLIMP,
                               rgba=[0.7, 0.6, 0.45, 1] if c.role == "DYNAMIC" else [0.55, 0.55, 0.6, 1])
        if GEOM_SOLMIX:
            geom.solmix = 1000.0 if c.role != "DYNAMIC" else 1.0
        elif c.role != "DYNAMIC":
            geom.priority = FIXED_PRIORITY
        if c.shape == "HULL":
            mesh = spec.add_mesh(name="mesh_" + c.name)
            mesh.uservert = np.asarray(c.vertices, dtype=float).ravel().tolist()
            geom.meshname = "mesh_" + c.name
        else:
            size = list(c.size) + [0.0] * (3 - len(c.size))
            geom.size = size
        if c.role != "STATIC":
            geom.mass = KINEMATIC_MASS if c.role == "KINEMATIC" else float(c.mass)
    return world


def pair_props_with_floor(spec: mujoco.MjSpec, colliders: list[Collider], floor: str, floor_friction: float) -> None:
    """Without solmix (MuJoCo 4.1+): each dynamic prop meets the floor through an explicit pair.

    4.0.1 gives the floor solmix 0 so that a prop's contact with it takes the prop's own softness (mixed,
    a box leaning on its edge creeps at mm/s and never sleeps). 4.1 would average the two; the pair keeps
    the prop's solref and solimp, with the larger friction as before. A pair replaces the geoms' own
    contact between the same two geoms.

    Args:
        spec: the scene spec.
        colliders: the scene objects; only dynamic ones get a pair.
        floor: the floor geom's name.
        floor_friction: the floor's friction; a pair takes the larger of it and the prop's.
    """
    if GEOM_SOLMIX:
        return
    for c in colliders:
        if c.role == "DYNAMIC":
            pair = spec.add_pair(name="floor_" + c.name, geomname1=floor, geomname2=_geom_name(c))
            pair.condim = 3
            f = max(c.friction, floor_friction)
            pair.friction = [f, f, 0.005, 0.0001, 0.0001]
            pair.solref = _prop_solref(spec)
            pair.solimp = CONTACT_SOLIMP


MOVER_MARGIN_STEPS = 1.5  # a kinematic mover's contact margin, in steps of its own travel
MAX_MOVER_MARGIN = 0.05


class Movers:
    """Drives kinematic colliders along their paths and records every mover's pose."""

    def __init__(self, world: World, model: mujoco.MjModel, frame_start: float, fps: float, dt: float,
                 steps: int, extra: int = 0) -> None:
        self.world = world
        self.dt = dt
        self.names = [c.name for c in world.movers]
        self._ids = np.array([world.body_ids[n] for n in self.names], dtype=int)
        # Rows past the range hold the settling of the props after it: positions and orientations apart, so
        # that each step's are one copy out of MuJoCo's arrays (a slice when the movers' bodies run in order).
        self._pos = np.zeros((steps + 1 + extra, len(self.names), 3))
        self._quat = np.zeros((steps + 1 + extra, len(self.names), 4))
        self._bodies = consecutive(self._ids) or self._ids
        self.paths = {}
        for c in world.movers:
            if c.role != "KINEMATIC":
                continue
            frames = frame_start + np.arange(steps + 2 + extra) * dt * fps
            pos = np.stack([np.interp(frames, c.path_frames, c.path[:, i]) for i in range(3)], axis=1)
            qs = quat.continuous(quat.normalize(np.asarray(c.path[:, 3:], dtype=float)))
            idx = np.clip(np.searchsorted(c.path_frames, frames, side="right") - 1, 0, len(c.path_frames) - 2)
            span = c.path_frames[idx + 1] - c.path_frames[idx]
            a = np.clip((frames - c.path_frames[idx]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
            rot = quat.slerp(qs[idx], qs[idx + 1], a)
            lin = np.diff(pos, axis=0) / dt
            ang = quat.log(quat.mul(quat.conj(rot[:-1]), rot[1:])) / dt
            self.paths[c.name] = (pos, rot, lin, ang)
            # A fast mover covers centimetres per step: its contacts act from that far out, so a car at
            # 10 m/s pushes a body off its surface instead of first driving a step's travel into it.
            geom = world.geom_ids[c.name]
            if geom >= 0 and len(lin):
                travel = float(np.linalg.norm(lin, axis=1).max()) * model.opt.timestep
                model.geom_margin[geom] = min(MAX_MOVER_MARGIN, MOVER_MARGIN_STEPS * travel)

    def drive(self, data: mujoco.MjData, k: int) -> None:
        """Kinematic movers: on their path at step k, moving at the interval's velocity.

        Args:
            data: the scene's data; the movers' qpos and qvel are written.
            k: the control step (rows past K are the settling after the range).
        """
        for name, (pos, rot, lin, ang) in self.paths.items():
            q, v = self.world.qpos_adr[name], self.world.dof_adr[name]
            data.qpos[q:q + 3] = pos[k]
            data.qpos[q + 3:q + 7] = rot[k]
            data.qvel[v:v + 3] = lin[k]
            data.qvel[v + 3:v + 6] = ang[k]

    def moving(self, data: mujoco.MjData, speed: float) -> bool:
        """A dynamic prop moves faster than ``speed`` (m/s, or rad/s over 10).

        Args:
            data: the scene's data.
            speed: the threshold on any linear velocity component, m/s; angular components are held to
                10 times it, rad/s.

        Returns:
            True while some dynamic prop still moves.
        """
        for c in self.world.movers:
            if c.role == "KINEMATIC":
                continue
            v = self.world.dof_adr[c.name]
            w = data.qvel[v:v + 6]
            if np.abs(w[:3]).max() > speed or np.abs(w[3:]).max() > 10 * speed:
                return True
        return False

    def record(self, data: mujoco.MjData, k: int) -> None:
        """Store every mover's world pose at a step.

        Args:
            data: the scene's data, after the step.
            k: the row to write: the control step, past K for the settling.
        """
        if len(self._ids):
            self._pos[k] = data.xpos[self._bodies]
            self._quat[k] = data.xquat[self._bodies]

    @property
    def poses(self) -> dict[str, np.ndarray]:
        """(K+1, 7) recorded world pose [x y z qw qx qy qz] per mover."""
        return {n: np.concatenate([self._pos[:, i], self._quat[:, i]], axis=1) for i, n in enumerate(self.names)}
