"""The stunt scene: every enabled armature and every collider object in one simulation.

``SceneJob`` is what ``runner.SimulationJob`` delegates to when the scene has
collider objects (``Object.stunt_double_collider.role`` other than None) or
other armatures with ``stunt_double.enabled``. Like the single-figure job it
samples and builds on creation, ``step`` advances, and nothing in the scene
changes before ``finish``, which bakes every figure onto its own "Stunt
Double" track and every Dynamic collider's motion (location and rotation)
onto the collider's own "Stunt Double" track.

Contact bookkeeping, per control step, on the MuJoCo contacts of the step:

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

import time
import uuid
from dataclasses import dataclass

import mujoco
import numpy as np

from ..sim import SimSettings, pipeline, quat
from ..sim.errors import InvalidSetting, StuntDoubleError
from ..sim.schedule import Impulse
from . import action_io, bake, controller_layers, figure, scene_colliders, tracks
from .rotations import EULER_ORDERS, euler_compatible, matrix_to_euler, quat_compatible, quat_to_axis_angle

PROP_GROUP = "Object Transforms"
START_OVERLAP = 0.02  # m: a figure this deep inside a collider at the first frame is a set-up mistake
FLOOR_SNAP = 0.05  # m: a capture floor this close to z = 0 is Blender's ground; the colliders move with it


def scene_armatures(scene, active) -> list:
    """The active armature first, then every other armature of the scene with Stunt Double enabled."""
    others = sorted((o for o in scene.objects if o.type == 'ARMATURE' and o is not active
                     and getattr(o.stunt_double, "enabled", False)), key=lambda o: o.name)
    return [active, *others]


def has_scene(scene, active) -> bool:
    """Does Simulate Range on ``active`` mean a scene simulation (other figures or colliders)?"""
    if scene is None:
        return False
    return len(scene_armatures(scene, active)) > 1 or bool(scene_colliders.collider_objects(scene))


@dataclass
class PropBake:
    obj_name: str
    frames: np.ndarray
    channels: list


class SceneJob:
    def __init__(self, scene, obj, frame_start: int, frame_end: int, settings: SimSettings,
                 impulses: tuple[Impulse, ...] = ()) -> None:
        self.started = time.perf_counter()
        self.scene = scene
        self.frame_start, self.frame_end = int(frame_start), int(frame_end)
        self.timings: dict[str, float] = {}
        self.objects = scene_armatures(scene, obj)
        self.names = [o.name for o in self.objects]
        for o in self.objects[1:]:
            figure.check_can_play(o)
            if o.mode == 'EDIT':
                raise StuntDoubleError(f"'{o.name}' is in Edit Mode: switch it to Object or Pose Mode first")
            ad = o.animation_data
            if ad is not None and ad.use_tweak_mode:
                raise StuntDoubleError(f"the NLA of '{o.name}' is in tweak mode: exit it first")
        self.settings = [settings] + [figure.settings_from_props(o.stunt_double) for o in self.objects[1:]]
        self.rigs, self.plans, inputs = [], [], []
        for i, (o, s) in enumerate(zip(self.objects, self.settings)):
            samples = figure._sample_without_previous_bake(scene, o, frame_start, frame_end)
            events = (tuple(impulses) if i == 0 else ()) + figure.impulse_events(scene, o, frame_start, frame_end)
            figure.check_impulse_bones(o, samples, events)
            schedule = figure.strength_schedule(o, frame_start, frame_end, samples.fps, s)
            self.rigs.append(samples)
            plan = controller_layers.plan(scene, o, samples, s)
            self.plans.append(plan)
            inputs.append(pipeline.CharacterInput(samples.skeleton, samples.frames, samples.fps, samples.world_rot,
                                                  samples.world_heads, s, schedule, events,
                                                  plan.targets if plan is not None else None))
        fps = scene.render.fps / scene.render.fps_base
        self.fits = scene_colliders.scene_fits(scene, frame_start, frame_end,
                                               frames_after=int(np.ceil(settings.settle_time * fps)) + 1)
        self.timings["sample"] = time.perf_counter() - self.started
        t = time.perf_counter()
        settings_scene = getattr(scene, "stunt_double_scene", None)
        self.ground = settings_scene.ground if settings_scene is not None else 'CAPTURE'
        colliders = [f.collider for f in self.fits]
        self.sim = self._build(inputs, colliders)
        # The capture's floor is Blender's ground up to a few millimetres of foot geometry; props resting
        # on z = 0 would start inside the simulated ground (and jump out of it), so they move with it.
        self.floor_shift = 0.0
        if self.ground == 'CAPTURE' and colliders:
            dz = float(self.sim.characters[0].h.floor_height)
            if 1e-5 < abs(dz) <= FLOOR_SNAP:
                self.floor_shift = dz
                self.sim = None  # the first world goes before the second is built: one at a time at the peak
                self.sim = self._build(inputs, [_shifted(c, dz) for c in colliders])
        self.timings["build"] = time.perf_counter() - t
        self._setup_contacts()
        self._soften_props()
        self._check_start()

    def _build(self, inputs, colliders):
        try:
            return pipeline.prepare_scene(inputs, self.frame_start, self.frame_end, colliders, ground=self.ground)
        except StuntDoubleError:
            raise
        except (ValueError, RuntimeError) as ex:  # MuJoCo's compiler, e.g. a hull it cannot build
            raise InvalidSetting(f"the scene could not be built in MuJoCo: {ex}") from None

    # -- contact bookkeeping ------------------------------------------------------------------
    def _setup_contacts(self) -> None:
        m = self.sim.model
        K = self.sim.ref.steps
        self.owner = np.full(m.ngeom, -1, dtype=int)          # geom -> character index
        for i, c in enumerate(self.sim.characters):
            self.owner[c._own_geom] = i
        self.static_geom = np.zeros(m.ngeom, dtype=bool)
        self.mover_geom = np.zeros(m.ngeom, dtype=bool)
        for f in self.fits:
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_" + f.name)
            if g >= 0:
                (self.static_geom if f.role == 'STATIC' else self.mover_geom)[g] = True
        self.penetration = np.zeros(K + 1)                     # m, deepest figure-static overlap per step
        self.static_contacts = np.zeros(K + 1, dtype=int)
        self.figure_contacts = np.zeros(K + 1, dtype=int)      # contacts between two figures
        self.scales = np.array([s.impact_scale for s in self.settings])
        self._scaled = bool(np.any(self.scales != 1.0))
        self._extra: list[tuple[int, np.ndarray]] = []
        self._force6 = np.zeros(6)
        self.collider_of = {}                                  # geom -> collider name
        for f in self.fits:
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_" + f.name)
            if g >= 0:
                self.collider_of[g] = f.name
        self.first_contact: dict[str, int] = {}               # collider name -> first step a figure touched it
        self.first_figure_contact: int | None = None

    def frame_of(self, k: int) -> float:
        """Scene frame of control step ``k``."""
        ref = self.sim.ref
        return float(ref.frame_start + k * ref.dt * ref.fps)

    def _after(self, k: int) -> None:
        d = self.sim.data
        n = d.ncon
        if not n:
            return
        geoms = d.contact.geom[:n]
        own = self.owner[geoms]
        figure = own >= 0
        stat = self.static_geom[geoms]
        hit = (figure[:, 0] & stat[:, 1]) | (figure[:, 1] & stat[:, 0])
        if hit.any():
            self.static_contacts[k] = int(hit.sum())
            self.penetration[k] = max(0.0, -float(d.contact.dist[:n][hit].min()))
        if len(self.first_contact) < len(self.collider_of):
            for i in np.flatnonzero(figure.any(axis=1)):
                for g in geoms[i]:
                    name = self.collider_of.get(int(g))
                    if name is not None and name not in self.first_contact:
                        self.first_contact[name] = k
        pair = figure[:, 0] & figure[:, 1] & (own[:, 0] != own[:, 1])
        self.figure_contacts[k] = int(pair.sum())
        if self.first_figure_contact is None and pair.any():
            self.first_figure_contact = k
        if not self._scaled:
            return
        mover = self.mover_geom[geoms]
        m = self.sim.model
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

    def _apply_extra(self, sign: float) -> None:
        d = self.sim.data
        for body, wrench in self._extra:
            d.xfrc_applied[body] += sign * wrench

    def _soften_props(self) -> None:
        """Dynamic props' contacts no stiffer than two substeps.

        The core gives every collider a 2.5 ms contact time constant (one substep, MuJoCo's safety floor
        lifted); between two dynamic props that is unstable: a stack of 0.3 m boxes launches a box 28 m
        into the air before anyone touches it. Two substeps (5 ms) keep the stack standing. Static and
        kinematic colliders keep the core's stiffness, so walls still do not give.
        """
        m = self.sim.model
        floor = 2.0 * m.opt.timestep
        dyn = np.zeros(m.ngeom, dtype=bool)
        for f in self.fits:
            if f.role == 'DYNAMIC':
                g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_" + f.name)
                dyn[g] = g >= 0
        rows = dyn & (m.geom_solref[:, 0] > 0) & (m.geom_solref[:, 0] < floor)
        m.geom_solref[rows, 0] = floor
        # MuJoCo 4.1+: a prop meets the floor through an explicit pair (sim.world.pair_props_with_floor).
        pairs = (dyn[m.pair_geom1] | dyn[m.pair_geom2]) & (m.pair_solref[:, 0] > 0) & (m.pair_solref[:, 0] < floor)
        m.pair_solref[pairs, 0] = floor

    def _check_start(self) -> None:
        """A figure that starts inside a collider would be blown out of it: say so instead."""
        d = self.sim.data
        mujoco.mj_forward(self.sim.model, d)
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
                f"'{self.names[who]}' starts {-d.contact.dist[i] * 100:.1f} cm inside collider '{name}' at frame "
                f"{self.frame_start}: move one of them apart (or set the collider's role to None)")

    @property
    def progress(self) -> float:
        return self.sim.k / max(self.sim.ref.steps, 1)

    def step(self, control_steps: int = 25) -> bool:
        sim = self.sim
        more = sim.k < sim.ref.steps
        for _ in range(control_steps):
            if not more:
                break
            pending = self._extra
            if pending:
                self._apply_extra(1.0)
            more = sim.advance(1)
            if pending:
                self._apply_extra(-1.0)
                self._extra = []
            self._after(sim.k)
        return more

    # -- results ------------------------------------------------------------------------------
    def prop_bakes(self) -> list[PropBake]:
        """Keyframe channels of every Dynamic collider, one key per frame of the range."""
        poses = self.sim.mover_poses()
        ref = self.sim.ref
        settled = self.sim.characters[0].settled_steps
        extra = int(np.floor(settled * ref.dt * ref.fps + 1e-9))
        frames = np.arange(self.frame_start, self.frame_end + 1 + extra).astype(float)
        steps = ref.frame_start + np.arange(len(next(iter(poses.values()), ()))) * ref.dt * ref.fps
        out = []
        for f in self.fits:
            if f.role != 'DYNAMIC':
                continue
            obj = self.scene.objects.get(f.name)
            p = poses[f.name]
            pos = np.stack([np.interp(frames, steps, p[:, i]) for i in range(3)], axis=1)
            pos[:, 2] -= self.floor_shift
            q = p[:, 3:].copy()
            for i in range(1, len(q)):
                if np.dot(q[i], q[i - 1]) < 0:
                    q[i] = -q[i]
            idx = np.clip(np.searchsorted(steps, frames, side="right") - 1, 0, len(steps) - 2)
            a = np.clip((frames - steps[idx]) / (steps[idx + 1] - steps[idx]), 0.0, 1.0)
            rot = quat.slerp(q[idx], q[idx + 1], a)
            body = np.tile(np.eye(4), (len(frames), 1, 1))
            body[:, :3, :3] = quat.to_matrix(rot)
            body[:, :3, 3] = pos
            world = body @ f.body_to_object
            out.append(PropBake(f.name, frames, _object_channels(obj, world)))
        return out

    def finish(self, obj) -> figure.RunSummary:
        while self.step(1000):
            pass
        self.timings["simulate"] = self.sim.wall_time
        t = time.perf_counter()
        objects = []
        for name in self.names + [f.name for f in self.fits if f.role == 'DYNAMIC']:
            o = self.scene.objects.get(name)
            if o is None:
                raise StuntDoubleError(f"'{name}' was removed during the simulation; nothing was baked")
            objects.append(o)
        self.sim.settle()
        runs = [pipeline.finish(c, settle=False) for c in self.sim.characters]
        self.timings["measure"] = time.perf_counter() - t
        t = time.perf_counter()
        channels = [figure.character_channels(r, run) for r, run in zip(self.rigs, runs)]
        props = self.prop_bakes()
        run_id = uuid.uuid4().hex
        dynamic = [p.obj_name for p in props]
        meta = {"scene_run": run_id, "scene_characters": list(self.names), "scene_props": dynamic,
                "scene_colliders": [f.name for f in self.fits], "ground": self.ground,
                "floor_shift_mm": self.floor_shift * 1000,
                "static_penetration_max_mm": float(self.penetration.max() * 1000),
                "first_contact_frames": {n: self.frame_of(k) for n, k in self.first_contact.items()},
                "impact_scale_contacts": 1}
        handoffs = [figure.next_bake(self.scene, o, r, run, plan, s)
                    for o, r, run, plan, s in zip(objects, self.rigs, runs, self.plans, self.settings)]
        # Everything is computed: from here on only writes, so a failure above changed nothing.
        summaries, notes = [], []
        for o, r, sim, run, s, ch, plan, handoff in zip(objects, self.rigs, self.sim.characters, runs, self.settings,
                                                       channels, self.plans, handoffs):
            _, summary = figure.bake_character(o, r, sim, run, s, self.started, meta, channels=ch, plan=plan,
                                               handoff=handoff, notes=notes)
            summaries.append(summary)
        for p in props:
            write_prop_bake(self.scene.objects[p.obj_name], p, dict(meta, version=figure.VERSION,
                                                                    frame_start=self.frame_start,
                                                                    frame_end=self.frame_end), notes)
        self.timings["bake"] = time.perf_counter() - t
        self.summaries = summaries
        self.runs = runs
        first = summaries[0]
        others = "; ".join(f"'{s.object_name}': {s.report}" for s in summaries[1:])
        text = (f"{first.report}" + (f"; {others}" if others else "")
                + f". Scene: {len(self.names)} figure(s), {len(self.fits)} collider(s)"
                + (f", {len(dynamic)} dynamic baked" if dynamic else "")
                + (f", deepest static contact {self.penetration.max() * 1000:.1f} mm" if self.static_geom.any() else "")
                + "".join(f". Note: {n}" for n in notes))
        return figure.RunSummary(first.object_name, first.frame_start, first.frame_end, first.mean_error_mm,
                                 first.max_error_mm, first.foot_penetration_mm, time.perf_counter() - self.started,
                                 first.action_name, text)


def _shifted(c, dz: float):
    """``c`` moved up by ``dz`` (its kinematic path too)."""
    import dataclasses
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
    action["stunt_double"] = metadata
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
    meta = strip.action.get("stunt_double") if strip is not None and strip.action is not None else None
    if meta is not None and "scene_run" in meta:
        return str(meta["scene_run"])
    return None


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
