"""Scenes in the physics core: obstacles, props, movers and two figures in one world."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
from sim_fixtures import clip_capture, sim

from stunt_double.sim import humanoid, pipeline, quat, stance, world
from stunt_double.sim.schedule import Impulse, StrengthSchedule
from stunt_double.sim.world import Collider

WALK_SPEED_AXIS = np.array([0.0, -1.0, 0.0])  # the synth walk heads along Blender's -Y


def character(cap, **settings):
    return pipeline.CharacterInput(cap.skeleton, cap.frames, cap.fps, cap.world_rot, cap.world_heads,
                                   sim.SimSettings(**settings))


def penetration(scene, names):
    """Deepest contact of the figure with the named colliders during a run, metres."""
    m, d = scene.model, scene.data
    geoms = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_" + n) for n in names}
    deepest = 0.0
    while scene.advance(1):
        for i in range(d.ncon):
            g1, g2 = d.contact.geom[i]
            if (g1 in geoms) != (g2 in geoms):
                deepest = max(deepest, -float(d.contact.dist[i]))
    return deepest


def test_static_obstacle_is_not_crossed():
    cap = clip_capture("walk", "unity", duration=4.0)
    box = Collider("box", "STATIC", "BOX", size=(1.0, 0.15, 0.25), position=(0.0, -2.0, 0.25))
    # No recover window: it would pull the figure onto the capture's end pose, inside the box.
    scene = pipeline.prepare_scene([character(cap, recover_frames=0)], cap.frame_start, cap.frame_end, [box])
    deepest = penetration(scene, ["box"])
    res = scene.characters[0].result()
    print(f"walk into a 0.5 m box: deepest penetration {deepest * 1000:.1f} mm")
    # The bound: no body part a centimetre into fixed geometry (4.9 mm on 4.0.1, 5.1-5.8 mm on 4.1.0
    # with the root let go at the blow; a box mixed half way to the figure's softness gave 10 mm more).
    assert deepest <= 0.010
    # The capture walks straight through the box; the double cannot: its feet stay out of the box.
    K = scene.characters[0].ref.steps
    assert np.abs(res.body_pos[:K + 1] - scene.characters[0].ref.heads).max() > 0.05


def test_limp_figure_collapses_against_a_wall():
    cap = clip_capture("walk", "unity", duration=4.0)
    wall = Collider("wall", "STATIC", "BOX", size=(1.5, 0.1, 1.2), position=(0.0, -1.8, 1.2))
    probe = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, [wall])
    K = probe.ref.steps
    # Limp from the moment of contact: find it first, then key the strength.
    m, d = probe.model, probe.data
    wall_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_wall")
    contact = None
    while probe.advance(1):
        if any(wall_geom in d.contact.geom[i] for i in range(d.ncon)):
            contact = probe.k
            break
    assert contact is not None
    joint = np.where(np.arange(K + 1) >= contact, 0.0, 1.0)
    ch = character(cap, recover_frames=0)
    ch.schedule = StrengthSchedule(joint=joint, root=np.ones(K + 1), parts=np.ones((K + 1, 6)))
    scene = pipeline.prepare_scene([ch], cap.frame_start, cap.frame_end, [wall])
    res = scene.run()[0]
    floor = scene.characters[0].h.floor_height
    print(f"limp at the wall from step {contact}: root height {res.body_pos[-1, 0, 2] - floor:.2f} m at the end")
    assert res.body_pos[-1, 0, 2] - floor < 0.4


def test_dynamic_obstacle_topples():
    cap = clip_capture("walk", "unity", duration=4.0)
    post = Collider("crate", "DYNAMIC", "BOX", size=(0.3, 0.2, 0.3), position=(0.0, -2.0, 0.3), mass=40.0)
    scene = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, [post])
    res = scene.run()[0]
    pose = scene.mover_poses()["crate"]
    tilt = np.degrees(quat.angle_between(pose[:1, 3:], pose[-1:, 3:]))[0]
    K = scene.characters[0].ref.steps
    departs = np.linalg.norm(res.body_pos[:K + 1, 0] - scene.characters[0].ref.heads[:, 0], axis=1).max()
    moved = float(np.linalg.norm(pose[-1, :2] - pose[0, :2]))
    print(f"40 kg crate: tilts {tilt:.0f} deg, moves {moved * 100:.0f} cm; the figure's root departs {departs:.2f} m "
          f"from the capture")
    # Walked into at full pace the crate is shoved (tipped, or pushed along when the walker falls onto it and
    # holds it down) and the walker trips over it: the root lets go at the blow, so the walker is not driven
    # on through it.
    assert tilt > 15.0 or moved > 0.1
    assert departs > 0.1  # it trips; the issue-level topple scene (tests/test_scene.py) asks for 0.3 m


def test_car_hit_throws_the_figure():
    cap = clip_capture("walk", "unity", duration=4.0)
    # A car at 10 m/s along +X crossing the walker's path at y = -2 when the walker gets there (~1.5 s).
    t_hit = 1.5
    frames = np.array([cap.frame_start, cap.frame_end])
    x0 = -10.0 * t_hit - 0.6
    path = np.array([[x0, -2.0, 0.7, 1, 0, 0, 0],
                     [x0 + 10.0 * (frames[1] - frames[0]) / cap.fps, -2.0, 0.7, 1, 0, 0, 0]])
    car = Collider("car", "KINEMATIC", "BOX", size=(0.9, 2.0, 0.7), position=tuple(path[0, :3]),
                   path_frames=frames, path=path)
    scene = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, [car])
    m, d = scene.model, scene.data
    car_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_car")
    hit = None
    while scene.advance(1):
        if hit is None and any(car_geom in d.contact.geom[i] for i in range(d.ncon)):
            hit = scene.k
    res = scene.characters[0].result()
    assert hit is not None
    steps = int(1.0 / scene.ref.dt)
    moved = res.body_pos[min(hit + steps, len(res.body_pos) - 1), 0, 0] - res.body_pos[hit, 0, 0]
    print(f"car at 10 m/s: root moves {moved:.2f} m along the car within 1 s of contact")
    assert moved > 1.0


def flight(res, after: int) -> tuple[int, int]:
    """(first, last) step of the first stretch with no contact at all after step ``after``."""
    touching = res.contacts > 0
    k = after
    while k < len(touching) and touching[k]:
        k += 1
    k0 = k
    while k < len(touching) and not touching[k]:
        k += 1
    return k0, k - 1


@pytest.mark.parametrize("height", [0.6, 1.0])
def test_walking_off_a_ledge_falls_freely(height):
    """Off the edge the root lets go: the hips fall at g for the time a drop of the ledge's height takes."""
    cap = clip_capture("walk", "unity", duration=4.0)
    lifted = pipeline.CharacterInput(cap.skeleton.__class__(
        names=cap.skeleton.names, parents=cap.skeleton.parents, heads=cap.skeleton.heads + [0, 0, height],
        tails=cap.skeleton.tails + [0, 0, height], rest_rotations=cap.skeleton.rest_rotations),
        cap.frames, cap.fps, cap.world_rot, cap.world_heads + [0, 0, height], sim.SimSettings(recover_frames=0))
    ledge = Collider("ledge", "STATIC", "BOX", size=(1.0, 1.0, height / 2), position=(0.0, -0.6, height / 2))
    scene = pipeline.prepare_scene([lifted], cap.frame_start, cap.frame_end, [ledge], ground="ZERO")
    res = scene.run()[0]
    c = scene.characters[0]
    released = [k for k, what, _ in c.release.events if what == "release"]
    assert released, "the root never let go over the edge"
    k0, k1 = flight(res, released[0])
    t = (k1 - k0) * res.dt
    z = res.body_pos[k0:k1 + 1, 0, 2]
    g = 2 * np.polyfit(np.arange(len(z)) * res.dt, z, 2)[0]
    expected = np.sqrt(2 * height / 9.81)
    print(f"ledge {height} m: released at step {released[0]}, flight {t:.3f} s (free fall {expected:.3f} s), "
          f"hips accelerate {g:.2f} m/s^2; ends at {res.body_pos[-20:, 0, 2].mean():.2f} m, "
          f"settled {res.settled_steps} steps past the range")
    assert abs(g + 9.81) <= 0.15 * 9.81
    assert abs(t - expected) <= 0.2 * expected
    assert res.body_pos[0, 0, 2] - res.body_pos[-20:, 0, 2].mean() >= height  # down on the ground, or lower


