"""The stunt scene: which armatures and colliders simulate together, the contact record of a run, and the
Dynamic props' bake.

A Simulate Range (``job.SimulationJob``) is a scene when the scene has collider objects
(``Object.stunt_double_collider.role`` other than None) or other armatures with ``stunt_double.enabled``.
Its ``ContactLog`` watches the MuJoCo contacts of every control step:

- ``penetration``: the deepest contact between any figure and a Static
  collider (m, positive = overlap), so tests and the summary can show that
  nothing passes through a wall;
- impact scale on contacts: the core scales a figure's impulse *events* by
  its ``impact_scale``; contacts from other figures and from moving props are
  scaled here, by applying ``(impact_scale - 1)`` times the contact force the
  figure received during a step to the same body over the next step (one
  control step, 10 ms, later). Scale 1 is plain physics and costs nothing.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np

from ..sim import SimSettings, quat
from ..sim.errors import InvalidSetting
from ..sim.simulation import StepObserver
from . import action_io, bake, bake_record, tracks
from .blendmath.rotations import EULER_ORDERS, euler_compatible, matrix_to_euler, quat_compatible, quat_to_axis_angle

PROP_GROUP = "Object Transforms"
START_OVERLAP = 0.02  # m: a figure this deep inside a collider at the first frame is a set-up mistake
FLOOR_SNAP = 0.05  # m: a capture floor this close to z = 0 is Blender's ground; the colliders move with it
# ContactLog's per-pair bits: a figure against a Static collider, two different figures, a figure against a
# collider no figure had touched before.
_STATIC_HIT, _FIGURES, _UNTOUCHED = 1, 2, 4


def scene_armatures(scene, active) -> list:
    """The active armature first, then every other armature of the scene with Stunt Double enabled."""
    others = sorted((o for o in scene.objects if o.type == 'ARMATURE' and o is not active
                     and getattr(o.stunt_double, "enabled", False)), key=lambda o: o.name)
    return [active, *others]


@dataclass
class PropBake:
    obj_name: str
    frames: np.ndarray
    channels: list


class ContactLog(StepObserver):
    """Per control step: figure-static overlap, who touched what first, and the impact scale on contacts.

    Args:
        world: the scene's simulation (``sim.simulation.SceneSimulation``) at step 0.
        fits: the colliders as simulated (``scene_colliders.Fit``).
        settings: each figure's settings, in the world's order.
    """

    def __init__(self, world, fits: list, settings: list[SimSettings]) -> None:
        self.world = world
        m = world.model
        K = world.ref.steps
        self.owner = np.full(m.ngeom, -1, dtype=int)          # geom -> character index
        for i, c in enumerate(world.characters):
            self.owner[c.h.own_geoms] = i
        self.static_geom = np.zeros(m.ngeom, dtype=bool)
        self.mover_geom = np.zeros(m.ngeom, dtype=bool)
        self.collider_of = {}                                  # geom -> collider name
        geom_ids = world.world.geom_ids
        for f in fits:
            g = geom_ids.get(f.name, -1)
            if g >= 0:
                (self.static_geom if f.role == 'STATIC' else self.mover_geom)[g] = True
                self.collider_of[g] = f.name
        self.penetration = np.zeros(K + 1)                     # m, deepest figure-static overlap per step
        self.static_contacts = np.zeros(K + 1, dtype=int)
        self.figure_contacts = np.zeros(K + 1, dtype=int)      # contacts between two figures
        self.scales = np.array([s.impact_scale for s in settings])
        self._scaled = bool(np.any(self.scales != 1.0))
        self._extra: list[tuple[int, np.ndarray]] = []
        self._applied: list[tuple[int, np.ndarray]] = []
        self._force6 = np.zeros(6)
        self.first_contact: dict[str, int] = {}               # collider name -> first step a figure touched it
        self.first_figure_contact: int | None = None
        self._untouched = np.zeros(m.ngeom, dtype=bool)        # collider geoms no figure has touched yet
        self._untouched[list(self.collider_of)] = True
        # What a contact between two geoms means to the record, as bits per (geom1, geom2): read with one
        # lookup per step instead of a dozen numpy passes over the contacts.
        figure = self.owner >= 0
        one_side = figure[:, None] & ~figure[None, :]
        code = np.zeros((m.ngeom, m.ngeom), dtype=np.int8)
        hit = one_side & self.static_geom[None, :]
        code[hit | hit.T] |= _STATIC_HIT
        code[figure[:, None] & figure[None, :] & (self.owner[:, None] != self.owner[None, :])] |= _FIGURES
        touch = one_side & self._untouched[None, :]
        code[touch | touch.T] |= _UNTOUCHED
        self._code = code
        self._code_flat = code.reshape(-1)                     # a view: clearing _UNTOUCHED in _code shows here
        self._stride = np.array([m.ngeom, 1], dtype=np.int32)

    def before_step(self, k: int) -> None:
        """Apply last step's scaled contact forces over this one."""
        self._applied, self._extra = self._extra, []
        if self._applied:
            self._apply(self._applied, 1.0)

    def after_step(self, k: int) -> None:
        """Take the scaled forces off again, then read step ``k``'s contacts."""
        if self._applied:
            self._apply(self._applied, -1.0)
            self._applied = []
        self._read(k)

    def _apply(self, wrenches: list, sign: float) -> None:
        d = self.world.data
        for body, wrench in wrenches:
            d.xfrc_applied[body] += sign * wrench

    def _read(self, k: int) -> None:
        d = self.world.data
        n = d.ncon
        if not n:
            return
        geoms = d.contact.geom[:n]
        codes = self._code_flat[geoms @ self._stride]
        seen = int(np.bitwise_or.reduce(codes))
        # Each part only where this step has what it watches: Static colliders, untouched ones, other figures.
        if seen & _STATIC_HIT:
            hit = (codes & _STATIC_HIT).astype(bool)
            self.static_contacts[k] = int(hit.sum())
            self.penetration[k] = max(0.0, -float(d.contact.dist[:n][hit].min()))
        if seen & _UNTOUCHED:
            touching = geoms[(codes & _UNTOUCHED).astype(bool)].ravel()
            for g in np.unique(touching[self._untouched[touching]]).tolist():
                self.first_contact[self.collider_of[g]] = k
                self._untouched[g] = False
                self._code[g, :] &= ~_UNTOUCHED
                self._code[:, g] &= ~_UNTOUCHED
        if seen & _FIGURES:
            self.figure_contacts[k] = int(np.count_nonzero(codes & _FIGURES))
            if self.first_figure_contact is None:
                self.first_figure_contact = k
        if self._scaled:
            self._scale_forces(geoms, codes)

    def _scale_forces(self, geoms: np.ndarray, codes: np.ndarray) -> None:
        """Queue ``(impact_scale - 1)`` times this step's contact force from other figures and moving props."""
        d = self.world.data
        own = self.owner[geoms]
        figure = own >= 0
        mover = self.mover_geom[geoms]
        m = self.world.model
        pair = (codes & _FIGURES).astype(bool)
        for i in np.flatnonzero(pair | (figure[:, 0] & mover[:, 1]) | (figure[:, 1] & mover[:, 0])):
            mujoco.mj_contactForce(m, d, int(i), self._force6)
            frame = d.contact.frame[i].reshape(3, 3)
            on_second = frame.T @ self._force6[:3]     # the force geom1 exerts on geom2
            point = d.contact.pos[i]
            for side, sign in ((0, -1.0), (1, 1.0)):
                c = own[i, side]
                if c < 0 or self.scales[c] == 1.0:
                    continue
                body = int(m.geom_bodyid[geoms[i, side]])
                f = (self.scales[c] - 1.0) * sign * on_second
                wrench = np.concatenate([f, np.cross(point - d.xipos[body], f)])
                self._extra.append((body, wrench))

    def check_start(self, names: list[str], frame_start: int) -> None:
        """A figure that starts inside a collider would be blown out of it: say so instead.

        Raises:
            InvalidSetting: naming the figure, the collider and how deep it starts.
        """
        d = self.world.data
        mujoco.mj_forward(self.world.model, d)
        n = d.ncon
        if not n:
            return
        geoms = d.contact.geom[:n]
        own = self.owner[geoms]
        for i in np.flatnonzero(d.contact.dist[:n] < -START_OVERLAP):
            g1, g2 = (int(g) for g in geoms[i])
            o1, o2 = own[i]
            name = self.collider_of.get(g2 if o1 >= 0 else g1)
            who = o1 if o1 >= 0 else o2
            if name is None or who < 0:
                continue
            raise InvalidSetting(
                f"'{names[who]}' starts {-d.contact.dist[i] * 100:.1f} cm inside collider '{name}' at frame "
                f"{frame_start}: move one of them apart (or set the collider's role to None)")

    def metadata(self, run_id: str, names: list[str], fits: list, ground: str, floor_shift: float,
                 frame_of) -> dict:
        """What every object a scene run bakes records of the run (``scene_run`` ties them together)."""
        return {"scene_run": run_id, "scene_characters": list(names),
                "scene_props": [f.name for f in fits if f.role == 'DYNAMIC'],
                "scene_colliders": [f.name for f in fits], "ground": ground,
                "floor_shift_mm": floor_shift * 1000,
                "static_penetration_max_mm": float(self.penetration.max() * 1000),
                "first_contact_frames": {n: frame_of(k) for n, k in self.first_contact.items()},
                "impact_scale_contacts": 1}

    def static_text(self) -> str:
        """The summary's words on the deepest figure-static contact ("" without Static colliders)."""
        if not self.static_geom.any():
            return ""
        return f", deepest static contact {self.penetration.max() * 1000:.1f} mm"


