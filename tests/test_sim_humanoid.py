"""sim/humanoid.py: the MuJoCo model built from a skeleton (mass, collisions, floor, MJCF, validation)."""
from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from sim_fixtures import (NAMINGS, Y_UP_TO_Z_UP, capture_from_clip, clip_capture, errors, humanoid,
                          kinematic_replay_error, prepare, reference, set_reference_pose, sim, synth_bvh)

# de Leva (1996) male segment masses, percent of body mass (per side for the limbs).
DE_LEVA = {
    "thigh": 14.16, "shank": 4.33, "foot": 1.37, "upper_arm": 2.71, "forearm": 1.62, "hand": 0.61,
    "head_neck": 6.94, "trunk": 43.46,
}
SEGMENT_GROUP = {
    "thigh": "thigh", "shin": "shank", "foot": "foot", "toe": "foot", "upper_arm": "upper_arm",
    "forearm": "forearm", "hand": "hand", "finger": "hand", "head": "head_neck", "neck": "head_neck",
    "pelvis": "trunk", "spine": "trunk", "chest": "trunk", "clavicle": "trunk", "other": "trunk",
}
PAIRED = {"thigh", "shank", "foot", "upper_arm", "forearm", "hand"}


@pytest.fixture(scope="module")
def walk_sim():
    return prepare(clip_capture("walk", "unity"))


def _mass_percent_by_role(s) -> dict[str, float]:
    """Percent of body mass per de Leva group, from the canonical synth roles (not from the model's own labels)."""
    role_group = {
        "hips": "trunk", "spine": "trunk", "chest": "trunk", "upper_chest": "trunk", "neck": "head_neck",
        "head": "head_neck", "shoulder": "trunk", "upper_arm": "upper_arm", "lower_arm": "forearm", "hand": "hand",
        "upper_leg": "thigh", "lower_leg": "shank", "foot": "foot", "toes": "foot",
    }
    out: dict[str, float] = {}
    for role, m in zip(synth_bvh.ROLES, s.h.masses):
        side, _, part = role.partition("_")
        key = role_group[part] + "_" + side[0] if side in ("left", "right") else role_group[role]
        out[key] = out.get(key, 0.0) + 100.0 * m / s.settings.body_mass
    return out


@pytest.mark.parametrize("body_mass", [70.0, 52.5, 110.0])
def test_masses_sum_to_body_mass(body_mass):
    s = prepare(clip_capture("walk", "unity"), body_mass=body_mass)
    assert s.h.total_mass == pytest.approx(body_mass, rel=1e-9)
    root_body = s.h.body_ids[0]
    assert s.model.body_subtreemass[root_body] == pytest.approx(body_mass, rel=1e-6)
    assert np.all(s.h.masses > 0)


def _check_de_leva(s, naming):
    pct = _mass_percent_by_role(s)
    problems = []
    for group, expected in DE_LEVA.items():
        keys = [f"{group}_l", f"{group}_r"] if group in PAIRED else [group]
        for key in keys:
            got = pct.get(key, 0.0)
            # Within 10 % of the table value, or 0.3 percentage points for the small segments.
            if abs(got - expected) > max(0.1 * expected, 0.3):
                problems.append(f"{key}: {got:.2f} % (de Leva {expected} %)")
    assert not problems, f"{naming}: " + "; ".join(problems)


@pytest.mark.parametrize("naming", [n for n in NAMINGS if n != "unknown"])
def test_mass_fractions_de_leva(naming):
    _check_de_leva(prepare(clip_capture("walk", naming)), naming)


def test_mass_fractions_de_leva_unknown_naming():
    _check_de_leva(prepare(clip_capture("walk", "unknown")), "unknown")