def test_hand_impulse_does_not_tunnel_through_a_wall():
    cap = clip_capture("idle", "unity", duration=2.0)
    hand = cap.clip.roles["right_hand"]
    i = cap.skeleton.index[hand]
    p = cap.world_heads[0, i]
    # A thin panel 10 cm beside the hand, 40 cm square around it; the hit drives the hand straight at it.
    # (The panel is the hand's: a figure thrown bodily into a 4 cm sheet is another test.)
    side = np.array([-np.sign(p[0]) if p[0] else -1.0, 0.0, 0.0])
    wall_x = p[0] - side[0] * -0.1
    wall = Collider("wall", "STATIC", "BOX", size=(0.02, 0.2, 0.2), position=(wall_x, p[1], p[2]))
    ch = character(cap)
    ch.impulses = (Impulse(cap.frame_start + 10, hand, tuple(-side * 100.0)),)
    scene = pipeline.prepare_scene([ch], cap.frame_start, cap.frame_end, [wall])
    res = scene.run()[0]
    hand_path = res.body_pos[:, i]
    side_of = np.sign(hand_path[:, 0] - wall_x)
    # Through the panel: a change of side between two steps with the hand inside the panel's face.
    inside = (np.abs(hand_path[:, 1] - p[1]) < 0.2) & (np.abs(hand_path[:, 2] - p[2]) < 0.2)
    through = (side_of[1:] != side_of[:-1]) & (inside[1:] | inside[:-1])
    hits = int((res.contacts > 0).sum())
    print(f"100 N s hand hit at a 4 cm panel: hand went through it on {int(through.sum())} steps "
          f"(figure in contact on {hits} steps)")
    reach = float(np.abs(hand_path[inside, 0] - wall_x).min())
    print(f"  the wrist came within {reach * 100:.1f} cm of the panel's mid-plane")
    assert reach < 0.10  # the hand (a palm beyond the wrist) reached the panel
    assert not through.any()