def prop_bakes(scene, world, fits: list, frames: np.ndarray, floor_shift: float) -> list[PropBake]:
    """Keyframe channels of every Dynamic collider, one key per frame of the range and of the settling after it.

    Args:
        scene: the Blender scene (for the prop objects).
        world: the finished scene simulation.
        fits: the colliders as simulated.
        frames: the frames to key, the figures' own (``figure.bake_frames``).
        floor_shift: how far the colliders were moved up to the capture's floor, m.

    Returns:
        One ``PropBake`` per Dynamic collider.
    """
    poses = world.mover_poses()
    steps = world.ref.frame_of_step(np.arange(len(next(iter(poses.values()), ()))))
    out = []
    for f in fits:
        if f.role != 'DYNAMIC':
            continue
        obj = scene.objects.get(f.name)
        p = poses[f.name]
        pos = np.stack([np.interp(frames, steps, p[:, i]) for i in range(3)], axis=1)
        pos[:, 2] -= floor_shift
        q = quat.continuous(p[:, 3:])
        idx = np.clip(np.searchsorted(steps, frames, side="right") - 1, 0, len(steps) - 2)
        a = np.clip((frames - steps[idx]) / (steps[idx + 1] - steps[idx]), 0.0, 1.0)
        rot = quat.slerp(q[idx], q[idx + 1], a)
        body = np.tile(np.eye(4), (len(frames), 1, 1))
        body[:, :3, :3] = quat.to_matrix(rot)
        body[:, :3, 3] = pos
        world_pose = body @ f.body_to_object
        out.append(PropBake(f.name, frames, _object_channels(obj, world_pose)))
    return out