def test_no_self_collision(walk_sim):
    s = walk_sim
    m = s.model
    floor = s.h.floor_geom
    body_geoms = [g for g in range(m.ngeom) if g != floor]
    # Static: no pair of the humanoid's own geoms passes MuJoCo's contype/conaffinity test.
    for a, b in itertools.combinations(body_geoms, 2):
        assert not ((m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a])), \
            (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, a), mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, b))
    # ... while every one of them can touch the floor.
    for g in body_geoms:
        assert (m.geom_contype[g] & m.geom_conaffinity[floor]) or (m.geom_contype[floor] & m.geom_conaffinity[g])

    # Dynamic: posed along the clips, the contacts MuJoCo finds all involve the floor. The same poses with
    # collisions forced on between all geoms do overlap (the trunk capsules, shoulders, neck), so the
    # check would see a self-collision if the bits allowed one.
    def self_pairs(s, model, data, steps):
        pairs = set()
        for k in steps:
            set_reference_pose(s, k)
            data.qpos[:] = s.data.qpos
            mujoco.mj_forward(model, data)
            for c in data.contact[: data.ncon]:
                if floor not in (c.geom1, c.geom2):
                    pairs.add((int(c.geom1), int(c.geom2)))
        return pairs

    for motion in ("walk", "run", "jump"):
        sm = s if motion == "walk" else prepare(clip_capture(motion, "unity"))
        steps = range(0, sm.ref.steps + 1, 5)
        assert self_pairs(sm, sm.model, mujoco.MjData(sm.model), steps) == set(), motion
        forced = mujoco.MjModel.from_xml_string(sm.h.to_xml())
        forced.geom_contype[:] = 1
        forced.geom_conaffinity[:] = 1
        forced.body_contype[:] = 1
        forced.body_conaffinity[:] = 1
        assert len(self_pairs(sm, forced, mujoco.MjData(forced), steps[:5])) > 0, "sensitivity check"


def _lowest_point(model, data, g) -> float:
    """Independent of stance.geom_bottoms: corners of boxes, end spheres of capsules."""
    pos = data.geom_xpos[g]
    R = data.geom_xmat[g].reshape(3, 3)
    size = model.geom_size[g]
    kind = model.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        corners = np.array(list(itertools.product(*[(-s, s) for s in size])))
        return float((pos + corners @ R.T)[:, 2].min())
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        ends = pos + np.outer([-1, 1], R[:, 2] * size[1])
        return float(ends[:, 2].min() - size[0])
    return float(pos[2] - size[0])


@pytest.mark.parametrize("motion", ["walk", "jump"])
def test_floor_where_the_captured_feet_stand(motion, walk_sim):
    """The floor lies at the captured stance soles (not at the lowest point a foot ever reaches, which leaves
    standing feet hovering), and alone on it the floor follows the stance height step by step."""
    s = walk_sim if motion == "walk" else prepare(clip_capture(motion, "unity"))
    m, d = s.model, s.data
    foot_bones = {int(s.h.body_ids[i]) for i, p in enumerate(s.h.parts) if p.segment in ("foot", "toe")}
    assert len(foot_bones) == 4
    foot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in foot_bones]
    assert sorted(foot_geoms) == sorted(s.h.foot_geoms.tolist())
    soles = np.empty((s.ref.steps + 1, len(s.h.foot_geoms)))
    for k in range(s.ref.steps + 1):
        set_reference_pose(s, k)
        soles[k] = [_lowest_point(m, d, int(g)) for g in s.h.foot_geoms]
    stance = s.stance.stance
    assert stance.any(axis=1).mean() > 0.5 if motion == "walk" else stance.any()
    standing = soles[stance] - s.floor_heights[np.nonzero(stance)[0]]
    print(f"{motion}: stance on {stance.any(axis=1).mean() * 100:.0f} % of steps; stance soles "
          f"{np.median(standing) * 1000:.1f} mm (median) off the floor, lowest sole "
          f"{(soles.min() - s.h.floor_height) * 1000:.1f} mm")
    assert np.abs(np.median(standing)) < 0.005
    assert np.percentile(np.abs(standing), 90) < 0.02
    assert s.h.floor_mocap >= 0  # alone: the floor is a mocap body that follows the stance height
    # The synth feet stand on BVH y = 0; the model's soles may reach a little lower but not much.
    assert abs(s.h.floor_height) < 0.03


def test_mjcf_round_trip(walk_sim, tmp_path):
    s = walk_sim
    path = tmp_path / "stunt_double.xml"
    path.write_text(s.h.to_xml())
    loaded = mujoco.MjModel.from_xml_path(str(path))
    m = s.model
    for attr in ("nbody", "njnt", "ngeom", "nq", "nv", "nu", "nmocap"):
        assert getattr(loaded, attr) == getattr(m, attr), attr
    np.testing.assert_allclose(loaded.body_mass, m.body_mass, rtol=1e-6)
    np.testing.assert_allclose(loaded.geom_size, m.geom_size, atol=1e-6)  # MJCF keeps ~7 digits
    np.testing.assert_array_equal(loaded.jnt_type, m.jnt_type)
    assert loaded.geom_pos[s.h.floor_geom][2] == pytest.approx(s.h.floor_height, abs=1e-6)