def test_two_figures_collide_but_not_with_themselves():
    cap = clip_capture("walk", "unity", duration=3.0)
    other = clip_capture("idle", "unity", duration=3.0)
    shift = np.array([0.0, -2.0, 0.0])
    b = pipeline.CharacterInput(other.skeleton.__class__(
        names=other.skeleton.names, parents=other.skeleton.parents, heads=other.skeleton.heads + shift,
        tails=other.skeleton.tails + shift, rest_rotations=other.skeleton.rest_rotations),
        other.frames, other.fps, other.world_rot, other.world_heads + shift, sim.SimSettings())
    scene = pipeline.prepare_scene([character(cap), b], cap.frame_start, cap.frame_end)
    m, d = scene.model, scene.data
    owner = np.full(m.nbody, -1)
    for n, c in enumerate(scene.characters):
        owner[c.h.body_ids] = n
    self_contacts = cross = 0
    while scene.advance(1):
        for i in range(d.ncon):
            o1, o2 = owner[m.geom_bodyid[d.contact.geom[i]]]
            if o1 >= 0 and o2 >= 0:
                self_contacts += o1 == o2
                cross += o1 != o2
    stood = scene.characters[1].result().body_pos[:, 0]
    print(f"walker meets a standing figure: {cross} contact-steps between them, {self_contacts} self-contacts; "
          f"the standing one is pushed {np.linalg.norm(stood[-1] - stood[0]):.2f} m")
    assert self_contacts == 0 and cross > 0


