"""The tracking simulation: PD joint servos plus the root virtual actuator.

Joint controller, per ball joint (Park, Kim and Jeong; Zordan et al. 2005):

    tau = kp * log(q^-1 q_d) + kv * (w_d - w)

MuJoCo evaluates it inside the integrator: the stiffness term is the joint's
passive spring (``qpos_spring`` carries the target), the -kv*w term is joint
damping, which ``implicitfast`` integrates implicitly (explicit high-gain
damping on light segments diverges), and kv*w_d is an applied force. The
torque limit is enforced by moving the spring target no further from the
current pose than ``limit / kp``.

Root virtual actuator: f = kp (p_d - p) + kv (v_d - v), with the same form
for orientation. Six position actuators with a site transmission measure the
root against a mocap body at the captured pose; their velocity gain is also
integrated implicitly, and the kv*v_d term enters as a lead on the control.

Targets come from a reference model (see mrac.py): the capture plus an error
that decays critically damped. It is zero while the double tracks; it waits
with the figure while strength is low, so recovery follows the settling time;
and over the recover window before the range ends it is a smooth blend from
wherever the figure is onto the capture at ``frame_end``. Gains are either
MANUAL (stiffness in Hz, damping ratio) or ADAPTIVE (mrac.AdaptiveServo,
settling time per body part).
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from collections.abc import Callable

import mujoco
import numpy as np

from . import mrac, quat
from .anthropometry import ROOT_FORCE_G, ROOT_TORQUE
from .body_parts import GROUPS
from .errors import InvalidSetting, SimulationCancelled, SimulationDiverged
from .humanoid import Humanoid
from .reference import Reference
from .release import REACQUIRE_DRIFT, REACQUIRE_FACTOR, REACQUIRE_HEIGHT, REACQUIRE_TILT, ReleaseThresholds, RootRelease
from .schedule import Impulse, StrengthSchedule
from .settings import SimSettings
from .spans import consecutive
from .stance import geom_bottoms, outside_support

ADAPT_EVERY = 4  # control steps per adaptation update: the estimates move far slower than 100 Hz
# A servo cannot settle in fewer than this many control periods: a 100 Hz loop holds t_s >= 0.06 s.
MIN_SETTLING_PERIODS = 6
OMEGA_DT_MAX = mrac.SETTLE_2PCT / MIN_SETTLING_PERIODS  # the same bound as w * control dt
IMPULSE_STEPS = 3     # control steps an impulse event is spread over
SUPPORT_TOLERANCE = 0.03  # m: a capture foot this close to its floor is standing on it
ANCHOR_SETTLE = 0.3      # s: after a knock the root height follows the ground the figure stands on
SUPPORT_NORMAL_Z = 0.7   # a contact whose normal points this much up under the figure carries it
SUPPORT_EVERY = 4        # control steps between support checks
SUPPORT_GAP = 0.15        # m: no ground within this below the double's standing feet means it falls
COM_OUTSIDE = 0.25        # m: the centre of mass this much further outside the feet than the capture's ...
COM_OUTSIDE_TIME = 0.25   # s: ... for this long, while the root holds it, is a lost footing
YIELD_LIMB_FORCE_G = 0.05  # contact force on a limb (body weights) that makes its joints give
YIELD_LIMB = 0.2      # their strength right after the hardest blow
YIELD_FULL_G = 2.0    # contact force (body weights) that takes a limb down to YIELD_LIMB; lighter ones less
NEIGHBOUR_GIVE = 0.35  # joints off the struck chain give this share of its give
RESPONSE_TIME = 0.35  # s: a yielded joint's strength returns with this time constant
DISTAL_RELEASE = 4.0  # a blow on a hand, forearm, foot or shin releases the root only at this times the force
SUPPORT_FRICTION = 0.2  # the feet take the root's horizontal force up to this share of their load (the rest
# stays on the root: capture feet slip, and a double that pushes harder than its grip skates)
SETTLE_SPEED = 0.08   # m/s (and rad/s / 10 for joints): the figure and the props are at rest below this
SETTLE_HOLD = 0.3     # s: ... for this long
IMPULSE_DV_SCALE = 2.5  # m/s: an impulse event that gives the body more than this keeps the root off longer
LIMP_DAMPING = 10.0  # 1/s: a limp joint keeps its tissue: kv of at least this times its inertia
BRACE_TILT = math.radians(25.0)  # a released figure tipped this far braces for the fall
BRACE_DROP = 0.12     # m: ... or with its root this far below the capture's
BRACE_RATE = 6.0      # 1/s: how fast the arms go out
HEAD_TUCK = math.radians(50.0)  # the neck and head turn this far against the fall, shared among their joints
BRACE_TURN_SPEED = 6.0  # rad/s: the fastest a bracing arm or a tucking neck turns its target (a reach, not a flail)
RETURN_SPEED = 0.5   # m/s: a re-acquired figure's way back onto the capture's path, at most this fast
RETURN_TIME = 0.4     # s: ... and with this time constant
FALLEN_TONE = 0.15    # joint strength of a figure lying where it was knocked down
DOWN_HEIGHT = 0.5     # ... down: its root below this share of its standing height above the ground
PRESSING_TIME = 0.15   # s: how fast a steady push stops counting as a blow
SETTLE_IN_STEPS = 5    # control steps at the start where contacts settle in (a touch at frame 1 is no blow)
RECOVER_SPEEDS = (0.4, 1.0, 3.0)  # m/s, rad/s root, rad/s joints: a return onto the capture goes no faster
RECOVER_CHECK_EVERY = 10  # control steps between checks whether the return must start early
ROOT_STANCE_GIVE = 0.7  # share of the root's vertical error it lets be while the feet carry the body
FOOT_MISS_OK = 0.01    # m: a standing foot this close to the captured one carries the capture's load ...
FOOT_MISS_FULL = 0.03  # ... and none of it this far off
GLITCH_SECONDS = 0.5  # around a capture glitch the root is not released for being off the capture
SINK_MARGIN = 0.02      # m: the capture sinks this far through its floor before the floor gives way
FLOOR_SMOOTHING = 0.1  # s: half-width of the running mean a moving floor follows the stance height with
# Model errors (rad or m, and per second) below this are the capture itself: the model snaps onto it, so
# the cheap tracking path comes back once a disturbance has settled (it would take seconds to underflow).
MODEL_SNAP = 1e-9
MAX_SPEED = 1000.0  # rad/s or m/s in any dof: a hit hand may spin at a few hundred; a blow-up goes far past
ProgressCallback = Callable[[float], bool]  # fraction done -> keep going?
_OWN, _OTHER = 1, 8  # contact codes (see Simulation._geom_code): OWN + OTHER is a sum no other pair makes
_INV_SQRT3 = 1.0 / math.sqrt(3.0)
_UP = np.array([0.0, 0.0, 1.0])
_UNSEEN = object()
_FEW_CONTACTS = 12  # more than this (props in a scene), numpy picks a figure's contacts out before Python loops
_NO_DEPTHS = itertools.repeat(0.0)  # contact distances for a world without fixed geometry: never read
_ALL_WITHIN = 1.0 - 1e-9  # squared joint torques, in units of their limits, summed over every dof


@dataclass
class SimResult:
    """What a run recorded, one row per control step from ``frame_start``.

    Rows 0..``range_steps`` cover the range; any rows past it are the settling of a released figure (or of
    the scene's props) after the range, so arrays marked (K+1, ...) may hold ``settled_steps`` more rows.
    ``dt`` is the control step (s), ``fps`` the scene's frame rate; ``wall_time`` is the seconds spent
    stepping and ``mj_steps`` the MuJoCo steps taken.
    """

    dt: float
    fps: float
    frame_start: float
    qpos: np.ndarray          # (K+1, nq) the figure's own qpos: world addresses qpos_adr to qpos_adr + nq - 1
    qvel: np.ndarray          # (K+1, nv) the figure's own dofs: world addresses dof_adr to dof_adr + nv - 1
    body_pos: np.ndarray      # (K+1, n, 3) bone heads, world
    body_quat: np.ndarray     # (K+1, n, 4) bone frames, world
    wall_time: float
    mj_steps: int
    range_steps: int = -1     # control steps of the range; rows past it are the settling after it
    held: bool = False        # the figure was not re-acquired: the bake keeps the physics, no blend-out
    root_wrench: np.ndarray | None = None   # (K+1, 6) the root actuator's generalised force
    root_hold: np.ndarray | None = None     # (K+1,) its engagement, 0 released to 1 holding
    support_force: np.ndarray | None = None  # (K+1,) vertical force the floor and props carry, N
    contacts: np.ndarray | None = None       # (K+1,) contacts with anything but the figure itself
    static_depth: np.ndarray | None = None   # (K+1,) deepest into fixed geometry (not the floor), m
    releases: tuple = ()      # (frame, "release"/"engage", reason)
    qpos_adr: int = 0         # the world qpos address of qpos's first column (0 for a figure alone)
    dof_adr: int = 0          # the world dof address of qvel's first column

    @property
    def settled_steps(self) -> int:
        """Rows past the range: control steps simulated after it while the figure came to rest."""
        return len(self.qpos) - 1 - self.range_steps if self.range_steps >= 0 else 0

    def sample(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone heads and rotation matrices at scene frames, interpolated.

        Args:
            frames: (F,) scene frames, fractional; frames outside the recording hold its first or last row.

        Returns:
            ``(heads, rotations)``: (F, n, 3) bone heads, world, m, and (F, n, 3, 3) bone rotations, world
            (bone axes as columns).
        """
        u = (np.asarray(frames, dtype=float) - self.frame_start) / self.fps / self.dt
        k0 = np.clip(np.floor(u).astype(int), 0, len(self.qpos) - 2)
        a = np.clip(u - k0, 0.0, 1.0)
        pos = self.body_pos[k0] * (1 - a)[:, None, None] + self.body_pos[k0 + 1] * a[:, None, None]
        # Normalised lerp: over one 10 ms control step it stays within 0.001 deg of slerp (measured on a
        # run) at a fraction of the cost.
        q0, q1 = self.body_quat[k0], self.body_quat[k0 + 1]
        flip = np.where(np.einsum("fni,fni->fn", q0, q1) < 0.0, -1.0, 1.0)
        w1 = a[:, None] * flip
        rot = q0 * (1.0 - a)[:, None, None] + q1 * w1[:, :, None]
        return pos, quat.to_matrix(rot)


class Gains:
    """Nominal inertias, frequencies and limits; per-step gains are derived from them."""

    def __init__(self, humanoid: Humanoid, settings: SimSettings) -> None:
        m = humanoid.model
        # dof_M0: the composite inertia each dof moves, plus its armature.
        armature = m.dof_armature[humanoid.joint_dofs[:, 0]]
        self.inertia = m.dof_M0[humanoid.joint_dofs].mean(axis=1) + armature
        # Fingers and toes are mostly rotor armature (a numerical aid, known exactly): nothing to adapt.
        self.adapts = self.inertia > 4.0 * armature
        self.root_inertia = np.array([humanoid.total_mass, float(m.dof_M0[humanoid.root_dofs[3:]].mean())])
        self.adaptive = settings.gain_mode == "ADAPTIVE"
        groups = np.array([GROUPS.index(grp) for grp in humanoid.groups[1:]], dtype=int)
        self.groups = groups
        if self.adaptive:
            ts = np.asarray(settings.part_settling_time, dtype=float)[groups]
            ts = np.where(ts > 0, ts, settings.settling_time)
            shortest = MIN_SETTLING_PERIODS * settings.control_dt
            self.omega = mrac.omega_for(np.maximum(ts, shortest))
            self.zeta = np.ones(len(groups))
            self.root_omega = np.full(2, float(mrac.omega_for(max(settings.root_settling_time, shortest))))
            self.root_zeta = np.ones(2)
        else:
            self.omega = np.full(len(groups), 2 * np.pi * settings.joint_stiffness)
            self.zeta = np.full(len(groups), settings.joint_damping)
            self.root_omega = np.full(2, 2 * np.pi * settings.root_stiffness)
            self.root_zeta = np.full(2, settings.root_damping)
        self.omega_all = np.concatenate([self.omega, self.root_omega])
        self.torque_limit = humanoid.torque_limits
        self.root_limits = np.array([ROOT_FORCE_G * 9.81 * humanoid.total_mass,
                                     ROOT_TORQUE * humanoid.total_mass / 70.0])
        self.feedforward = bool(settings.feedforward)
        self.use_root = bool(settings.use_root_actuator)
        # Limp is limp, but tissue damps a joint: a ragdoll neither rattles nor whips a hand round at
        # thousands of radians per second when a car hits it.
        self.kv_floor = LIMP_DAMPING * self.inertia
        self.kv_floor_dof = self.kv_floor.repeat(3)


class Simulation:
    """Steps the humanoid through the reference; ``run`` or ``advance`` + ``result``."""

    def __init__(self, humanoid: Humanoid, reference: Reference, settings: SimSettings,
                 schedule: StrengthSchedule | None = None, impulses: tuple[Impulse, ...] = (),
                 data: mujoco.MjData | None = None) -> None:
        self.h = humanoid
        self.ref = reference
        self.settings = settings
        self.model = humanoid.model
        self.data = data if data is not None else mujoco.MjData(self.model)
        self.gains = Gains(humanoid, settings)
        K = reference.steps
        self.schedule = schedule or StrengthSchedule.constant(
            K, settings.joint_strength, settings.root_strength, settings.part_strength)
        self.schedule.check(K)
        self._impulse_blows: dict[int, list[tuple[int, float]]] = {}
        self.impulses = self._impulse_table(impulses)
        self.k = 0
        self.mj_steps = 0
        self.wall_time = 0.0
        n = len(humanoid.skeleton)
        nj = n - 1
        # Rows past K are for the settling after the range (a released figure coming to rest).
        self.settle_limit = int(round(settings.settle_time / reference.dt))
        rows = K + 1 + self.settle_limit
        # The figure's own qpos and dofs only: in a scene's world every other figure and prop records its own.
        self._q_span, self._v_span = own_span(humanoid)
        self._own_qpos, self._own_qvel = self.data.qpos[self._q_span], self.data.qvel[self._v_span]
        self.qpos = np.zeros((rows, len(self._own_qpos)))
        self.qvel = np.zeros((rows, len(self._own_qvel)))
        self.body_pos = np.zeros((rows, n, 3))
        self.body_quat = np.zeros((rows, n, 4))
        # Per step: the root actuator's generalised force (world linear, local angular), its engagement
        # and the vertical force the figure's supports (floor, props) carry.
        self.root_wrench = np.zeros((rows, 6))
        self.root_hold = np.ones(rows)
        self.support_force = np.zeros(rows)
        self.contacts = np.zeros(rows, dtype=np.int32)  # contacts of this figure with anything but itself
        self.static_depth = np.zeros(rows)  # deepest this figure is into fixed geometry (walls, ledges), m
        self._last_row = rows - 1
        self._mq = np.zeros(self.model.nv)
        self.targets = IntervalTargets.from_reference(reference, humanoid)
        # Reference-model errors (model minus capture), one row per joint, then root linear and angular:
        # eps and deps are views of one (rows, 2, 3) state that a matrix per row steps exactly.
        self._nj = nj
        self._model_state = np.zeros((nj + 2, 2, 3))
        self.eps, self.deps = self._model_state[:, 0], self._model_state[:, 1]
        # The root's rows, (position, rotation) of eps and of deps: seeded every step of a released figure.
        self._model_root_rows = ((self.eps[nj], self.eps[nj + 1]), (self.deps[nj], self.deps[nj + 1]))
        self._model_step = mrac.transition(self.gains.omega_all, reference.dt)
        # Held over interval k, the model is read at its middle: error, rate and acceleration at dt / 2.
        self._model_mid = mrac.transition(self.gains.omega_all, 0.5 * reference.dt, acceleration=True)
        self._zeros = np.zeros((nj + 2, 3))
        self._model_zero = True  # the model is the capture itself: skip its arithmetic
        self._joints_zero = True  # ... at least for every joint (the root may still carry an offset)
        self.servo = mrac.AdaptiveServo(np.concatenate([self.gains.inertia, self.gains.root_inertia]),
                                        np.concatenate([self.gains.torque_limit, self.gains.root_limits]), 3)
        self.recover_start = max(0, K - settings.recover_steps(reference.fps))
        self._recover_wanted = self.recover_start < K
        self._recover_from = None
        # _carries[body, j]: ball joint j lies between that body and the root (so moves it).
        self._carries = _descends_from(self.model.body_parentid)[:, self.model.jnt_bodyid[humanoid.joint_ids]]
        # Strength per control step, precomputed: global x part, and global x root (x the toggle).
        g = self.gains
        self._s_joint = self.schedule.joint[:, None] * self.schedule.parts[:, g.groups]
        if self.schedule.joints is not None:
            if self.schedule.joints.shape[1] != nj:
                raise InvalidSetting(f"strength schedule 'joints' has {self.schedule.joints.shape[1]} columns, "
                                     f"the figure has {nj} ball joints")
            self._s_joint = self._s_joint * self.schedule.joints
        self._s_root = self.schedule.joint * self.schedule.root * (1.0 if g.use_root else 0.0)
        self._weak = self._s_joint < 0.5
        self._root_weak = (self.schedule.joint * self.schedule.root < 0.5) & g.use_root
        self._joint_weak = self._weak.any(axis=1)
        self._any_weak = self._joint_weak | self._root_weak
        self._strength_changed = np.ones(K + 1, dtype=bool)
        self._strength_changed[1:] = np.any(self._s_joint[1:] != self._s_joint[:-1], axis=1)
        self._gains_dirty = True
        self._unit_dirty = True
        self._unit_gains = self._frequency_factors = self._strength = self._kcache = self._may_adapt = None
        # Model-following errors and rates for adaptation, joints then root; the root's rows are
        # written in place by _control_root.
        self._e_all, self._de_all = np.zeros((nj + 2, 3)), np.zeros((nj + 2, 3))
        self._e_joints, self._de_joints = self._e_all[:nj].reshape(-1), self._de_all[:nj].reshape(-1)
        self._active = np.zeros(nj + 2, dtype=bool)
        self._none_over = np.zeros(nj, dtype=bool)  # no joint at its torque limit
        self._limit_of = None  # the torque limits the per-dof inverse below was made from
        self._mj_dirty = True
        self._clamped_last = False
        self._hit_bodies: list[int] = []
        self._own_geom = humanoid.own_geoms
        self._floor_geom = np.zeros(self.model.ngeom, dtype=bool)
        if humanoid.floor_geom >= 0:
            self._floor_geom[humanoid.floor_geom] = True
        # Per geom: this figure OWN, the floor 0, anything else OTHER; a contact's two codes add up to
        # OWN + OTHER only between this figure and something it can be blocked by.
        self._geom_code = np.where(self._own_geom, _OWN, np.where(self._floor_geom, 0, _OTHER)).astype(np.int64)
        # Alone on the capture's floor there is nothing to hit or fall off: skip the checks.
        self._in_scene = bool((~self._own_geom & ~self._floor_geom).any())
        self._geom_code_list = self._geom_code.tolist()
        # Fixed world geometry other than the floor: what a body part must never go into.
        self._fixed_list = ((self.model.geom_bodyid == 0) & ~self._own_geom & ~self._floor_geom).tolist()
        self._any_fixed = any(self._fixed_list)
        self._contact_pairs: dict[int, tuple | None] = {}  # by g1 * ngeom + g2: see _contact_pair
        self._yield = 1.0
        weight = 9.81 * humanoid.total_mass
        keyed = None
        if self.schedule.release is not None:
            keyed = tuple(zip((self.schedule.release[:, 0] * weight).tolist(), self.schedule.release[:, 1].tolist(),
                              np.radians(self.schedule.release[:, 2]).tolist()))
        self.release = RootRelease(
            ReleaseThresholds("AUTO" if settings.root_release == "AUTO" and settings.use_root_actuator else "NEVER",
                              settings.release_force * weight, settings.release_distance,
                              math.radians(settings.release_tilt), keyed),
            reference.dt, settings.root_settling_time)
        self._knocked = False  # a knock displaced the figure: it carries on from where it landed
        self._anchor = np.zeros(3)
        self._settle_rate = reference.dt / ANCHOR_SETTLE
        self._return_decay = float(np.exp(-reference.dt / RETURN_TIME))
        self._recover_blocked = False  # released when the recover window came: the physics keeps the figure
        self.settled_steps = 0         # control steps simulated past the range
        self._held_at_end = None
        self.brace = 0.0               # 0..1: the arms reaching out for a fall
        # Where the capture stands, every run: the feet carry the weight, and support is watched.
        self.stance = humanoid.stance
        self._ref_support = self.stance.stance
        self._ref_stands = self._ref_support.any(axis=1).tolist()
        standing = self.stance.standing_feet()
        self._com_outside = self.stance.com_outside(standing).tolist()
        # Per step, the foot geoms of the sides the capture stands on: step k's are
        # ``_support_feet[_support_at[k]:_support_at[k + 1]]``. Per-step tables here are flat Python lists:
        # read one step at a time (a numpy scalar costs more than the arithmetic), and a list per step would
        # be thousands of objects for the garbage collector to count and, in Blender's heap, to sweep.
        foot_geoms = np.asarray(humanoid.foot_geoms, dtype=int)
        self._support_feet = np.broadcast_to(foot_geoms, standing.shape)[standing].tolist()
        self._support_at = np.concatenate([[0], np.cumsum(standing.sum(axis=1))]).tolist()
        self._root_body = int(humanoid.body_ids[0])
        self._com_out_steps = 0  # control steps the centre of mass has been held out past its feet
        self._n_feet = self.stance.share.shape[1]
        self._share_flat = self.stance.share.ravel().tolist()  # step k, foot i at k * n_feet + i
        self._share_any = self.stance.share.any(axis=1).tolist()
        self._near_glitch = reference.near_glitches(GLITCH_SECONDS).tolist()
        # A floor that follows the capture's stance height: its offset from the built height per step.
        self._floor_path = None
        if humanoid.floor_mocap >= 0:
            width = max(1, int(round(FLOOR_SMOOTHING / reference.dt)))
            padded = np.pad(self.stance.floor, width, mode="edge")
            smooth = np.convolve(padded, np.ones(2 * width + 1) / (2 * width + 1), mode="valid")
            if self.stance.sole.size:
                # Where the captured feet go through their own floor (a landing that sinks), the floor
                # gives way under them: the double should not stub its toes on what the capture passed.
                lowest = np.pad(self.stance.sole.min(axis=1), width, mode="edge")
                under = np.lib.stride_tricks.sliding_window_view(lowest, 2 * width + 1).min(axis=1)
                smooth = np.minimum(smooth, under + SINK_MARGIN)
            self._floor_path = (smooth - humanoid.floor_height).tolist()
            self._floor_last = len(self._floor_path) - 1
            self.floor_heights = smooth
            self._floor_z = self.data.mocap_pos[humanoid.floor_mocap]
            self._floor_now = None
        else:
            self.floor_heights = np.full(K + 1, humanoid.floor_height)
        feet = np.asarray(humanoid.foot_geoms, dtype=int)
        self._foot_of_geom = np.full(self.model.ngeom, -1, dtype=np.int64)
        self._foot_of_geom[feet] = np.arange(len(feet))
        self._foot_of_list = self._foot_of_geom.tolist()
        # Foot friction per step: the capture's grip while the root holds, plain friction once released.
        # The rows change only at contact changes: each step names the first row of its run of equal rows,
        # and a row is written into MuJoCo only when that changes (-1: plain friction).
        self._grip_rows = self.stance.grip(settings.friction) if len(feet) else None
        self._grip_run = _run_starts(self._grip_rows).tolist() if len(feet) else None
        self._grip_last = len(self._grip_rows) - 1 if len(feet) else 0
        self._grip_feet = feet
        self._grip_now = None
        self._full_grip = [float(settings.friction)] * len(feet)
        # Step k, foot i: the captured foot's x, y at 2 (k * n_feet + i).
        self._stance_xy_flat = self.stance.xy.ravel().tolist() if len(feet) else None
        self._push, self._no_torque = np.zeros(3), np.zeros(3)
        # Per foot: the load-weighted sum of its contact points and the load (Python floats: a handful).
        self._foot_cop = [[0.0, 0.0, 0.0] for _ in feet]
        self._foot_load = [0.0] * len(feet)
        self._feet_on: set = set()
        self._sole_point = np.zeros(3)
        self._support_now = 0.0
        self._contacts_now = 0
        self._static_depth_now = 0.0
        self._standing = False
        self._pressing = 0.0  # the steady part of the hardest contact force, N
        self._pressing_rate = reference.dt / PRESSING_TIME
        # The upper arms (joint row, the body of the bone they point at) reach out for a fall.
        self._brace_arms = []
        for i, part in enumerate(humanoid.parts):
            if part.segment == "upper_arm" and i > 0:
                children = [c for c in range(len(humanoid.parts)) if humanoid.skeleton.parents[c] == i]
                if children:
                    self._brace_arms.append((i - 1, int(humanoid.body_ids[children[0]])))
        # The neck and head joints turn the head away from the fall (the chin tucks in a fall backwards).
        tuck_joints = [i - 1 for i, part in enumerate(humanoid.parts) if part.segment in ("neck", "head") and i > 0]
        self._tuck_joints = [(j, HEAD_TUCK / len(tuck_joints)) for j in tuck_joints]
        self._fall_direction = None
        # Per braced joint: its row, its body's parent, the body's zero offset in it, and for an arm the bone's
        # direction in its body frame (the body of the bone it points at sits there), for a tuck its angle.
        frames = {}
        for j in [j for j, _ in self._brace_arms] + [j for j, _ in self._tuck_joints]:
            body = int(humanoid.body_ids[j + 1])
            frames[j] = int(self.model.body_parentid[body]), self.model.body_quat[body].copy()
        self._brace_arm_frames = [(j, *frames[j], self.model.body_pos[child].tolist()) for j, child in self._brace_arms]
        self._tuck_frames = [(j, *frames[j], angle) for j, angle in self._tuck_joints]
        self._brace_row_list = [j for j, _ in self._brace_arms] + [j for j, _ in self._tuck_joints]
        self._frame4, self._inverse4, self._turn4 = np.zeros(4), np.zeros(4), np.zeros(4)
        self._local3, self._want3, self._axis3 = np.zeros(3), np.zeros(3), np.zeros(3)
        self._braced_last = None
        # Per geom of this figure: a blow on a hand, forearm, foot or shin is mostly its own strike.
        distal = {i for i, part in enumerate(humanoid.parts) if part.segment in ("hand", "finger", "forearm", "foot",
                                                                                 "toe", "shin")}
        bone_of_body = {int(b): i for i, b in enumerate(humanoid.body_ids)}
        self._release_scale_list = [DISTAL_RELEASE if bone_of_body.get(int(b), -1) in distal else 1.0
                                    for b in self.model.geom_bodyid]
        self._down = np.array([0.0, 0.0, -1.0])
        self._up_target, self._up_now, self._conj_target = np.zeros(3), np.zeros(3), np.zeros(4)
        self._support_gap = None
        self._ray_geom = np.zeros(1, dtype=np.int32)
        self._limb_give = np.zeros(nj)  # how much of each joint's strength a blow took (1 - its yield)
        self._limb_yielding = False  # some joint still gives (the give is exactly 0 otherwise)
        self._was_yielding = False
        # Strong enough to be held up, per step: a weaker figure is let fall anyway.
        strong = (self._s_root >= 0.5) & ~self._weak.all(axis=1)
        # The per-step flags and the root's strength read every step, as Python lists (indexing numpy
        # for one scalar costs more).
        self._s_root_list, self._strength_changed_list = self._s_root.tolist(), self._strength_changed.tolist()
        self._any_weak_list, self._strong_list = self._any_weak.tolist(), strong.tolist()
        self._K = K
        # Per geom: the ball joints that carry its body, as bits; the joints free of every contact, by those bits.
        self._carries_of_geom = self._carries[self.model.geom_bodyid]
        self._carry_bits = [sum(1 << j for j in np.flatnonzero(row).tolist()) for row in self._carries_of_geom]
        self._uncarried_by_bits: dict[int, np.ndarray] = {}
        self._carry_bits_np = np.array(self._carry_bits, dtype=np.int64) if nj < 63 else None
        self._limb_give_decay = np.full(nj, math.exp(-reference.dt / RESPONSE_TIME))
        # Per geom of this figure: the give the hardest blow on it leaves in each joint (those carrying it,
        # and a share in the rest of the body).
        self._geom_give = (1.0 - YIELD_LIMB) * np.where(self._carries_of_geom, 1.0, NEIGHBOUR_GIVE)
        self._yield_full = YIELD_FULL_G * weight
        self._down_give = np.full(nj, 1.0 - FALLEN_TONE)
        self._stand_height = float(np.median(reference.root_pos[:, 2])) - humanoid.floor_height
        # Steps for the slowest joint's give to fade from a blow's to below 1e-6, when it snaps to 0
        # (a joint without stiffness never gets its strength back).
        slowest = float(self._limb_give_decay.max()) if nj else 0.5
        self._give_steps = (int(math.ceil(math.log(1e-6 / (1.0 - YIELD_LIMB)) / math.log(slowest)))
                            if slowest < 1.0 else K + 1)
        self._give_until = 0
        self._limb_yield_force = YIELD_LIMB_FORCE_G * 9.81 * humanoid.total_mass
        self._q_target, self._q_conj = np.zeros(4), np.zeros(4)
        self._root_err, self._root_derr = self._e_all[nj:], self._de_all[nj:]
        self._lead6 = np.zeros(6)
        self._root_unit_kp, self._root_unit_kv, self._root_inertia6 = np.zeros(6), np.zeros(6), np.zeros(6)
        self._root_vel6 = np.zeros(6)
        self._root_key = self._root_strength = self._root_inertia = None
        self._root_limits_of = self._root_limit_list = None
        self._rd = int(humanoid.root_dofs[0])  # this figure's free joint: six consecutive dofs
        self._bind_views()
        self._set_state(0)
        self._time0 = self.data.time
        self._record(0)

    # -- setup -------------------------------------------------------------
    def _impulse_table(self, impulses: tuple[Impulse, ...]) -> dict[int, list[tuple[int, np.ndarray]]]:
        table: dict[int, list[tuple[int, np.ndarray]]] = {}
        for imp in impulses:
            if imp.bone not in self.h.skeleton.index:
                raise InvalidSetting.choice("impulse bone", imp.bone, self.h.skeleton.names)
            k = int(round((imp.frame - self.ref.frame_start) / self.ref.fps / self.ref.dt))
            if k == self.ref.steps:  # after the last control step but inside the range: that step takes it
                k -= 1
            if not 0 <= k < self.ref.steps:
                raise InvalidSetting(f"impulse at frame {imp.frame:g} lies outside the simulated range")
            body = int(self.h.body_ids[self.h.skeleton.index[imp.bone]])
            # Spread over a few control steps: a hit takes time to travel through the body, and a
            # hand given all of it at once would outrun the collision detection.
            span = min(IMPULSE_STEPS, self.ref.steps - k)
            force = self.settings.impact_scale * np.asarray(imp.impulse, dtype=float) / (span * self.ref.dt)
            for j in range(span):
                table.setdefault(k + j, []).append((body, force))
            # A blow as hard as this force: the root may let go, the joints give.
            self._impulse_blows.setdefault(k, []).append((body, float(np.linalg.norm(force))))
        return table

    def _set_state(self, k: int) -> None:
        d, r, h = self.data, self.ref, self.h
        d.qpos[h.root_qpos] = np.concatenate([r.root_pos[k], r.root_quat[k]])
        d.qpos[h.joint_qpos] = r.joint_quats[k]
        d.qvel[h.root_dofs] = np.concatenate([r.root_linvel[k], r.root_angvel[k]])
        d.qvel[h.joint_dofs] = r.joint_angvel[k]
        mujoco.mj_forward(self.model, d)

    def set_plant_state(self, joint_quats: np.ndarray | None = None, joint_angvel: np.ndarray | None = None) -> None:
        """Start the figure away from the capture (tests, continuing a run).

        The reference model stays on the capture: the servos' own error dynamics
        are then the critically damped settling-time response.

        Args:
            joint_quats: (n-1, 4) ball-joint qpos (measured from ``Humanoid.joint_zero``), w first; None
                keeps the current pose.
            joint_angvel: (n-1, 3) ball-joint angular velocities, body frame, rad/s; None keeps them.
        """
        d, h = self.data, self.h
        if joint_quats is not None:
            d.qpos[h.joint_qpos] = joint_quats
        if joint_angvel is not None:
            d.qvel[h.joint_dofs] = joint_angvel
        mujoco.mj_forward(self.model, d)
        self._record(self.k)

    def _record(self, k: int) -> None:
        self.qpos[k] = self._own_qpos
        self.qvel[k] = self._own_qvel
        self.body_pos[k] = self._body_xpos()
        self.body_quat[k] = self._body_xquat()
        np.add(self._root_actuator, self._root_force, self.root_wrench[k])
        self.root_hold[k] = self._yield

    def _expected_time(self, k: int) -> float:
        return self._time0 + (k * self.h.substeps - 0.5) * self.model.opt.timestep

    # -- reference model ------------------------------------------------------
    def _seed_model(self, rows: np.ndarray | None, k: int, root: bool = False) -> None:
        """Let the model start where the figure is (rows of joints, None for none; the root too if asked)."""
        r = self.ref
        nj = self._nj
        if rows is not None and rows.any():
            q_now, w_now = self._joint_qpos().reshape(nj, 4), self._joint_qvel().reshape(nj, 3)
            self.eps[:nj][rows] = _log_relative(r.joint_quats[k][rows], q_now[rows])
            self.deps[:nj][rows] = w_now[rows] - r.joint_angvel[k][rows]
            self._joints_zero = False
        if root:
            # Every step of a released figure: through views bound once.
            (e_pos, e_rot), (de_pos, de_rot) = self._model_root_rows
            (pos, rot), (lin, ang) = self._root_now
            np.subtract(pos, r.root_pos[k], e_pos)
            np.subtract(lin, r.root_linvel[k], de_pos)
            mujoco.mju_subQuat(e_rot, rot, r.root_quat[k])
            np.subtract(ang, r.root_angvel[k], de_rot)
        self._model_zero = False

    def _recover_need(self, k: int) -> int:
        """Control steps a smooth return from here onto the capture needs without outrunning RECOVER_SPEEDS."""
        t, nj = self.targets, self._nj
        qpos = self._root_qpos
        dist = float(np.linalg.norm(qpos[:3] - t.root_pos[k]))
        turn = np.empty(3)
        mujoco.mju_subQuat(turn, t.root_quat[k], qpos[3:])
        joints = _log_relative(t.joint_quats[k], self._joint_qpos().reshape(nj, 4)) if nj else np.zeros((1, 3))
        joint = float(np.sqrt(np.einsum("ij,ij->i", joints, joints)).max())
        # A cubic blend's peak rate is 1.5x its mean.
        seconds = 1.5 * max(dist / RECOVER_SPEEDS[0], float(np.linalg.norm(turn)) / RECOVER_SPEEDS[1],
                            joint / RECOVER_SPEEDS[2])
        return int(math.ceil(seconds / self.ref.dt))

    def _recover_phase(self, k: float) -> float:
        """0 before the recover window, rising to 1 at the range's last step."""
        K = self.ref.steps
        if k < self.recover_start or self.recover_start >= K:
            return 0.0
        return min(1.0, (k - self.recover_start) / (K - self.recover_start))

    def _model_errors(self, k: int):
        """Model errors at the middle of interval k: (eps, deps, ddeps), rows as ``self.eps``."""
        if self._recover_from is not None:
            # A smooth blend from where the figure was onto the capture at frame_end.
            e0, de0, k0 = self._recover_from
            T = (self.ref.steps - k0) * self.ref.dt
            tau = min(1.0, (k + 0.5 - k0) * self.ref.dt / T)
            a, b, c = _blend_out(tau, T)
            held = self._recover_held
            e0 = e0 - held
            return held + a[0] * e0 + a[1] * de0, b[0] * e0 + b[1] * de0, c[0] * e0 + c[1] * de0
        if self._model_zero:
            return self._zeros, self._zeros, self._zeros
        # Outside the recover window the model runs at the nominal frequencies: one matmul.
        mid = self._model_mid @ self._model_state
        e, de, dde = mid[:, 0], mid[:, 1], mid[:, 2]
        if self._knocked:
            # The anchored root offset holds still: no pull back along the model's return path.
            nj = self._nj
            e[nj], de[nj], dde[nj] = self._anchor, 0.0, 0.0
        return e, de, dde

    # -- control -----------------------------------------------------------
    def _set_targets(self, k: int) -> None:
        """Drive toward interval k's targets (step k to k+1), held over its substeps.

        Joint arrays here are flat, three dofs (or four quaternion numbers) per joint in bone order,
        with the per-joint gains repeated per dof: elementwise numpy on them costs the least. Every
        control step runs this, so the common case (tracking the capture at full strength, nothing
        clamped) keeps to a few row copies and vector ops into preallocated buffers.
        """
        t, g = self.targets, self.gains
        nj = self._nj
        if (self._knocked and self._recover_wanted and self._recover_from is None and not self._recover_blocked
                and k < self.recover_start and k % RECOVER_CHECK_EVERY == 0 and self._yield >= 1.0
                and self._K - k <= self._recover_need(k)):
            # The way back is longer than the window: start early, so the return stays at the capture's speeds.
            self.recover_start = k
        # Each statement here runs every control step: the common case (no recover window, the model on
        # the capture, no brace) is kept to as few as it can be.
        phase = self._recover_phase(k) if k >= self.recover_start and not self._recover_blocked else 0.0
        if phase > 0.0:
            if self.release.released:
                # Released when the window comes (or during it): what physics made of the figure stays.
                self._recover_blocked, self._recover_from, phase = True, None, 0.0
            elif not g.omega_all.any():
                phase = 0.0  # no stiffness anywhere (Manual 0 Hz) leaves nothing to recover with: a ragdoll stays one
            elif self._recover_from is None:
                self._seed_model(np.ones(nj, dtype=bool), k, root=True)
                self._recover_from = (self.eps.copy(), self.deps.copy(), k)
                self._recover_held = np.zeros_like(self.eps)
                if self.settings.end_target == "NEXT_MOTION":
                    # The next motion is placed where the figure ends: no pulling back onto the capture's path.
                    self._recover_held[self._nj, :2] = self.eps[self._nj, :2]
        # Strength: global x part for joints, global x root for the root. The recover window leaves
        # strength to the animator (a ragdoll ending stays one) and stiffens what is there.
        s_root = self._s_root_list[k] * self._yield
        # Stiffen as the window closes, but not past what a 100 Hz loop holds.
        omega = g.omega_all if phase == 0.0 else np.maximum(
            g.omega_all, np.minimum(g.omega_all * (1.0 + _smoothstep(phase)), OMEGA_DT_MAX / self.ref.dt))
        # Where the model is the capture itself (all of it, or the joints' part) its arithmetic is skipped.
        if self._recover_from is None and self._model_zero:
            tracking = joints_tracking = True
            q_m, w_m = t.joint_quats_flat[k], t.joint_angvel_flat[k]
        else:
            tracking = False
            joints_tracking = self._recover_from is None and self._joints_zero
            e_m, de_m, dde_m = self._model_errors(k)
            if joints_tracking:
                q_m, w_m = t.joint_quats_flat[k], t.joint_angvel_flat[k]
            else:
                q_m = self._rotate_targets(t.joint_quats[k], e_m[:nj])
                w_m = t.joint_angvel_flat[k] + de_m[:nj].ravel()
        if self.brace > 0.0:
            q_m = self._braced(q_m)
        elif self._braced_last is not None:
            self._braced_last = None  # the next brace starts from the capture's own targets
        # The spring target is the model's pose unless a joint saturates (rewritten below then).
        err = self._aim_joints(q_m)
        w_now = self._joint_qvel()
        (kp, kp_dof, kv_track_dof, kv_dof), (_, s_dof) = self._joint_gains(k, phase, omega)
        # tau = kp err + kv (w_m - w) + ff, with -kv w left to MuJoCo's implicit joint damping; the
        # passive floor of the damping pulls towards rest, not towards the model. The applied force is
        # formed in MuJoCo's own array where the joints are contiguous.
        ff = self._ff
        np.multiply(kv_track_dof, w_m, ff)
        d = self.data
        if g.feedforward:
            # Inverse dynamics of the capture: M(q) qacc_d + gravity and Coriolis,
            # with M and the bias as MuJoCo computed them last step.
            mq = self._mq
            mujoco.mj_mulM(self.model, d, mq, t.qacc[k])
            mq += self._d_bias
            self._standing = self._share_any[k] and bool(self._feet_on)
            if self._standing:
                self._support_feedforward(k, mq)
            ff += self._mq_joint() if s_dof is None else s_dof * self._mq_joint()
        if not joints_tracking:
            dde = (self.servo.inertia[:nj] if g.adaptive else g.inertia)[:, None] * dde_m[:nj]
            dde = dde.ravel()
            ff += dde if s_dof is None else s_dof * dde
        if mrac.LOAD_RATE and g.adaptive:
            load = self.servo.load[:nj].ravel()
            ff += load if s_dof is None else s_dof * load
        # Scale the whole joint torque into the muscle's limit: the spring through its target, the
        # damping through its coefficient (still implicit, never an explicit velocity feedback).
        if g.torque_limit is not self._limit_of:
            self._limit_of, self._inv_limit_dof = g.torque_limit, (1.0 / g.torque_limit).repeat(3)
        tau = self._tau
        np.multiply(kp_dof, err, tau)
        tau += ff
        tau -= np.multiply(kv_dof, w_now, self._tau_scratch)
        tau *= self._inv_limit_dof  # in units of the joint's limit
        # Within the unit ball over all dofs together no joint's torque can pass its limit (the margin
        # covers rounding); past it, no dof at 1/sqrt(3) of its limit means the same. Otherwise the exact test.
        if tau.dot(tau) > _ALL_WITHIN and np.maximum.reduce(np.abs(tau, self._tau_scratch)) > _INV_SQRT3:
            tau *= tau
            total2 = tau[0::3] + tau[1::3] + tau[2::3]
            over = total2 > 1.0
            clamped = bool(over.any())
        else:
            over, clamped = self._none_over, False
        if clamped:
            c = np.ones(nj)
            c[over] = 1.0 / np.sqrt(total2[over])
            c_dof = c.repeat(3)
            target = q_m.copy()
            target.reshape(nj, 4)[over] = self._rotate_from_now(err * c_dof)[over]
            ff *= c_dof
            kv_dof = np.maximum(kv_dof * c_dof, g.kv_floor_dof)
            self._set_joint_spring(target)
        # MuJoCo's coefficients: rewritten when the gains changed or a saturated joint scaled its damping.
        if self._mj_dirty or clamped or self._clamped_last:
            self._set_joint_gains(kp, kv_dof)
            self._mj_dirty = False
        self._clamped_last = clamped
        if ff is not self._ff_applied:
            self._set_joint_force(ff)

        self._control_root(k, s_root, phase, omega, None if tracking else (e_m, de_m, dde_m))
        if k % ADAPT_EVERY == 0 and g.adaptive:
            # A blocked limb (foot on the floor, hand on a wall) is not a heavy one: joints carrying a
            # contact, saturated, limp or in the recover window hold their estimates.
            active = self._active
            if phase == 0.0:
                free = self._uncarried() if d.ncon else None
                joints = active[:nj]
                if free is not None:
                    np.logical_and(self._adapting(), free, joints)
                else:
                    joints[:] = self._adapting()
                if clamped:
                    joints &= ~over
                active[nj:] = s_root >= 0.5
            else:
                active[:] = False
            self._e_joints[:] = err
            np.subtract(w_m, w_now, self._de_joints)
            self.servo.update(omega, self._e_all, self._de_all, None, ADAPT_EVERY * self.ref.dt, active,
                              None if tracking else dde_m)
            self._unit_dirty = True
            # The root's estimates mostly stay in the dead zone at their nominal value: its gains are
            # redone only when they moved.
            root_inertia = self.servo.inertia[nj:].tolist()
            if root_inertia != self._root_inertia:
                self._root_inertia = root_inertia
                self._root_key = None
        if self._floor_path is not None:
            floor = self._floor_path[k if k < self._floor_last else self._floor_last]
            if floor != self._floor_now:  # it follows the stance height: mostly still between steps
                self._floor_z[2] = self._floor_now = floor
        if self._grip_run is not None:
            run = -1 if self.release.released else self._grip_run[k if k < self._grip_last else self._grip_last]
            if run != self._grip_now:  # cheaper to compare than to write
                self._grip_column[self._grip_feet] = self._full_grip if run < 0 else self._grip_rows[run]
                self._grip_now = run
        # Apply this interval's hits, clear the last one's.
        if self._hit_bodies:
            d.xfrc_applied[self._hit_bodies] = 0.0
            self._hit_bodies = []
        if self.impulses:
            for body, force in self.impulses.get(k, ()):
                d.xfrc_applied[body, :3] += force
                self._hit_bodies.append(body)
            # The limbs give once the blow has gone through them (at full strength they absorb it first:
            # a hand gone soft under a hard hit would be flung off its arm).
            for body, magnitude in self._impulse_blows.get(k - IMPULSE_STEPS, ()):
                self._give(np.where(self._carries[body], 1.0, NEIGHBOUR_GIVE) * (1.0 - YIELD_LIMB), magnitude)
            for _, magnitude in self._impulse_blows.get(k, ()):
                if self.release.thresholds.automatic and magnitude > self.release.thresholds.at(k)[0]:
                    # How hard, as the speed it gives the whole body against IMPULSE_DV_SCALE.
                    impulse = magnitude * IMPULSE_STEPS * self.ref.dt
                    self.release.release(k, f"an impulse of {impulse:.0f} N*s",
                                         impulse / self.h.total_mass / IMPULSE_DV_SCALE)

    def _uncarried(self) -> np.ndarray:
        """(nj,) bool: the ball joints that carry none of this step's contacts (a blocked limb is not a heavy one)."""
        d = self.data
        if d.ncon > _FEW_CONTACTS and self._carry_bits_np is not None:  # a scene's props: one numpy pass
            mask = int(np.bitwise_or.reduce(self._carry_bits_np[d.contact.geom.ravel()]))
        elif d.ncon > _FEW_CONTACTS:
            return ~np.logical_or.reduce(self._carries_of_geom[d.contact.geom.ravel()], axis=0)
        else:
            bits = self._carry_bits
            mask = 0
            for g1, g2 in self.data.contact.geom.tolist():
                mask |= bits[g1] | bits[g2]
        free = self._uncarried_by_bits.get(mask)
        if free is None:
            if len(self._uncarried_by_bits) > 1024:  # a tumbling figure touches many combinations
                self._uncarried_by_bits.clear()
            free = np.array([not (mask >> j) & 1 for j in range(self._nj)], dtype=bool)
            self._uncarried_by_bits[mask] = free
        return free

    def _adapting(self) -> np.ndarray:
        """(nj,) bool: the joints strong enough (and heavy enough) to adapt their estimates at this strength.

        Asked only on adaptation steps: a yielding limb's strength changes every step.
        """
        if self._may_adapt is None:
            self._may_adapt = (self._strength[0] >= 0.5) & self.gains.adapts
        return self._may_adapt

    def _joint_gains(self, k: int, phase: float, omega: np.ndarray):
        """((kp per joint, kp, kv_track, kv per dof), (strength per joint, per dof or None)).

        kp = s I w^2 and kv = 2 zeta s I w: the unit gains (s = 1) change with adaptation and in the
        recover window, the strength s with the schedule and a yielding limb; each part is redone only
        then. kv is floored (a limp limb keeps a hint of viscosity); kv_track is what the model asks.
        """
        if not (phase > 0.0 or self._unit_dirty or self._limb_yielding or self._was_yielding or self._gains_dirty
                or self._strength_changed_list[k]):
            return self._kcache, self._strength  # nothing they depend on changed (the common step)
        g, nj = self.gains, self._nj
        if phase > 0.0 or self._unit_dirty:
            inertia = self.servo.inertia[:nj] if g.adaptive else g.inertia
            factors = self._frequency_factors
            if phase > 0.0 or factors is None:
                wj = omega[:nj]
                w2 = wj * wj
                factors = w2, w2.repeat(3), (2.0 * g.zeta * wj).repeat(3)
                # The nominal frequencies' factors are kept; the recover window's change every step.
                self._frequency_factors = None if phase > 0.0 else factors
            w2, w2_dof, damping_dof = factors
            inertia_dof = inertia.repeat(3)
            self._unit_gains = inertia * w2, inertia_dof * w2_dof, inertia_dof * damping_dof
            self._unit_dirty = False
            self._gains_dirty = True
        yielding = self._limb_yielding
        if yielding or self._was_yielding or self._strength_changed_list[k] or self._strength is None:
            s_joint = self._s_joint[k] * (1.0 - self._limb_give) if yielding else self._s_joint[k]
            full = bool(np.logical_and.reduce(s_joint == 1.0))  # full strength: the unit gains as they are
            self._strength = s_joint, None if full else s_joint.repeat(3)
            self._may_adapt = None
            self._gains_dirty = True
        self._was_yielding = yielding
        if self._gains_dirty:
            s_joint, s_dof = self._strength
            unit_kp, unit_kp_dof, unit_kv_dof = self._unit_gains
            if s_dof is None:
                kp, kp_dof, kv_track_dof = unit_kp, unit_kp_dof, unit_kv_dof
            else:
                kp, kp_dof, kv_track_dof = s_joint * unit_kp, s_dof * unit_kp_dof, s_dof * unit_kv_dof
            self._kcache = kp, kp_dof, kv_track_dof, np.maximum(kv_track_dof, g.kv_floor_dof)
            self._mj_dirty = True
            self._gains_dirty = False
        return self._kcache, self._strength

    def _control_root(self, k: int, strength: float, phase: float, omega: np.ndarray, model) -> None:
        """The root virtual actuator; on adaptation steps it also leaves its model-following errors in
        ``_root_err`` and ``_root_derr`` (rows of ``_e_all`` and ``_de_all``).

        ``model``: the reference model's (errors, rates, accelerations) for every row, or None while
        it is the capture itself.
        """
        if strength == 0.0 and self._root_strength == 0.0 and self.release.released:
            # Let go, its gains already zero and its force cleared: the actuator pulls with nothing, and a
            # released figure is measured against the capture's path, not against these targets. They are
            # set again on the step the hand comes back (the rows they feed MRAC do not adapt below 0.5).
            return
        t, g = self.targets, self.gains
        tracking = model is None
        pos = self._mocap_pos
        if tracking:
            q_target = t.root_quat[k]
            pos[:] = t.root_pos[k]
        else:
            nj = self._nj
            er, der, dder = model[0][nj:], model[1][nj:], model[2][nj:]
            q_target = self._q_target
            q_target[:] = t.root_quat[k]
            mujoco.mju_quatIntegrate(q_target, er[1], 1.0)
            np.add(t.root_pos[k], er[0], pos)
        self._mocap_quat[:] = q_target
        if self._standing:
            # Standing, the legs on the floor set the height: the root's vertical pull gives way by
            # ROOT_STANCE_GIVE, so a capture foot that dips under the floor does not drive the sole into it.
            z = pos.item(2)
            pos[2] = z + ROOT_STANCE_GIVE * (self._root_qpos.item(2) - z)
        # Unit gains (strength 1) follow the recover window's stiffening (a function of phase) and
        # adaptation (which clears the key); the actuators' coefficients also follow strength.
        if phase != self._root_key:
            self._root_unit_gains(phase, omega)
        if strength != self._root_strength:
            kp = self._root_unit_kp * strength
            self._act_kp[:] = kp
            np.negative(kp, kp)
            self._act_bias_p[:] = kp
            self._act_bias_v[:] = self._root_unit_kv * -strength
            self._root_strength = strength
        adapt = k % ADAPT_EVERY == 0 and g.adaptive
        # Lead: ctrl = (kv/kp) v_target turns kp (ctrl - x) - kv x' into kp (-x) + kv (v_target - x').
        if tracking:
            np.multiply(t.root_vel_local[k], self._lead6, self._root_ctrl)  # the capture's velocity, in its frame
        else:
            # The model's velocity, linear part turned into the target's frame.
            vel = self._root_vel6
            np.add(t.root_vel_local[k, 3:], der[1], vel[3:])
            mujoco.mju_negQuat(self._q_conj, q_target)
            mujoco.mju_rotVecQuat(vel[:3], t.root_vel_world[k] + der[0], self._q_conj)
            self._root_ctrl[:] = vel * self._lead6
        if strength > 0.0:
            ff = self._root_force  # formed where MuJoCo reads it
            if g.feedforward:
                ff[:] = self._mq_root  # root row of the inverse dynamics
            else:
                ff[:] = 0.0
            if not tracking:
                ff += self._root_inertia6 * dder.ravel()
            if mrac.LOAD_RATE and g.adaptive:
                ff += self.servo.load[self._nj:].ravel()
            # Like the actuator's force range, the virtual force has a ceiling.
            if strength != 1.0:
                ff *= strength
            fx, fy, fz, tx, ty, tz = ff.tolist()
            lin, rot = math.hypot(fx, fy, fz), math.hypot(tx, ty, tz)
            if g.root_limits is not self._root_limits_of:
                self._root_limits_of, self._root_limit_list = g.root_limits, g.root_limits.tolist()
            lin_limit, rot_limit = self._root_limit_list
            if lin > lin_limit:
                ff[:3] *= lin_limit / lin
            if rot > rot_limit:
                ff[3:] *= rot_limit / rot
        else:
            self._root_force[:] = 0.0
        if adapt:
            qpos, qv, e, de = self._root_qpos, self._root_qvel, self._root_err, self._root_derr
            if strength > 0.0:
                np.subtract(t.root_pos[k] if tracking else t.root_pos[k] + er[0], qpos[:3], e[0])
                mujoco.mju_subQuat(e[1], q_target, qpos[3:])
            if tracking:
                v_lin, w_rot = t.root_vel_world[k], t.root_vel_local[k, 3:]
            else:
                v_lin, w_rot = t.root_vel_world[k] + der[0], self._root_vel6[3:]
            np.subtract(v_lin, qv[:3], de[0])
            np.subtract(w_rot, qv[3:], de[1])

    def _root_unit_gains(self, phase: float, omega: np.ndarray) -> None:
        """The root actuator's gains at strength 1, and its lead, from the inertia estimate and ``omega``."""
        g, nj = self.gains, self._nj
        # Two numbers each (linear, angular): Python floats beat numpy calls here.
        inertia = self.servo.inertia[nj:] if g.adaptive else g.root_inertia
        (i_lin, i_ang), (w_lin, w_ang) = inertia.tolist(), omega[nj:].tolist()
        z_lin, z_ang = g.root_zeta.tolist()
        kp_lin, kp_ang = i_lin * w_lin * w_lin, i_ang * w_ang * w_ang
        kv_lin, kv_ang = 2.0 * z_lin * i_lin * w_lin, 2.0 * z_ang * i_ang * w_ang
        self._root_unit_kp[:] = (kp_lin,) * 3 + (kp_ang,) * 3
        self._root_inertia6[:] = (i_lin,) * 3 + (i_ang,) * 3
        self._root_unit_kv[:] = (kv_lin,) * 3 + (kv_ang,) * 3
        # The lead kv / kp does not depend on strength.
        self._root_lead = (kv_lin / kp_lin if kp_lin > 0 else 0.0, kv_ang / kp_ang if kp_ang > 0 else 0.0)
        self._lead6[:] = (self._root_lead[0],) * 3 + (self._root_lead[1],) * 3
        self._root_key = phase
        self._root_strength = None

    def _support_feedforward(self, k: int, mq: np.ndarray) -> None:
        """Let the standing feet carry what the root would: tau -= J_foot^T f over the feet in contact.

        ``mq`` holds the capture's inverse dynamics with the body floating (the root row is the whole
        force that holds it up); the share of it that the captured stance puts on each foot now in
        contact is moved onto that foot's sole, so the legs push on the ground and the root is left
        with the residual (the moment the feet cannot make, and any force beyond friction).
        """
        rd = self._rd
        fx, fy, fz = mq[rd:rd + 3].tolist()
        if fz <= 0.0:
            return  # the capture accelerates down faster than gravity: nothing for the ground to carry
        base = k * self._n_feet
        shares, xy = self._share_flat, self._stance_xy_flat
        xpos = self._geom_xpos
        foot_list = self._foot_list
        loads = []
        total = 0.0
        for i in self._feet_on:
            share = shares[base + i]
            if share <= 0.0:
                continue
            # A foot that has come away from where the capture plants it cannot take the capture's load
            # (the capture pivots or skates on it): the root keeps carrying that share.
            x, y, _ = xpos[foot_list[i]].tolist()
            at = 2 * (base + i)
            sx, sy = xy[at], xy[at + 1]
            miss = math.hypot(x - sx, y - sy)
            if miss >= FOOT_MISS_FULL:
                continue
            if miss > FOOT_MISS_OK:
                share *= (FOOT_MISS_FULL - miss) / (FOOT_MISS_FULL - FOOT_MISS_OK)
            loads.append((i, share))
            total += share
        if total <= 1e-9:
            return
        across = math.hypot(fx, fy)
        limit = SUPPORT_FRICTION * self.settings.friction * fz
        if across > limit:
            fx, fy = fx * limit / across, fy * limit / across
        m, d = self.model, self.data
        push, point, no_torque = self._push, self._sole_point, self._no_torque
        cop, foot_load, foot_body = self._foot_cop, self._foot_load, self._foot_body_list
        apply = mujoco.mj_applyFT
        for i, share in loads:
            w = -share / total
            push[0], push[1], push[2] = w * fx, w * fy, w * fz
            c, load = cop[i], foot_load[i]
            point[0], point[1], point[2] = c[0] / load, c[1] / load, c[2] / load
            # mq += J_point^T (-share * force), in one C call.
            apply(m, d, push, no_torque, point, foot_body[i], mq)

    def _give(self, give: np.ndarray, force: float) -> None:
        """Joints soften by ``give`` (at the hardest blow) scaled by how hard ``force`` (N) hits."""
        scale = min(1.0, force / self._yield_full)
        if scale <= 0.0:
            return
        np.maximum(self._limb_give, give * scale, self._limb_give)
        self._limb_yielding = True
        self._give_until = self.k + self._give_steps

    def _braced(self, q_m: np.ndarray) -> np.ndarray:
        """Joint targets with the arms reaching toward the fall and the head turned away from it, by ``brace``.

        A handful of joints: MuJoCo's quaternion calls and Python floats cost less here than numpy's.
        """
        v = self._root_qvel
        speed = math.hypot(v[0], v[1])
        if speed >= 0.2:
            self._fall_direction = (float(v[0]) / speed, float(v[1]) / speed, 0.0)
        elif self._fall_direction is None:
            return q_m
        # A body slowing down (on the ground, or at the top of a tumble) keeps the way it was going.
        fx, fy, _ = self._fall_direction
        q = q_m.reshape(-1, 4).copy()
        xquat, brace = self.data.xquat, self.brace
        frame, inverse, local = self._frame4, self._inverse4, self._local3
        # The upper arms point down toward where the body falls (unit, horizontal): the hands meet the ground.
        norm = math.sqrt(fx * fx + fy * fy + 1.0)
        want = self._want3
        want[0], want[1], want[2] = fx / norm, fy / norm, -1.0 / norm
        for j, parent, offset, along in self._brace_arm_frames:
            # The bone's direction in its body frame, and the wanted one in the joint's frame (parent x zero).
            mujoco.mju_mulQuat(frame, xquat[parent], offset)
            mujoco.mju_negQuat(inverse, frame)
            mujoco.mju_rotVecQuat(local, want, inverse)
            q[j] = _slerp4(q[j].tolist(), _between(along, local.tolist()), brace)
        # The head turns up and away from the fall: a rotation about (fall x up), in each joint's frame, on
        # top of the capture's own neck and head.
        axis = self._axis3
        axis[0], axis[1], axis[2] = fy, -fx, 0.0
        turn = self._turn4
        for j, parent, offset, angle in self._tuck_frames:
            mujoco.mju_mulQuat(frame, xquat[parent], offset)
            mujoco.mju_negQuat(inverse, frame)
            mujoco.mju_rotVecQuat(local, axis, inverse)
            mujoco.mju_axisAngle2Quat(turn, local, angle * brace)
            mujoco.mju_mulQuat(q[j], turn, q[j].copy())
        # The braced joints' targets turn no faster than BRACE_TURN_SPEED from where they were last step
        # (the capture's own targets when the brace begins): the limb reaches, the servo does not fling it.
        rows = self._brace_row_list
        last = self._braced_last if self._braced_last is not None else [q_m[4 * j:4 * j + 4].tolist() for j in rows]
        step = BRACE_TURN_SPEED * self.ref.dt
        now = []
        for j, before in zip(rows, last):
            target = q[j].tolist()
            angle = _angle4(before, target)
            if angle > step:
                target = _slerp4(before, target, step / angle)
                q[j] = target
            now.append(target)
        self._braced_last = now
        return q.ravel()

    def _lost_footing(self, k: int) -> str | None:
        """Why the double has lost its footing where the capture stands (None: it has not).

        Its centre of mass has stayed COM_OUTSIDE_TIME more than COM_OUTSIDE further outside its feet than
        the capture's lies outside the capture's, the feet being those the capture stands on (a walk leans out
        of its support by a fraction of a stride; a trip far more). Feet that touch nothing are
        ``_unsupported``'s.
        """
        first, stop = self._support_at[k], self._support_at[k + 1]
        if first == stop or not self._feet_on or k < SETTLE_IN_STEPS:
            return None
        # The double's feet where the capture stands on them (contact timing differs by a few hundredths of a
        # second at every heel strike; where the feet are does not).
        xpos = self._geom_xpos
        feet = [xpos[g].tolist()[:2] for g in self._support_feet[first:stop]]
        px, py, _ = self.data.subtree_com[self._root_body].tolist()
        com_outside = self._com_outside[k]
        # Outside the hull is never further than the nearest foot: close to one, the hull need not be built.
        nearest = min(math.hypot(px - x, py - y) for x, y in feet)
        beyond = outside_support((px, py), feet) - com_outside if nearest - com_outside > COM_OUTSIDE else 0.0
        # Held there, not only passing through: a figure the hand has just taken back after a shove is still
        # leaning out as the hand brings it back over its feet.
        self._com_out_steps = self._com_out_steps + SUPPORT_EVERY if beyond > COM_OUTSIDE else 0
        if self._com_out_steps * self.ref.dt >= COM_OUTSIDE_TIME:
            return "the centre of mass left the feet"
        return None

    def _unsupported(self) -> bool:
        """The capture stands on a foot here, but below the double's feet there is nothing near."""
        if not self._ref_stands[min(self.k, len(self._ref_stands) - 1)]:
            return False  # the capture itself is in the air (a run, a jump): so may the double be
        if self._feet_on and not self._knocked:
            return False  # a foot stands on something (a knocked figure's ground height is still tracked)
        return self._lowest_gap() >= SUPPORT_GAP

    def _lowest_gap(self) -> float:
        """Height of the double's lowest foot above the ground straight below it (inf: none below)."""
        m, d = self.model, self.data
        feet = self._foot_geoms
        bottoms = geom_bottoms(m, d, feet).tolist()
        xpos = self._geom_xpos
        gaps = []
        for i, g in enumerate(self._foot_list):
            start = xpos[g]
            dist = mujoco.mj_ray(m, d, start, self._down, None, 1, self._foot_bodies[g], self._ray_geom)
            if dist >= 0:
                gaps.append(bottoms[i] - (start[2] - dist))
        self._support_gap = min(gaps) if gaps else None
        return math.inf if self._support_gap is None else self._support_gap

    def _scan_contacts(self) -> tuple[float, float]:
        """This step's contacts: which feet stand, the vertical support, and the hardest blow.

        A figure has a handful of contacts: one pass over them in Python beats two dozen numpy calls on
        arrays of five.

        Returns:
            (the hardest blow's normal force, N; the same scaled for where it lands, for the release test).
        """
        d = self.data
        feet_on = self._feet_on
        feet_on.clear()
        ncon = d.ncon
        if not ncon:
            self._support_now = 0.0
            self._contacts_now = 0
            self._static_depth_now = 0.0
            return 0.0, 0.0
        contact = d.contact
        pairs, n_geom = self._contact_pairs, self.model.ngeom
        efc_force = d.efc_force
        rows = slice(None)  # read once each (the feet stand on most steps: their points are wanted)
        if ncon > _FEW_CONTACTS and self._in_scene:
            # Props stacked on each other, other figures: numpy picks out this figure's contacts (in their
            # order) before Python looks at any.
            own = self._own_geom[contact.geom]
            rows = np.flatnonzero(own[:, 0] | own[:, 1])
        geoms = contact.geom[rows].tolist()
        addrs = contact.efc_address[rows].tolist()
        normal_zs = contact.frame[rows, 2].tolist()
        positions = contact.pos[rows].tolist()
        dists = contact.dist[rows].tolist() if self._any_fixed else _NO_DEPTHS  # no walls or ledges: no depth to watch
        support = 0.0
        count = 0
        static_depth = 0.0
        blows = None
        cop, load = self._foot_cop, self._foot_load
        for (g1, g2), addr, normal_z, (x, y, z), dist in zip(geoms, addrs, normal_zs, positions, dists):
            pair = pairs.get(g1 * n_geom + g2, _UNSEEN)
            if pair is _UNSEEN:
                pair = self._contact_pair(g1, g2)
            if pair is None:
                continue
            own, towards_own, foot, blocking, fixed = pair
            count += 1
            if fixed and -dist > static_depth:
                static_depth = -dist
            normal = abs(efc_force.item(addr)) if addr >= 0 else 0.0
            # The normal runs from geom1 to geom2: its z, turned to point into the figure.
            nz = towards_own * normal_z
            if nz > SUPPORT_NORMAL_Z:
                support += normal * nz
                if foot >= 0:
                    # Each standing foot's centre of pressure: where the ground pushes on it now.
                    w = normal + 1e-9
                    if foot not in feet_on:
                        feet_on.add(foot)
                        cop[foot] = [w * x, w * y, w * z]
                        load[foot] = w
                    else:
                        c = cop[foot]
                        c[0] += w * x
                        c[1] += w * y
                        c[2] += w * z
                        load[foot] += w
            elif blocking:  # standing on a prop or a ledge is support, not a blow
                if blows is None:
                    blows = []
                blows.append((own, normal * self.settings.impact_scale))
        self._support_now = support
        self._contacts_now = count
        self._static_depth_now = static_depth
        if blows is None:
            return 0.0, 0.0
        hardest = max(f for _, f in blows)
        for g, f in blows:
            if f > self._limb_yield_force:
                self._give(self._geom_give[g], f)
        return hardest, max(f / self._release_scale_list[g] for g, f in blows)

    def _contact_pair(self, g1: int, g2: int):
        """What a contact between geoms g1 and g2 means to this figure, cached per pair.

        Returns:
            None for a contact that is not this figure's against the floor or something else; otherwise
            (this figure's geom, +1 or -1 turning the contact normal into the figure, its foot index or -1,
            whether the other geom can block it (not the floor), whether either geom is fixed geometry).
        """
        code = self._geom_code_list
        c1, c2 = code[g1], code[g2]
        total = c1 + c2
        if total != _OWN and total != _OWN + _OTHER:
            pair = None
        else:
            own, towards_own = (g2, 1.0) if c2 == _OWN else (g1, -1.0)
            pair = (own, towards_own, self._foot_of_list[own], total == _OWN + _OTHER,
                    self._fixed_list[g1] or self._fixed_list[g2])
        self._contact_pairs[g1 * self.model.ngeom + g2] = pair
        return pair

    def _update_release(self, k: int) -> None:
        """Watch for the world winning (and for the figure being re-acquired); step the root's hold."""
        if self._limb_yielding:
            give = self._limb_give
            give *= self._limb_give_decay
            if self.k >= self._give_until:  # back to full strength: exactly, so the gains stop changing
                give[:] = 0.0
                self._limb_yielding = False
        _, pressing = self._scan_contacts()
        # A blow is a sudden rise in contact force: leaning on a wall or resting a hand on a box is not.
        last = self._pressing
        blow = pressing - last
        self._pressing = last + (pressing - last) * (1.0 if k < SETTLE_IN_STEPS else self._pressing_rate)
        rel = self.release
        if rel.thresholds.automatic:
            k_ref = self.k if self.k < self._K else self._K
            impact_force, distance, max_tilt = rel.thresholds.at(k_ref)
            if blow > impact_force and k >= SETTLE_IN_STEPS:
                rel.release(k, f"a blow of {blow:.0f} N", blow / max(impact_force, 1e-9))
            if self.k % SUPPORT_EVERY == 0 and self._strong_list[k_ref]:
                off, tilt, height = self._root_offsets(k_ref)
                if not rel.released and self._near_glitch[k_ref]:
                    pass  # the capture itself jumps here: a miss is the capture's, not the world winning
                elif not rel.released:
                    lost = self._lost_footing(k_ref)
                    if self._unsupported():
                        rel.release(k, "the ground under the feet is gone")
                    elif lost is not None:
                        rel.release(k, lost)
                    elif off > distance or tilt > max_tilt:
                        rel.release(k, "pushed too far off the capture")
                else:
                    supported = bool(self._feet_on) and self._lowest_gap() < SUPPORT_TOLERANCE
                    # Near the path, and no longer carried away from it: a shove plays out before the hand
                    # takes hold again.
                    drift = self._root_qvel[:2] - self.targets.root_vel_world[min(k_ref, self._K), :2]
                    rel.observe(k, SUPPORT_EVERY, supported, tilt < REACQUIRE_TILT,
                                off < REACQUIRE_FACTOR * distance
                                and abs(height) < REACQUIRE_HEIGHT
                                and math.hypot(drift[0], drift[1]) < REACQUIRE_DRIFT)
            if rel.released or self.brace > 0.0:
                self._update_brace(k_ref)
            if rel.released and self.k % SUPPORT_EVERY == 0 and self._is_down():
                # Knocked down: the muscles let the body lie instead of holding a standing pose on the floor.
                self._give(self._down_give, self._yield_full)
        self._yield = rel.step()
        if rel.released:
            self._knocked = True

    def _root_offsets(self, k: int, against_capture: bool = False) -> tuple[float, float, float]:
        """The root against where its actuator pulls: (horizontal distance m, tilt rad, height m).

        While released (or ``against_capture``) the actuator's target waits with the figure, so the
        capture's path is the reference then.
        """
        qpos = self._root_qpos
        if self.release.released or against_capture:
            target_pos = self.targets.root_pos[min(k, self.ref.steps - 1)]
            target_quat = self.targets.root_quat[min(k, self.ref.steps - 1)]
        else:
            target_pos, target_quat = self._mocap_pos, self._mocap_quat
        qx, qy, qz = qpos[:3].tolist()
        tx, ty, tz = target_pos.tolist()
        off = math.hypot(qx - tx, qy - ty)
        height = qz - tz
        # Tilt: the angle between the world's up seen from the target and from the figure.
        up_t, up, conj = self._up_target, self._up_now, self._conj_target
        mujoco.mju_negQuat(conj, target_quat)
        mujoco.mju_rotVecQuat(up_t, _UP, conj)
        mujoco.mju_rotVecQuat(up, up_t, qpos[3:])
        tilt = math.acos(max(-1.0, min(1.0, up.item(2))))
        return off, tilt, height

    def _is_down(self) -> bool:
        """The root lower than half the figure's standing root height over the ground below it."""
        gap = self._support_gap if self._support_gap is not None else 0.0
        lowest_foot = self._root_qpos[2] - self.h.floor_height
        return lowest_foot - gap < DOWN_HEIGHT * self._stand_height

    def _update_brace(self, k: int) -> None:
        """Arms out while a released figure tips or drops; back in once it is down or re-acquired."""
        if not self._brace_arms:
            return
        # A figure held, or already down, is not falling: its tilt and drop need not be measured.
        falling = self.release.released and self._root_qpos[2] > 0.25 * self.h.figure_height + self.h.floor_height
        if falling:
            _, tilt, height = self._root_offsets(k)
            falling = tilt > BRACE_TILT or height < -BRACE_DROP
        rate = BRACE_RATE * self.ref.dt
        self.brace = min(1.0, self.brace + rate) if falling else max(0.0, self.brace - rate)

    def _after_step(self, k: int) -> None:
        """Advance the reference model over the interval just simulated."""
        self._update_release(k)
        row = min(self.k + 1, self._last_row)
        self.support_force[row] = self._support_now
        self.contacts[row] = self._contacts_now
        self.static_depth[row] = self._static_depth_now
        if self._recover_from is not None:
            return
        if not self._model_zero:
            state = self._model_state
            state[:] = self._model_step @ state
            nj = self._nj
            if not self._joints_zero and np.abs(state[:nj]).max() < MODEL_SNAP:
                state[:nj] = 0.0
                self._joints_zero = True
            if self._joints_zero and not self._knocked and np.abs(state[nj:]).max() < MODEL_SNAP:
                state[nj:] = 0.0
                self._model_zero = True
        if self._knocked and self._yield >= 0.5:  # weaker, the root is seeded where the figure is (below)
            # Carry on from where the knock left the figure: the root's position offset stays, its
            # heading returns, and once the root holds again the offset drifts back onto the capture's
            # path no faster than RETURN_SPEED. The height settles onto whatever ground the figure
            # now stands on.
            nj = self._nj
            if self._support_gap is not None and self._support_gap < SUPPORT_GAP:
                # Lower (or raise) the carried height until the standing foot meets the ground.
                self._anchor[2] -= self._support_gap * self._settle_rate
            if self._yield >= 1.0:
                across = self._anchor[:2]
                step = (1.0 - self._return_decay) * across
                size = math.hypot(step[0], step[1])
                cap = RETURN_SPEED * self.ref.dt
                if size > cap:
                    step *= cap / size
                across -= step
            self.eps[nj], self.deps[nj] = self._anchor, 0.0
        # While a part is (nearly) limp the model waits with it, so getting back follows the settling time.
        if self._any_weak_list[k] or self._yield < 0.5:
            weak = self._weak[k] if self._joint_weak[k] else None
            self._seed_model(weak, k, root=bool(self._root_weak[k]) or self._yield < 0.5)
            if self._knocked:
                self._anchor = self.eps[self._nj].copy()

    def _rotate_targets(self, q: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
        """q (x) exp(rotvec) for every ball joint, flat, in one C call (mj_integratePos with unit time)."""
        if self._joint_slices is None:
            return quat.mul(q, quat.exp(rotvec)).ravel()
        self._int_qj[:] = q.reshape(-1)
        self._int_vj[:] = rotvec.reshape(-1)
        mujoco.mj_integratePos(self.model, self._int_qpos, self._int_qvel, 1.0)
        return self._int_qj.copy()

    def _rotate_from_now(self, rotvec: np.ndarray) -> np.ndarray:
        """The current pose (x) exp(rotvec) per ball joint, (nj, 4): where a saturated spring pulls to."""
        nj = self._nj
        q_now = self._joint_qpos().reshape(nj, 4)
        if self._joint_slices is None:
            return quat.mul(q_now, quat.exp(rotvec.reshape(nj, 3)))
        self._int_qj[:] = q_now.reshape(-1)
        self._int_vj[:] = rotvec
        mujoco.mj_integratePos(self.model, self._int_qpos, self._int_qvel, 1.0)
        return self._int_qj.reshape(nj, 4)

    def _bind_views(self) -> None:
        """Array views into MuJoCo's memory; ball joints laid out in bone order avoid fancy indexing."""
        m, d, h = self.model, self.data, self.h
        nj = len(h.joint_ids)
        jdofs = h.joint_dofs.ravel()
        jqpos = h.joint_qpos.ravel()
        self._d_qvel, self._d_bias = d.qvel, d.qfrc_bias
        self._qvel_err = np.zeros(m.nv)
        ids = h.body_ids
        bodies = consecutive(ids)
        if bodies is not None:
            xpos_v, xquat_v = d.xpos[bodies], d.xquat[bodies]
            self._body_xpos, self._body_xquat = (lambda: xpos_v), (lambda: xquat_v)
        else:
            self._body_xpos, self._body_xquat = (lambda: d.xpos[ids]), (lambda: d.xquat[ids])
        spans = consecutive(jqpos), consecutive(jdofs), consecutive(h.joint_ids)
        self._joint_slices = None
        if nj > 0 and None not in spans:
            q0, v0, j0 = (span.start for span in spans)
            self._joint_slices = (q0, q0 + 4 * nj), (v0, v0 + 3 * nj)
            # Scratch state for mj_integratePos: a valid qpos everywhere, zero velocity but our joints'.
            self._int_qpos, self._int_qvel = m.qpos0.copy(), np.zeros(m.nv)
            self._int_qj, self._int_vj = self._int_qpos[q0:q0 + 4 * nj], self._int_qvel[v0:v0 + 3 * nj]
            qv, vv = d.qpos[q0:q0 + 4 * nj], d.qvel[v0:v0 + 3 * nj]
            sv = m.qpos_spring[q0:q0 + 4 * nj]
            fv = d.qfrc_applied[v0:v0 + 3 * nj]
            stiff = m.jnt_stiffness[j0:j0 + nj]
            damp = m.dof_damping[v0:v0 + 3 * nj]
            mq_joint = self._mq[v0:v0 + 3 * nj]
            self._joint_qpos = lambda: qv
            self._joint_qvel = lambda: vv
            self._mq_joint = lambda: mq_joint
            qvel_err = self._qvel_err  # not self: no cycle through it
            err_v = qvel_err[v0:v0 + 3 * nj]
            spring = m.qpos_spring

            def aim_joints(q_m):
                # Set the spring targets, and difference every ball joint against them in one C call:
                # rotvec of q^-1 q_m, in the joint frame. Every other joint's spring entry is a valid pose
                # too, and each joint's difference is its own.
                sv[:] = q_m
                mujoco.mj_differentiatePos(m, qvel_err, 1.0, d.qpos, spring)
                return err_v
            self._aim_joints = aim_joints
            self._set_joint_spring = lambda q: sv.__setitem__(slice(None), q)
            self._set_joint_force = lambda f: fv.__setitem__(slice(None), f)
            self._ff = self._ff_applied = fv  # the joint force is formed where MuJoCo reads it

            def set_gains(kp, kv_dof):
                stiff[:] = kp
                damp[:] = kv_dof
            self._set_joint_gains = set_gains
        else:
            self._joint_qpos = lambda: d.qpos[jqpos]
            self._joint_qvel = lambda: d.qvel[jdofs]
            mq = self._mq
            self._mq_joint = lambda: mq[jdofs]
            self._set_joint_spring = lambda q: m.qpos_spring.__setitem__(jqpos, q)
            self._set_joint_force = lambda f: d.qfrc_applied.__setitem__(jdofs, f)

            def aim_joints(q_m):
                m.qpos_spring[jqpos] = q_m
                return _log_relative(d.qpos[h.joint_qpos], q_m.reshape(nj, 4)).ravel()
            self._aim_joints = aim_joints
            self._ff, self._ff_applied = np.zeros(3 * nj), None

            def set_gains(kp, kv_dof):
                m.jnt_stiffness[h.joint_ids] = kp
                m.dof_damping[jdofs] = kv_dof
            self._set_joint_gains = set_gains
        a0 = int(h.root_actuators[0])
        if not np.array_equal(h.root_actuators, a0 + np.arange(6)):
            raise AssertionError("root actuators must be consecutive")
        self._act_kp = m.actuator_gainprm[a0:a0 + 6, 0]
        self._act_bias_p = m.actuator_biasprm[a0:a0 + 6, 1]
        self._act_bias_v = m.actuator_biasprm[a0:a0 + 6, 2]
        self._root_ctrl = d.ctrl[a0:a0 + 6]
        rq, rd = int(h.root_qpos[0]), self._rd
        self._root_qpos, self._root_qvel = d.qpos[rq:rq + 7], d.qvel[rd:rd + 6]
        self._root_now = ((self._root_qpos[:3], self._root_qpos[3:]), (self._root_qvel[:3], self._root_qvel[3:]))
        self._root_force = d.qfrc_applied[rd:rd + 6]
        self._root_actuator = d.qfrc_actuator[rd:rd + 6]
        self._mq_root = self._mq[rd:rd + 6]
        self._mocap_pos, self._mocap_quat = d.mocap_pos[h.mocap_id], d.mocap_quat[h.mocap_id]
        self._geom_xpos = d.geom_xpos
        self._tau, self._tau_scratch = np.zeros(3 * nj), np.zeros(3 * nj)
        self._grip_column = m.geom_friction[:, 0]
        self._foot_geoms = np.asarray(h.foot_geoms, dtype=int)
        self._foot_list = self._foot_geoms.tolist()
        self._foot_bodies = {g: int(m.geom_bodyid[g]) for g in self._foot_list}
        self._foot_body_list = [self._foot_bodies[g] for g in self._foot_list]

    def advance(self, steps: int) -> bool:
        """Run up to ``steps`` control steps of this figure alone in its world; False once the range is done.

        Args:
            steps: the most control steps to take (fewer at the range's end).

        Returns:
            True while control steps of the range remain.

        Raises:
            SimulationDiverged: non-finite state or a runaway velocity.
        """
        step_world([self], steps)
        return self.k < self.ref.steps

    def _diverged(self, reason: str) -> None:
        raise SimulationDiverged(float(self.ref.frame_of_step(self.k)), reason, self.settings.gain_mode)

    def run(self, progress: ProgressCallback | None = None, chunk: int = 50) -> SimResult:
        """Step through the whole range, then let a released figure settle.

        Args:
            progress: called after each chunk with the fraction done (0..1); returning False cancels.
            chunk: control steps per ``advance`` between progress calls.

        Returns:
            The run's result (``result``).

        Raises:
            SimulationCancelled: ``progress`` returned False.
            SimulationDiverged: the physics blew up.
        """
        while self.advance(chunk):
            if progress is not None and not progress(self.k / self.ref.steps):
                raise SimulationCancelled("cancelled by the user; the scene was not changed")
        self.settle()
        return self.result()

    @property
    def held(self) -> bool:
        """Not re-acquired by the range's end: the physics' result stays, with no pull back onto the capture.

        Released (or released in the recover window), or, whatever the release mode, ending off the
        capture's path as a released figure would stay: down, tipped or pushed away.
        """
        if self.release.released or self._recover_blocked:
            return True
        if self.k < self.ref.steps:
            return False
        if self._held_at_end is None:
            off, tilt, height = self._root_offsets(self.ref.steps, against_capture=True)
            if self.settings.end_target == "NEXT_MOTION":
                off = 0.0  # handed off from wherever it ends on the ground
            self._held_at_end = bool(off > REACQUIRE_FACTOR * self.settings.release_distance
                                     or tilt > REACQUIRE_TILT or abs(height) > REACQUIRE_HEIGHT)
        return self._held_at_end

    def settle(self) -> int:
        """A released figure simulates on past the range, holding its last targets, until it rests.

        Returns:
            The control steps simulated past the range (0 for a figure back on the capture).
        """
        if self.k < self.ref.steps or self.settled_steps or not self.held:
            return 0
        return _settle([self], self._at_rest, self.settle_limit, None)

    def _at_rest(self) -> bool:
        q = self._d_qvel
        rd = self._rd
        return bool(np.abs(q[rd:rd + 3]).max() < SETTLE_SPEED and np.abs(self._joint_qvel()).max() < 10 * SETTLE_SPEED)

    def result(self) -> SimResult:
        """The recording so far.

        Returns:
            Rows 0..k (the settling past the range included), as views of the run's arrays, with the
            release events at their scene frames.
        """
        n = self.k + 1
        return SimResult(dt=self.ref.dt, fps=self.ref.fps, frame_start=self.ref.frame_start,
                         qpos=self.qpos[:n], qvel=self.qvel[:n],
                         body_pos=self.body_pos[:n], body_quat=self.body_quat[:n],
                         wall_time=self.wall_time, mj_steps=self.mj_steps, range_steps=self.ref.steps,
                         held=self.held, root_wrench=self.root_wrench[:n], root_hold=self.root_hold[:n],
                         support_force=self.support_force[:n], contacts=self.contacts[:n],
                         static_depth=self.static_depth[:n],
                         releases=tuple((float(self.ref.frame_of_step(k)), what, why)
                                        for k, what, why in self.release.events),
                         qpos_adr=self._q_span.start, dof_adr=self._v_span.start)


def own_span(h: Humanoid) -> tuple[slice, slice]:
    """The world qpos and dof addresses of one figure (its free joint and ball joints), as two slices.

    A figure's joints are one subtree of the world, so its addresses run on without a gap; the slices
    span from the first to the last whatever the order.

    Args:
        h: the figure.

    Returns:
        (qpos slice, dof slice) into the world's qpos and qvel.
    """
    q = np.concatenate([h.root_qpos, h.joint_qpos.ravel()])
    v = np.concatenate([h.root_dofs, h.joint_dofs.ravel()])
    return slice(int(q.min()), int(q.max()) + 1), slice(int(v.min()), int(v.max()) + 1)


class StepObserver:
    """What a caller watches or adds around every control step of ``step_world`` (contacts, extra forces)."""

    def before_step(self, k: int) -> None:
        """Called before control step ``k`` sets its targets.

        Args:
            k: the control step about to be taken.
        """

    def after_step(self, k: int) -> None:
        """Called once a control step is taken and recorded.

        Args:
            k: the step index now reached (the step taken was ``k - 1``).
        """


def step_world(characters: list[Simulation], steps: int, movers=None, observer: StepObserver | None = None,
               prop_dofs: np.ndarray | slice | None = None) -> None:
    """The one stepping loop: every figure (and kinematic mover) of one world, up to ``steps`` control steps.

    A lone figure is a world of one. The figures' recorded velocities are checked once at the end (a
    blow-up only costs the rest of the call, and the frame reported is the same); props, which record no
    velocities, are checked every step.

    Args:
        characters: the world's figures, sharing one model and data, all at the same step.
        steps: the most control steps to take (fewer at the range's end).
        movers: the world's ``world.Movers``, or None without props.
        observer: called around every step, or None.
        prop_dofs: the dofs of props that may run away (not the figures', not kinematic): indices or a slice,
            or None.

    Raises:
        SimulationDiverged: non-finite state or a runaway velocity (reported by the first figure).
    """
    first = characters[0]
    m, d = first.model, first.data
    start = time.perf_counter()
    k0 = first.k
    end = min(k0 + steps, first.ref.steps)
    sub = first.h.substeps
    clock0, step_time = first._expected_time(0), sub * m.opt.timestep
    drive = movers is not None and bool(movers.paths)
    record_movers = movers is not None and movers.names
    qvel = d.qvel
    k = k0
    while k < end:
        if observer is not None:
            observer.before_step(k)
        for c in characters:
            c._set_targets(k)
        if drive:
            movers.drive(d, k)
        mujoco.mj_step(m, d, sub)
        k1 = k + 1
        for c in characters:
            c.mj_steps += sub
            c._after_step(k)
            c.k = k1
        if d.time < clock0 + k1 * step_time:
            # MuJoCo resets the state (and its clock) when it meets NaN or infinity.
            _check_speeds(characters, k0, k1)
            first._diverged("MuJoCo found non-finite state and reset it")
        if prop_dofs is not None and not np.abs(qvel[prop_dofs]).max() <= MAX_SPEED:  # NaN fails the test too
            first._diverged("runaway velocity")
        for c in characters:
            c._record(k1)
        if record_movers:
            movers.record(d, k1)
        if observer is not None:
            observer.after_step(k1)
        k = k1
    _check_speeds(characters, k0, k + 1)
    elapsed = time.perf_counter() - start
    for c in characters:
        c.wall_time += elapsed


def _check_speeds(characters: list[Simulation], first: int, stop: int) -> None:
    """Raise at the earliest recorded step after ``first`` (up to ``stop``) where a figure's velocity ran away."""
    bad = []
    for c in characters:
        fine = (np.abs(c.qvel[first + 1:stop]) <= MAX_SPEED).all(axis=1)  # NaN fails the test too
        if not fine.all():
            bad.append(first + 1 + int(np.argmin(fine)))
    if bad:
        characters[0].k = min(bad)
        characters[0]._diverged("runaway velocity")


def _run_starts(rows: np.ndarray) -> np.ndarray:
    """(K,) int: for each row, the index of the first row of the run of equal rows it belongs to."""
    if not len(rows):
        return np.zeros(0, dtype=int)
    starts = np.ones(len(rows), dtype=bool)
    starts[1:] = (rows[1:] != rows[:-1]).any(axis=1)
    return np.maximum.accumulate(np.where(starts, np.arange(len(rows)), 0))


def _descends_from(parents: np.ndarray) -> np.ndarray:
    """(nbody, nbody) bool: ``[b, a]`` when body ``a`` is ``b`` or one of its ancestors (the world excluded).

    Walked up all bodies at once, one level per pass.
    """
    n = len(parents)
    out = np.zeros((n, n), dtype=bool)
    rows = np.arange(n)
    at = rows.copy()
    while (at > 0).any():
        inside = at > 0
        out[rows[inside], at[inside]] = True
        at = np.where(inside, parents[at], 0)
    return out


def _settle(characters: list, at_rest, limit: int, movers) -> int:
    """Step past the range until ``at_rest`` holds for SETTLE_HOLD, at most ``limit`` control steps."""
    first = characters[0]
    quiet_needed = int(round(SETTLE_HOLD / first.ref.dt))
    quiet = steps = 0
    start = time.perf_counter()
    d = first.data
    while steps < limit and quiet < quiet_needed:
        for c in characters:
            c._set_targets(c.ref.steps)
        if movers is not None and movers.paths:
            movers.drive(d, first.ref.steps + steps)  # kinematic movers go on along their animation
        mujoco.mj_step(first.model, d, first.h.substeps)
        steps += 1
        for c in characters:
            c.mj_steps += first.h.substeps
            c._after_step(c.ref.steps)
            c.k += 1
            c.settled_steps += 1
        if not np.abs(d.qvel).max() <= MAX_SPEED:
            for c in characters:  # a blow-up past the range: keep what settled before it
                c.k -= 1
                c.settled_steps -= 1
            steps -= 1
            break
        for c in characters:
            c._record(c.k)
        if movers is not None:
            movers.record(d, first.k)
        quiet = quiet + 1 if at_rest() else 0
    elapsed = time.perf_counter() - start
    for c in characters:
        c.wall_time += elapsed
    return steps


def _slerp4(a: list, b: list, t: float) -> list:
    """``quat.slerp`` of two unit quaternions as Python floats (shortest path, renormalised)."""
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    sign = -1.0 if dot < 0.0 else 1.0
    half = math.acos(min(max(dot * sign, 0.0), 1.0))
    sin = math.sin(half)
    if sin < 1e-9:
        wa, wb = 1.0 - t, t * sign
    else:
        wa, wb = math.sin((1.0 - t) * half) / sin, math.sin(t * half) / sin * sign
    q = [wa * a[i] + wb * b[i] for i in range(4)]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [c / n for c in q]


def _angle4(a: list, b: list) -> float:
    """``quat.angle_between`` of two unit quaternions as Python floats."""
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
    nb = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3])
    dot = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]) / (na * nb)
    return 2.0 * math.acos(min(max(dot, -1.0), 1.0))