def test_model_structure(walk_sim):
    s = walk_sim
    m, h = s.model, s.h
    n = len(h.skeleton)
    assert len(h.body_ids) == n and len(set(h.body_ids.tolist())) == n
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert np.all(m.jnt_type[h.joint_ids] == mujoco.mjtJoint.mjJNT_BALL)
    assert m.nq == 7 + 4 * (n - 1) and m.nv == 6 + 3 * (n - 1)
    assert m.nu == 6 and m.nmocap == 2  # the root's target and the floor that follows the stance
    assert m.opt.timestep == pytest.approx(s.settings.control_dt / s.settings.substeps)
    # Bodies follow the skeleton's tree.
    for i in range(1, n):
        assert m.body_parentid[h.body_ids[i]] == h.body_ids[h.skeleton.parents[i]]
    assert 1.6 < h.figure_height < 2.0


def test_implausible_height_raises_with_scale_hint():
    clip = synth_bvh.generate("walk", duration=1.0, naming="unity", units=100.0)
    cap = capture_from_clip(clip, scale=1.0)   # centimetres read as metres: a 175 m figure
    with pytest.raises(errors.InvalidSkeleton, match="Scale") as info:
        prepare(cap)
    assert "0.01" in str(info.value)
    # The same clip at the right scale is fine.
    prepare(capture_from_clip(clip, scale=0.01))


def test_tiny_figure_raises():
    clip = synth_bvh.generate("idle", duration=1.0, naming="unity")
    with pytest.raises(errors.InvalidSkeleton, match="Scale the armature up"):
        prepare(capture_from_clip(clip, scale=0.05))


def test_zero_length_bone_raises_naming_it():
    cap = clip_capture("walk", "unity", duration=1.0)
    sk = cap.skeleton
    i = sk.index["Hand_L"]
    tails = sk.tails.copy()
    tails[i] = sk.heads[i]
    bad = sim.Skeleton(names=sk.names, parents=sk.parents, heads=sk.heads, tails=tails,
                       rest_rotations=sk.rest_rotations)
    with pytest.raises(errors.InvalidSkeleton, match="Hand_L") as info:
        prepare(cap.__class__(bad, *cap.args()[1:]))
    assert "Hand_R" not in str(info.value)


@pytest.mark.parametrize("change", ["parent_after_child", "two_roots", "shape"])
def test_skeleton_validation(change):
    sk = clip_capture("walk", "unity", duration=1.0).skeleton
    parents, heads = sk.parents.copy(), sk.heads
    if change == "parent_after_child":
        parents[3] = 5
    elif change == "two_roots":
        parents[14] = -1
    else:
        heads = heads[:-1]
    with pytest.raises(errors.InvalidSkeleton):
        sim.Skeleton(names=sk.names, parents=parents, heads=heads, tails=sk.tails, rest_rotations=sk.rest_rotations)


def test_humanoid_needs_two_bones():
    sk = clip_capture("walk", "unity", duration=1.0).skeleton.subset([0])
    F = 5
    with pytest.raises(errors.InvalidSkeleton, match="two"):
        humanoid.build_humanoid(sk, np.broadcast_to(sk.rest_rotations, (F, 1, 3, 3)),
                                np.broadcast_to(sk.heads, (F, 1, 3)), np.zeros((F, 0, 4)), np.zeros((F, 7)))


# -- the capture fixture itself (if these fail, the other tests measure the fixture, not the sim) ------

@pytest.mark.parametrize("naming", NAMINGS)
def test_fixture_matches_bvh_forward_kinematics(naming):
    cap = clip_capture("run", naming)
    fk = synth_bvh.forward_kinematics(cap.clip)
    joints = np.stack([fk[n] for n in cap.clip.names], axis=1)
    np.testing.assert_allclose(cap.world_heads, joints @ Y_UP_TO_Z_UP.T, atol=1e-12)
    # Each bone's +Y runs from its head to its tail in every frame (tail = first child or end site).
    sk = cap.skeleton
    y = cap.world_rot[:, :, :, 1]
    for i in range(len(sk)):
        kids = sk.children(i)
        tail = (cap.world_heads[:, kids[0]] if kids else
                fk[f"{sk.names[i]}_end"] @ Y_UP_TO_Z_UP.T)
        np.testing.assert_allclose(cap.world_heads[:, i] + sk.lengths[i] * y[:, i], tail, atol=1e-9)
    # Rotations are proper and the rest frames too.
    np.testing.assert_allclose(np.linalg.det(cap.world_rot), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(sk.rest_rotations), 1.0, atol=1e-12)