def _shifted(cap, shift, **settings):
    skel = cap.skeleton
    return pipeline.CharacterInput(skel.__class__(
        names=skel.names, parents=skel.parents, heads=skel.heads + shift, tails=skel.tails + shift,
        rest_rotations=skel.rest_rotations), cap.frames, cap.fps, cap.world_rot, cap.world_heads + shift,
        sim.SimSettings(**settings))


def _own_bytes(c) -> int:
    """Bytes of the arrays a figure's simulation owns (itself, its targets, its reference; views not counted)."""
    parts = [c, c.targets, c.ref] + ([c.targets.qacc] if not isinstance(c.targets.qacc, np.ndarray) else [])
    return sum(v.nbytes for p in parts for v in vars(p).values() if isinstance(v, np.ndarray) and v.flags.owndata)


def test_a_figure_holds_its_own_dofs_only():
    """A figure of a three-figure world with a prop holds what it holds alone: its own qpos and dofs, recorded
    and measured from its place in the world."""
    cap = clip_capture("walk", "unity", duration=1.0)
    box = Collider("box", "DYNAMIC", "BOX", size=(0.15, 0.15, 0.15), position=(3.0, 0.0, 0.15), mass=3.0)
    alone = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end)
    three = pipeline.prepare_scene([_shifted(cap, np.array([x, 0.0, 0.0])) for x in (0.0, 1.5, -1.5)],
                                   cap.frame_start, cap.frame_end, [box])
    alone.run()
    three.run()
    solo = alone.characters[0].result()
    assert three.model.nq > 3 * solo.qpos.shape[1]
    for c in three.characters:
        res = c.result()
        assert res.qpos.shape[1:] == solo.qpos.shape[1:] and res.qvel.shape[1:] == solo.qvel.shape[1:]
        assert res.qpos_adr == c.h.root_qpos[0] and res.dof_adr == c.h.root_dofs[0]
        q = three.data.qpos[res.qpos_adr:res.qpos_adr + res.qpos.shape[1]]
        np.testing.assert_array_equal(res.qpos[-1], q)  # the last row is the world's state now
        feet = c.h.foot_geoms
        np.testing.assert_array_equal(stance.geom_bottoms_along(three.model, res.qpos[-1:], feet, res.qpos_adr),
                                      stance.geom_bottoms_along(three.model, three.data.qpos[None], feet))
        assert len(c.targets.qacc[0]) == three.model.nv
        assert _own_bytes(c) <= 1.02 * _own_bytes(alone.characters[0])


def test_opt_in_limb_collisions():
    """Off by default; LEGS adds shin/foot pairs between the legs, LIMBS also hands against the body."""
    cap = clip_capture("walk", "unity", duration=1.0)
    counts = {}
    for mode in ("NONE", "LEGS", "LIMBS"):
        s = pipeline.prepare(*cap.args(), sim.SimSettings(limb_collisions=mode))
        counts[mode] = s.model.npair
    print(f"explicit self-collision pairs: {counts}")
    assert counts["NONE"] == 0 < counts["LEGS"] < counts["LIMBS"]
    with pytest.raises(sim.InvalidSetting) as info:
        sim.SimSettings(limb_collisions="ARMS")
    assert "LIMBS" in str(info.value)
    # Crossing legs now meet: a walk whose feet pass close sees leg-leg contacts, and still tracks.
    run = pipeline.simulate(*clip_capture("walk", "unity", duration=3.0).args(), sim.SimSettings(limb_collisions="LIMBS"))
    assert run.report.mean_error < 0.01


def _contacts(m, d, feet=()):
    """Each contact as (kind of geom 1, kind of geom 2) -> (solref, solimp, friction), kinds sorted.

    Feet are a kind of their own: a foot may have a priority of its own for its friction and softness.
    """
    def kind(g):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name in ("floor", "geom_wall", "geom_crate"):
            return name
        return "foot" if g in feet else "figure"
    out = {}
    for i in range(d.ncon):
        c = d.contact[i]
        key = tuple(sorted((kind(c.geom[0]), kind(c.geom[1]))))
        out.setdefault(key, []).append((c.solref.copy(), c.solimp.copy(), c.friction.copy()))
    return out