def shifted(c, dz: float):
    """``c`` moved up by ``dz`` (its kinematic path too)."""
    kw = {"position": (c.position[0], c.position[1], c.position[2] + dz)}
    if c.path is not None:
        path = np.array(c.path, dtype=float)
        path[:, 2] += dz
        kw["path"] = path
    return dataclasses.replace(c, **kw)


def _object_channels(obj, world: np.ndarray) -> list[action_io.Channel]:
    """Location and rotation channels (in the object's rotation mode) that put ``obj`` at ``world`` (F, 4, 4)."""
    parent = np.eye(4)
    if obj.parent is not None:
        parent = np.array(obj.parent.matrix_world, dtype=float) @ np.array(obj.matrix_parent_inverse, dtype=float)
    basis = bake.affine_inverse(parent)[None] @ world
    loc = basis[:, :3, 3]
    rot = basis[:, :3, :3] / np.linalg.norm(basis[:, :3, :3], axis=1, keepdims=True)
    ch = [action_io.Channel("location", i, PROP_GROUP, loc[:, i]) for i in range(3)]
    mode = obj.rotation_mode
    if mode in EULER_ORDERS:
        e = matrix_to_euler(rot, mode)
        prev = np.array(obj.rotation_euler, dtype=float)
        for i in range(len(e)):  # frame to frame, so a tumbling box does not jump by 2 pi
            e[i] = euler_compatible(e[i], prev, mode)
            prev = e[i]
        ch += [action_io.Channel("rotation_euler", i, PROP_GROUP, e[:, i]) for i in range(3)]
    else:
        q = quat.from_matrix(rot)
        prev = np.array(obj.rotation_quaternion, dtype=float)
        for i in range(len(q)):
            q[i] = quat_compatible(q[i], prev)
            prev = q[i]
        if mode == 'AXIS_ANGLE':
            aa = quat_to_axis_angle(q)
            ch += [action_io.Channel("rotation_axis_angle", i, PROP_GROUP, aa[:, i]) for i in range(4)]
        else:
            ch += [action_io.Channel("rotation_quaternion", i, PROP_GROUP, q[:, i]) for i in range(4)]
    return ch


def write_prop_bake(obj, p: PropBake, metadata: dict, notes: list | None = None):
    """A Dynamic collider's motion as a new action on its own "Stunt Double" track (held after the range)."""
    # Where the prop stood before its first bake: Clear puts its un-keyed channels back there.
    rest = tracks.recorded_rest(obj) or tracks.object_rest(obj)
    bake.remove_result(obj, notes)
    action = action_io.new_baked_action(obj, f"{obj.name}_StuntDouble", p.frames, p.channels)
    bake_record.write(action, metadata)
    _, _, strip = bake.install_result(obj, action, p.frames[0], notes)
    strip.blend_type = "REPLACE"
    strip.use_auto_blend = False
    strip.extrapolation = "HOLD"  # before: the start pose; after: where it came to rest
    tracks.claim(obj, "result", action, strip, rest=rest,
                 fingerprint=action_io.written_edit_fingerprint(action, p.frames, p.channels))
    obj.stunt_double.has_result = True
    return action


def scene_run_of(obj) -> str | None:
    strip = bake.result_strip(obj)
    record = bake_record.read(strip.action) if strip is not None else None
    return record.scene_run if record is not None else None


def clear_scene_run(obj, notes: list | None = None) -> list[str]:
    """Clear every other object baked by the same scene run as ``obj``; the names cleared."""
    run = scene_run_of(obj)
    if run is None:
        return []
    import bpy
    cleared = []
    for other in bpy.data.objects:
        if other is obj or scene_run_of(other) != run:
            continue
        bake.clear(other, notes)
        other.stunt_double.has_result = False
        cleared.append(other.name)
    return cleared
