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
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from . import quat
from .errors import SimulationCancelled, SimulationDiverged
from .humanoid import Humanoid
from .reference import Reference
from .settings import SimSettings

MAX_SPEED = 200.0   # rad/s or m/s in any dof: nothing human moves this fast
ProgressCallback = Callable[[float], bool]  # fraction done -> keep going?


@dataclass
class SimResult:
    dt: float
    fps: float
    frame_start: float
    qpos: np.ndarray          # (K+1, nq)
    qvel: np.ndarray          # (K+1, nv)
    body_pos: np.ndarray      # (K+1, n, 3) bone heads, world
    body_quat: np.ndarray     # (K+1, n, 4) bone frames, world
    wall_time: float
    mj_steps: int

    def sample(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone heads and rotation matrices at scene frames, interpolated."""
        u = (np.asarray(frames, dtype=float) - self.frame_start) / self.fps / self.dt
        k0 = np.clip(np.floor(u).astype(int), 0, len(self.qpos) - 2)
        a = np.clip(u - k0, 0.0, 1.0)
        pos = self.body_pos[k0] * (1 - a)[:, None, None] + self.body_pos[k0 + 1] * a[:, None, None]
        rot = quat.slerp(self.body_quat[k0], self.body_quat[k0 + 1], a[:, None])
        return pos, quat.to_matrix(rot)


class Gains:
    """Per-dof kp/kv from the settings and each segment's effective inertia."""

    def __init__(self, humanoid: Humanoid, settings: SimSettings) -> None:
        m = humanoid.model
        # dof_M0: the composite inertia each dof moves, plus its armature.
        inertia = m.dof_M0[humanoid.joint_dofs].mean(axis=1) + m.dof_armature[humanoid.joint_dofs[:, 0]]
        w = 2 * np.pi * settings.joint_stiffness
        s = settings.joint_strength
        self.kp = s * inertia * w * w
        self.kv = s * 2.0 * settings.joint_damping * inertia * w
        # Limp is limp, but a hint of viscosity keeps a ragdoll from rattling.
        self.kv = np.maximum(self.kv, 0.5 * inertia)
        total = humanoid.total_mass
        rot_inertia = float(m.dof_M0[humanoid.root_dofs[3:]].mean())
        wr = 2 * np.pi * settings.root_stiffness
        sr = s if settings.use_root_actuator else 0.0
        self.root_kp = sr * np.array([total] * 3 + [rot_inertia] * 3) * wr * wr
        self.root_kv = sr * 2.0 * settings.root_damping * np.array([total] * 3 + [rot_inertia] * 3) * wr
        self.torque_limit = humanoid.torque_limits
        self.feedforward = s if settings.feedforward else 0.0
        self.kp2, self.kv2 = self.kp[:, None], self.kv[:, None]
        self.torque_limit2 = self.torque_limit ** 2
        self.root_feedforward = sr


class Simulation:
    """Steps the humanoid through the reference; ``run`` or ``advance`` + ``result``."""

    def __init__(self, humanoid: Humanoid, reference: Reference, settings: SimSettings) -> None:
        self.h = humanoid
        self.ref = reference
        self.settings = settings
        self.model = humanoid.model
        self.data = mujoco.MjData(self.model)
        self.gains = Gains(humanoid, settings)
        self.k = 0
        self.mj_steps = 0
        self.wall_time = 0.0
        K = reference.steps
        n = len(humanoid.skeleton)
        self.qpos = np.zeros((K + 1, self.model.nq))
        self.qvel = np.zeros((K + 1, self.model.nv))
        self.body_pos = np.zeros((K + 1, n, 3))
        self.body_quat = np.zeros((K + 1, n, 4))
        self._mq = np.zeros(self.model.nv)
        self.targets = IntervalTargets.from_reference(reference, humanoid)
        self._bind_views()
        self._apply_gains()
        self._set_state(0)
        self._time0 = self.data.time
        self._record(0)

    # -- setup -------------------------------------------------------------
    def _apply_gains(self) -> None:
        m, h, g = self.model, self.h, self.gains
        m.jnt_stiffness[h.joint_ids] = g.kp
        m.dof_damping[h.joint_dofs] = g.kv[:, None]
        m.actuator_gainprm[h.root_actuators, 0] = g.root_kp
        m.actuator_biasprm[h.root_actuators, 1] = -g.root_kp
        m.actuator_biasprm[h.root_actuators, 2] = -g.root_kv
        # Root velocity lead: ctrl = (kv/kp) * v_d turns kp*(ctrl - x) - kv*xdot into kp*(-x) + kv*(v_d - xdot).
        with np.errstate(divide="ignore", invalid="ignore"):
            self._lead = np.where(g.root_kp > 0, g.root_kv / np.where(g.root_kp > 0, g.root_kp, 1.0), 0.0)

    def _set_state(self, k: int) -> None:
        d, r, h = self.data, self.ref, self.h
        d.qpos[h.root_qpos] = np.concatenate([r.root_pos[k], r.root_quat[k]])
        d.qpos[h.joint_qpos] = r.joint_quats[k]
        d.qvel[h.root_dofs] = np.concatenate([r.root_linvel[k], r.root_angvel[k]])
        d.qvel[h.joint_dofs] = r.joint_angvel[k]
        self._set_targets(k)
        mujoco.mj_forward(self.model, d)

    def _record(self, k: int) -> None:
        d = self.data
        self.qpos[k] = d.qpos
        self.qvel[k] = d.qvel
        self.body_pos[k] = d.xpos[self._bodies]
        self.body_quat[k] = d.xquat[self._bodies]

    def _expected_time(self, k: int) -> float:
        return self._time0 + (k * self.h.substeps - 0.5) * self.model.opt.timestep

    # -- control -----------------------------------------------------------
    def _set_targets(self, k: int) -> None:
        """Drive toward interval k's targets (step k to k+1), held over its substeps."""
        m, d, h, t, g = self.model, self.data, self.h, self.targets, self.gains
        q_now, w_now = self._joint_qpos(), self._joint_qvel()
        q_des = t.joint_quats[k]
        err = _log_relative(q_now, q_des)
        drive = g.kv2 * (t.joint_angvel[k] - w_now)
        if g.feedforward:
            # Inverse dynamics of the capture: M(q) qacc_d + gravity and Coriolis,
            # with M and the bias as MuJoCo computed them last step.
            mujoco.mj_mulM(m, d, self._mq, t.qacc[k])
            self._mq += d.qfrc_bias
            drive += g.feedforward * self._mq[self.h.joint_dofs]
        # Scale the whole joint torque (spring, drive and the implicit damping) into the muscle's limit.
        tau = g.kp2 * err + drive
        total2 = np.einsum("ij,ij->i", tau, tau)
        over = total2 > g.torque_limit2
        if over.any():
            c = np.ones(len(total2))
            c[over] = g.torque_limit[over] / np.sqrt(total2[over])
            target = q_des.copy()
            target[over] = quat.mul(q_now[over], quat.exp(err[over] * c[over, None]))
            drive *= c[:, None]
        else:
            target = q_des
        self._set_joint_spring(target)
        self._set_joint_force(drive + g.kv2 * w_now)
        d.mocap_pos[h.mocap_id] = t.root_pos[k]
        d.mocap_quat[h.mocap_id] = t.root_quat[k]
        d.ctrl[h.root_actuators] = self._lead * t.root_vel_local[k]
        if g.feedforward and g.root_feedforward:
            # The root row of the same inverse dynamics: weight and momentum change of the whole figure.
            d.qfrc_applied[h.root_dofs] = g.root_feedforward * self._mq[h.root_dofs]

    def _bind_views(self) -> None:
        """Array views into MuJoCo's memory; ball joints laid out in bone order avoid fancy indexing."""
        m, d, h = self.model, self.data, self.h
        nj = len(h.joint_ids)
        self._jdofs = h.joint_dofs.ravel()
        ids = h.body_ids
        self._bodies = slice(int(ids[0]), int(ids[0]) + len(ids)) if np.array_equal(ids, ids[0] + np.arange(len(ids))) else ids
        contiguous = (np.array_equal(h.joint_qpos.ravel(), h.joint_qpos[0, 0] + np.arange(4 * nj))
                      and np.array_equal(self._jdofs, self._jdofs[0] + np.arange(3 * nj))) if nj else False
        if contiguous:
            q0, v0 = int(h.joint_qpos[0, 0]), int(self._jdofs[0])
            qv = d.qpos[q0:q0 + 4 * nj].reshape(nj, 4)
            vv = d.qvel[v0:v0 + 3 * nj].reshape(nj, 3)
            sv = m.qpos_spring[q0:q0 + 4 * nj].reshape(nj, 4)
            fv = d.qfrc_applied[v0:v0 + 3 * nj].reshape(nj, 3)
            self._joint_qpos = lambda: qv
            self._joint_qvel = lambda: vv
            self._set_joint_spring = lambda q: sv.__setitem__(slice(None), q)
            self._set_joint_force = lambda f: fv.__setitem__(slice(None), f)
        else:
            self._joint_qpos = lambda: d.qpos[h.joint_qpos]
            self._joint_qvel = lambda: d.qvel[h.joint_dofs]
            self._set_joint_spring = lambda q: m.qpos_spring.__setitem__(h.joint_qpos, q)
            self._set_joint_force = lambda f: d.qfrc_applied.__setitem__(h.joint_dofs, f)

    def advance(self, steps: int) -> bool:
        """Run up to ``steps`` control steps; False once the range is done."""
        m, d = self.model, self.data
        start = time.perf_counter()
        end = min(self.k + steps, self.ref.steps)
        sub = self.h.substeps
        while self.k < end:
            self._set_targets(self.k)
            mujoco.mj_step(m, d, sub)
            self.mj_steps += sub
            self.k += 1
            if d.time < self._expected_time(self.k):
                # MuJoCo resets the state (and its clock) when it meets NaN or infinity.
                self._diverged("MuJoCo found non-finite state and reset it")
            if not np.abs(d.qvel).max() <= MAX_SPEED:  # also catches NaN
                self._diverged("runaway velocity")
            self._record(self.k)
        self.wall_time += time.perf_counter() - start
        return self.k < self.ref.steps

    def _diverged(self, reason: str) -> None:
        raise SimulationDiverged(float(self.ref.frame_of_step(self.k)), reason)

    def run(self, progress: ProgressCallback | None = None, chunk: int = 50) -> SimResult:
        while self.advance(chunk):
            if progress is not None and not progress(self.k / self.ref.steps):
                raise SimulationCancelled("cancelled by the user; the scene was not changed")
        return self.result()

    def result(self) -> SimResult:
        return SimResult(dt=self.ref.dt, fps=self.ref.fps, frame_start=self.ref.frame_start,
                         qpos=self.qpos[: self.k + 1], qvel=self.qvel[: self.k + 1], body_pos=self.body_pos[: self.k + 1],
                         body_quat=self.body_quat[: self.k + 1], wall_time=self.wall_time, mj_steps=self.mj_steps)


def _log_relative(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotation vectors of q^-1 p for (n, 4) arrays, shortest arc (MuJoCo's mju_subQuat(p, q))."""
    r = np.einsum("ijk,nj,nk->ni", quat._PRODUCT, q * _CONJ, p)
    w, v = r[:, 0], r[:, 1:]
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    scale = 2.0 * np.arctan2(s, np.abs(w)) / np.maximum(s, 1e-12)
    scale[s <= 1e-12] = 2.0
    scale[w < 0.0] *= -1.0
    return v * scale[:, None]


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
    qacc: np.ndarray             # (K, nv)

    @classmethod
    def from_reference(cls, ref: Reference, h: Humanoid) -> "IntervalTargets":
        K = max(ref.steps, 1)
        lo, hi = np.arange(K), np.minimum(np.arange(K) + 1, ref.steps)
        qvel = np.zeros((ref.steps + 1, h.model.nv))
        qvel[:, h.root_dofs[:3]] = ref.root_linvel
        qvel[:, h.root_dofs[3:]] = ref.root_angvel
        qvel[:, h.joint_dofs.ravel()] = ref.joint_angvel.reshape(ref.steps + 1, -1)
        root_quat = quat.slerp(ref.root_quat[lo], ref.root_quat[hi], 0.5)
        linvel = 0.5 * (ref.root_linvel[lo] + ref.root_linvel[hi])
        return cls(
            joint_quats=quat.slerp(ref.joint_quats[lo], ref.joint_quats[hi], 0.5),
            joint_angvel=0.5 * (ref.joint_angvel[lo] + ref.joint_angvel[hi]),
            root_pos=0.5 * (ref.root_pos[lo] + ref.root_pos[hi]),
            root_quat=root_quat,
            root_vel_local=np.concatenate([quat.rotate(quat.conj(root_quat), linvel),
                                           0.5 * (ref.root_angvel[lo] + ref.root_angvel[hi])], axis=1),
            qacc=(qvel[hi] - qvel[lo]) / ref.dt,
        )