def test_contact_softness_is_the_same_on_every_engine():
    """Walls as stiff as the step allows, props at their own softness on the floor and half way against a
    figure (feet aside), whether MuJoCo mixes by solmix (4.0.1) or by priority and explicit pairs (4.1+)."""
    from stunt_double.sim import engine, humanoid, world
    cap = clip_capture("walk", "unity", duration=1.0)
    wall = Collider("wall", "STATIC", "BOX", size=(0.1, 1.5, 1.2), position=(5.0, 0.0, 1.2), friction=0.5)
    crate = Collider("crate", "DYNAMIC", "BOX", size=(0.15, 0.15, 0.15), position=(0.0, 3.0, 0.15),
                     mass=5.0, friction=0.7)
    scene = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, [wall, crate])
    m = scene.model
    h = scene.characters[0].h
    floor_z = h.floor_height
    crate_q = scene.world.qpos_adr["crate"]
    crate_solref = m.geom_solref[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_crate")]
    d = mujoco.MjData(m)
    d.qpos[:] = scene.data.qpos
    root = h.root_qpos[:3]
    # 1. The crate sunk 5 mm into the floor and 5 mm into the wall's face (x = 4.9); the figure is away.
    d.qpos[crate_q:crate_q + 3] = [4.9 - 0.145, 0.0, floor_z + 0.145]
    mujoco.mj_forward(m, d)
    feet = set(h.foot_geoms.tolist())
    got = _contacts(m, d, feet)
    assert ("floor", "geom_crate") in got and ("geom_crate", "geom_wall") in got
    for solref, solimp, friction in got[("floor", "geom_crate")]:
        np.testing.assert_allclose(solref, crate_solref, rtol=1e-12)
        np.testing.assert_allclose(solimp, world.CONTACT_SOLIMP, rtol=1e-12)
        assert friction[0] == pytest.approx(1.0)           # the larger of the floor's (figure's) and the crate's
    for solref, solimp, friction in got[("geom_crate", "geom_wall")]:
        assert solref[0] == pytest.approx(world.CONTACT_SOLREF[0], rel=0.01)  # the wall's, not the crate's
        assert friction[0] >= 0.7
    # 2. The crate inside the figure's trunk, the figure inside the wall.
    d.qpos[crate_q:crate_q + 3] = d.qpos[root[:3]]
    mujoco.mj_forward(m, d)
    got = _contacts(m, d, feet)
    assert ("figure", "geom_crate") in got
    for solref, _, friction in got[("figure", "geom_crate")]:
        np.testing.assert_allclose(solref[0], (humanoid.CONTACT_SOLREF[0] + crate_solref[0]) / 2, rtol=1e-12)
        assert friction[0] == pytest.approx(1.0)
    d.qpos[crate_q:crate_q + 3] = [0.0, 3.0, floor_z + 0.15]
    d.qpos[root[0]] += 5.0
    mujoco.mj_forward(m, d)
    got = _contacts(m, d, feet)
    assert ("figure", "geom_wall") in got
    for solref, solimp, friction in got[("figure", "geom_wall")]:
        assert solref[0] == pytest.approx(world.CONTACT_SOLREF[0], rel=0.01)
        np.testing.assert_allclose(solimp, world.CONTACT_SOLIMP, rtol=0.01)
        assert friction[0] == pytest.approx(1.0)           # the larger of the figure's and the wall's
    assert ("foot", "geom_wall") in got
    foot = next(iter(feet))
    wall_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "geom_wall")
    for solref, _, _ in got[("foot", "geom_wall")]:
        if m.geom_priority[foot] > m.geom_priority[wall_geom]:   # a foot that outranks colliders keeps its own
            np.testing.assert_allclose(solref, m.geom_solref[foot], rtol=1e-12)
        else:
            assert solref[0] == pytest.approx(world.CONTACT_SOLREF[0], rel=0.01)
    print(f"mujoco {mujoco.__version__}: solmix {engine.GEOM_SOLMIX}, contact kinds {sorted(got)}")