@pytest.mark.parametrize("naming,motion", [("unity", "walk"), ("unknown", "run"), ("rigify", "jump"),
                                           ("mixamo", "idle")])
def test_kinematic_replay(naming, motion):
    """The model posed at the reference puts every bone head on the capture: exactly at sample-aligned steps,
    within interpolation (slerp vs lerp) in between."""
    s = prepare(clip_capture(motion, naming))
    err = kinematic_replay_error(s)
    assert err[::10].max() < 1e-9      # 100 Hz steps 0, 10, 20 ... are the 30 fps samples 0, 3, 6 ...
    assert err.mean() < 1.5e-3
    assert err.max() < 0.03


def test_soles_along_matches_a_per_row_reading(walk_sim):
    """stance.soles_along and geom_bottoms_along copy spans of geoms and bodies per row; the same numbers as reading
    just the geoms and bodies asked about, row by row (feet in any order, bodies a subset)."""
    s = walk_sim
    m = s.model
    rows = np.repeat(m.qpos0[None], 40, axis=0)
    rows[:, s.h.root_qpos] = np.concatenate([s.ref.root_pos[:40], s.ref.root_quat[:40]], axis=1)
    rows[:, s.h.joint_qpos] = s.ref.joint_quats[:40]
    for feet, bodies in [(np.asarray(s.h.foot_geoms, dtype=int), np.asarray(s.h.body_ids, dtype=int)),
                         (np.asarray(s.h.foot_geoms, dtype=int)[::-1], np.asarray(s.h.body_ids, dtype=int)[[3, 0, 7]])]:
        _check_soles_along(m, rows, feet, bodies)


def _check_soles_along(m, rows, feet, bodies):
    d = mujoco.MjData(m)
    centres, bottoms, xy = [], [], []
    for q in rows:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        centres.append(d.geom_xpos[feet].copy())
        bottoms.append(sim.stance.geom_bottoms(m, d, feet))
        xy.append(d.xipos[bodies, :2].copy())
    mass = m.body_mass[bodies]
    sole, got_xy, com = sim.stance.soles_along(m, rows, feet, bodies)
    np.testing.assert_allclose(sole, np.array(bottoms), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got_xy, np.array(centres)[..., :2])
    np.testing.assert_array_equal(com, np.matmul(mass, np.array(xy)) / mass.sum())
    np.testing.assert_array_equal(sim.stance.geom_bottoms_along(m, rows, feet), sole)
    empty = sim.stance.soles_along(m, rows, np.zeros(0, dtype=int), bodies)
    assert empty[0].shape == (40, 0) and empty[1].shape == (40, 0, 2)


def test_the_build_hands_over_its_zeroed_joints_and_height(walk_sim):
    """prepare takes the build's own product ``conj(zero) * joint_quats`` and the height it measured: bit for bit
    what the reference re-zeroed anew and a build measuring its own height give."""
    cap = clip_capture("walk", "unity")
    s = walk_sim
    base = reference.Reference.from_samples(*cap.args(), dt=s.h.control_dt)
    anew = base.with_joint_zero(s.h.joint_zero)
    np.testing.assert_array_equal(s.ref.joint_quats, anew.joint_quats)
    np.testing.assert_array_equal(s.h.zeroed_joint_quats, anew.joint_quats)
    with pytest.raises(ValueError):
        base.with_joint_zero(s.h.joint_zero, anew.joint_quats[1:])
    inp = humanoid.CharacterModelInput(cap.skeleton, base.world_rot, base.world_heads, base.joint_quats,
                                       np.concatenate([base.root_pos, base.root_quat], axis=1))
    measured = humanoid.build_scene([inp], control_dt=s.h.control_dt, substeps=s.h.substeps)[0][0]
    assert measured.figure_height == s.h.figure_height
    assert measured.to_xml() == s.h.to_xml()