def _between(a: list, b: list) -> list:
    """The shortest rotation (w, x, y, z) taking direction ``a`` onto direction ``b``, 3-vectors as Python floats;
    for opposite directions, a half turn about an axis normal to ``a``."""
    la, lb = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]), math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    ax, ay, az = a[0] / la, a[1] / la, a[2] / la
    bx, by, bz = b[0] / lb, b[1] / lb, b[2] / lb
    w = 1.0 + ax * bx + ay * by + az * bz
    if w < 1e-9:  # opposite: a half turn about an axis normal to a
        x, y, z = 0.0, az, -ay  # a x (1, 0, 0)
        if math.sqrt(y * y + z * z) < 1e-6:
            x, y, z = -az, 0.0, ax  # a x (0, 1, 0)
        n = math.sqrt(x * x + y * y + z * z)
        return [0.0, x / n, y / n, z / n]
    x, y, z = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return [w / n, x / n, y / n, z / n]


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _blend_out(tau: float, T: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """Cubic Hermite from (e0, de0) at tau=0 to (0, 0) at tau=1, over T seconds.

    Returns the weights of e0 and de0 for the value, its time derivative and
    its second derivative.
    """
    h00 = 2 * tau**3 - 3 * tau**2 + 1
    h10 = tau**3 - 2 * tau**2 + tau
    d00, d10 = (6 * tau**2 - 6 * tau) / T, (3 * tau**2 - 4 * tau + 1) / T
    a00, a10 = (12 * tau - 6) / T**2, (6 * tau - 4) / T**2
    return (h00, h10 * T), (d00, d10 * T), (a00, a10 * T)


def _log_relative(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotation vectors of q^-1 p for (n, 4) arrays, shortest arc (MuJoCo's mju_subQuat(p, q))."""
    r = ((q * _CONJ)[:, :, None] * p[:, None, :]).reshape(len(q), 16) @ quat._PRODUCT_FLAT
    v = r[:, 1:]
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    # angle / s -> 2 as s -> 0; the sign of w picks the short way round.
    scale = np.divide(2.0 * np.arctan2(s, np.abs(r[:, 0])), s, out=np.full(len(s), 2.0), where=s > 1e-12)
    return v * np.copysign(scale, r[:, 0])[:, None]


_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


@dataclass
class IntervalTargets:
    """The capture at the middle of each control interval, with its mean acceleration.

    A target held over an interval acts like its average, so holding the
    interval's midpoint leaves no half-step lead or lag.
    """

    joint_quats: np.ndarray      # (K, n-1, 4)
    joint_angvel: np.ndarray     # (K, n-1, 3)
    root_pos: np.ndarray         # (K, 3)
    root_quat: np.ndarray        # (K, 4)
    root_vel_local: np.ndarray   # (K, 6) linear and angular, in the target's frame
    root_vel_world: np.ndarray   # (K, 3) linear, world
    qacc: np.ndarray             # (K, nv) rows of world width; in a scene, a _WorldRows of the figure's own dofs
    # The same joint targets flat, (K, 4 (n-1)) and (K, 3 (n-1)): views, so edits to the above show.
    joint_quats_flat: np.ndarray = field(init=False, repr=False)
    joint_angvel_flat: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.joint_quats = np.ascontiguousarray(self.joint_quats)
        self.joint_angvel = np.ascontiguousarray(self.joint_angvel)
        self.joint_quats_flat = self.joint_quats.reshape(len(self.joint_quats), -1)
        self.joint_angvel_flat = self.joint_angvel.reshape(len(self.joint_angvel), -1)

    @classmethod
    def from_reference(cls, ref: Reference, h: Humanoid) -> IntervalTargets:
        """Midpoints of each control interval of a reference, plus one row past the range.

        Args:
            ref: the targets at control steps 0..K (joint rotations from ``h.joint_zero``).
            h: the figure, for its qpos and dof layout.

        Returns:
            Targets with K + 1 rows (the last holds the final pose still, for settling after the range).
        """
        K = max(ref.steps, 1)
        lo, hi = np.arange(K), np.minimum(np.arange(K) + 1, ref.steps)
        _, span = own_span(h)  # the capture's accelerations are the figure's own dofs: the rest stay zero
        a = span.start
        qvel = np.zeros((ref.steps + 1, span.stop - a))
        qvel[:, h.root_dofs[:3] - a] = ref.root_linvel
        qvel[:, h.root_dofs[3:] - a] = ref.root_angvel
        qvel[:, h.joint_dofs.ravel() - a] = ref.joint_angvel.reshape(ref.steps + 1, -1)
        qacc = np.concatenate([(qvel[hi] - qvel[lo]) / ref.dt, np.zeros((1, span.stop - a))])
        root_quat = quat.slerp(ref.root_quat[lo], ref.root_quat[hi], 0.5)
        linvel = 0.5 * (ref.root_linvel[lo] + ref.root_linvel[hi])
        # One more row, past the range: the last pose held still, for settling after it.
        last = ref.steps
        zeros = np.zeros
        return cls(
            joint_quats=np.concatenate([quat.slerp(ref.joint_quats[lo], ref.joint_quats[hi], 0.5),
                                        ref.joint_quats[last][None]]),
            joint_angvel=np.concatenate([0.5 * (ref.joint_angvel[lo] + ref.joint_angvel[hi]),
                                         zeros((1,) + ref.joint_angvel.shape[1:])]),
            root_pos=np.concatenate([0.5 * (ref.root_pos[lo] + ref.root_pos[hi]), ref.root_pos[last][None]]),
            root_quat=np.concatenate([root_quat, ref.root_quat[last][None]]),
            root_vel_local=np.concatenate([np.concatenate([quat.rotate(quat.conj(root_quat), linvel),
                                                           0.5 * (ref.root_angvel[lo] + ref.root_angvel[hi])],
                                                          axis=1), zeros((1, 6))]),
            root_vel_world=np.concatenate([linvel, zeros((1, 3))]),
            qacc=qacc if qacc.shape[1] == h.model.nv else _WorldRows(qacc, a, h.model.nv),
        )


class _WorldRows:
    """Rows of world width (``rows[k]``, nv) of which only one figure's dofs are not zero, stored as those.

    Row ``k`` is written into one buffer and handed out: read it before asking for the next. In a scene of
    N figures this keeps N per-step tables of one figure's width instead of N of the whole world's.
    """

    def __init__(self, own: np.ndarray, adr: int, width: int) -> None:
        self.own = own
        self._row = np.zeros(width)
        self._own_row = self._row[adr:adr + own.shape[1]]

    def __len__(self) -> int:
        return len(self.own)

    def __getitem__(self, k: int) -> np.ndarray:
        self._own_row[:] = self.own[k]
        return self._row


class SceneSimulation:
    """Every figure and prop of one MuJoCo world, stepped together: one figure alone is a world of one."""

    def __init__(self, characters: list[Simulation], world, movers) -> None:
        if len({c.ref.steps for c in characters}) != 1:
            raise InvalidSetting("every character of a scene simulates the same frame range")
        self.characters = characters
        self.world = world
        self.movers = movers
        first = characters[0]
        self.model, self.data, self.ref = first.model, first.data, first.ref
        self.k = 0
        self.wall_time = 0.0
        # Kinematic movers go where their animation puts them (a jump is theirs to make), and the figures'
        # recorded velocities are checked by the loop: only the other props' dofs are watched every step.
        props = np.ones(self.model.nv, dtype=bool)
        for name in movers.paths:
            props[world.dof_adr[name]:world.dof_adr[name] + 6] = False
        for c in characters:
            props[c._v_span] = False
        dofs = np.flatnonzero(props)
        self._prop_dofs = None if not len(dofs) else consecutive(dofs) or dofs
        self.movers.drive(self.data, 0)
        mujoco.mj_forward(self.model, self.data)
        self.movers.record(self.data, 0)

    def advance(self, steps: int, observer: StepObserver | None = None) -> bool:
        """Run every figure and mover up to ``steps`` control steps; False once the range is done.

        Args:
            steps: the most control steps to take (fewer at the range's end).
            observer: called around every step (the Blender side's contact record), or None.

        Returns:
            True while control steps of the range remain.

        Raises:
            SimulationDiverged: non-finite state or a runaway velocity (reported by the first figure).
        """
        start = time.perf_counter()
        step_world(self.characters, steps, self.movers, observer, self._prop_dofs)
        self.k = self.characters[0].k
        self.wall_time += time.perf_counter() - start
        return self.k < self.ref.steps

    def run(self, progress: ProgressCallback | None = None, chunk: int = 50) -> list[SimResult]:
        """Step the scene through the whole range, then let it settle.

        Args:
            progress: called after each chunk with the fraction done (0..1); returning False cancels.
            chunk: control steps per ``advance`` between progress calls.

        Returns:
            One result per figure, in order.

        Raises:
            SimulationCancelled: ``progress`` returned False.
            SimulationDiverged: the physics blew up.
        """
        while self.advance(chunk):
            if progress is not None and not progress(self.k / self.ref.steps):
                raise SimulationCancelled("cancelled by the user; the scene was not changed")
        self.settle()
        return [c.result() for c in self.characters]

    def settle(self) -> int:
        """Figures that were not re-acquired, and props still moving, simulate on past the range to rest.

        Returns:
            The control steps simulated past the range.
        """
        first = self.characters[0]
        if self.k < self.ref.steps or first.settled_steps:
            return 0
        if not (any(c.held for c in self.characters) or self.movers.moving(self.data, SETTLE_SPEED)):
            return 0
        d = self.data

        def at_rest() -> bool:
            return (not self.movers.moving(d, SETTLE_SPEED)
                    and all(c._at_rest() for c in self.characters if c.held))
        steps = _settle(self.characters, at_rest, first.settle_limit, self.movers)
        self.k += steps
        return steps

    def mover_poses(self) -> dict[str, np.ndarray]:
        """(K+1, 7) world pose per dynamic or kinematic collider, at control steps.

        Returns:
            Collider name -> (k+1, 7) rows [x y z qw qx qy qz], world, m, for the steps taken so far
            (the settling past the range included).
        """
        return {n: p[: self.k + 1] for n, p in self.movers.poses.items()}