def test_a_stack_of_boxes_stands_still():
    """20 dynamic 0.3 m boxes, 5 wide and 4 high, 2 mm apart, beside a standing figure: after 2 s none has
    moved more than a few millimetres (props too stiff against each other launch the stack; props mixed
    with the floor's softness creep)."""
    cap = clip_capture("idle", "unity", duration=2.0)
    side, gap = 0.3, 0.002
    boxes = [Collider(f"box{n:02d}", "DYNAMIC", "BOX", size=(side / 2,) * 3,
                      position=((n % 5 - 2) * (side + gap), -2.0, side / 2 + (n // 5) * (side + gap)), mass=3.0)
             for n in range(20)]
    scene = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, boxes, ground="ZERO")
    scene.run()
    poses = scene.mover_poses()
    moved = max(np.linalg.norm(poses[b.name][-1, :3] - poses[b.name][0, :3]) for b in boxes)
    print(f"stack of 20 boxes after {cap.frame_end - cap.frame_start} frames: moved at most {moved * 1000:.1f} mm")
    assert moved < 0.01


class _Kick(sim.simulation.StepObserver):
    """Sets a state on one dof of the world once, before a given control step (a blow-up in a test's hands)."""

    def __init__(self, data, dof: int, at: int, value: float) -> None:
        self.data, self.dof, self.at, self.value = data, dof, at, value

    def before_step(self, k: int) -> None:
        if k == self.at:
            self.data.qvel[self.dof] = self.value


def test_a_runaway_prop_stops_the_scene_at_its_step():
    """The one stepping loop watches the props every step: a box thrown at 5 km/s is reported at the step it
    was thrown, as a scene divergence, not baked."""
    cap = clip_capture("walk", "unity", duration=2.0)
    box = Collider("box", "DYNAMIC", "BOX", size=(0.15, 0.15, 0.15), position=(3.0, 0.0, 0.15), mass=3.0)
    scene = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, [box])
    dof = scene.world.dof_adr["box"]
    with pytest.raises(sim.errors.SimulationDiverged) as info:
        while scene.advance(25, _Kick(scene.data, dof, 40, 5000.0)):
            pass
    assert "runaway velocity" in str(info.value)
    assert info.value.frame == pytest.approx(float(scene.ref.frame_of_step(41)))


def test_a_runaway_figure_is_reported_at_its_first_bad_step():
    """The figures' recorded velocities are checked once per advance: the frame reported is still the first step
    over the limit, whichever figure of the scene ran away."""
    cap = clip_capture("walk", "unity", duration=2.0)
    scene = pipeline.prepare_scene([_shifted(cap, np.array([x, 0.0, 0.0])) for x in (0.0, 2.0)],
                                   cap.frame_start, cap.frame_end)
    dof = int(scene.characters[1].h.root_dofs[0])  # the free joint: nothing damps it
    with pytest.raises(sim.errors.SimulationDiverged) as info:
        scene.advance(100, _Kick(scene.data, dof, 30, 1500.0))
    assert "runaway velocity" in str(info.value)
    assert info.value.frame == pytest.approx(float(scene.ref.frame_of_step(31)))


def test_colliders_loosen_only_the_scene_solver():
    """A world with colliders stops Newton at world.SOLVER_TOLERANCE; a figure alone and figures without
    colliders keep MuJoCo's own 1e-8, so their bakes do not change with the scene's setting."""
    cap = clip_capture("walk", "unity", duration=1.0)
    box = Collider("box", "DYNAMIC", "BOX", size=(0.2, 0.2, 0.2), position=(0.0, -3.0, 0.2), mass=5.0)
    alone = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end)
    pair = pipeline.prepare_scene([character(cap), character(cap)], cap.frame_start, cap.frame_end)
    props = pipeline.prepare_scene([character(cap)], cap.frame_start, cap.frame_end, [box])
    default = mujoco.MjModel.from_xml_string("<mujoco/>").opt.tolerance
    assert alone.model.opt.tolerance == pair.model.opt.tolerance == default
    assert props.model.opt.tolerance == world.SOLVER_TOLERANCE > default
