"""tests/playback_checks.py on a hand-made armature and boxes with known answers, and on a shared clip."""
from __future__ import annotations

import importlib
import time

import bpy
import numpy as np
import playback_checks as pc
import pytest


def _box(name, size, centre, role='STATIC'):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], [],
                     [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    ob.location, ob.scale = centre, size
    ob.stunt_double_collider.role = role
    return ob


def _rig(name, location=(0.0, 0.0, 0.0)):
    """joint_Root (0,0,0)-(0,0,0.5), static; Hips (0,0,1)-(0,0,1.5) under it; UpperArm_R (0,0,1.5)-(0.5,0,1.5)."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    root = arm.edit_bones.new("joint_Root")
    root.head, root.tail = (0.0, 0.0, 0.0), (0.0, 0.0, 0.5)
    hips = arm.edit_bones.new("Hips")
    hips.head, hips.tail, hips.parent = (0.0, 0.0, 1.0), (0.0, 0.0, 1.5), root
    hand = arm.edit_bones.new("UpperArm_R")  # an arm, so END_LENGTH does not cut the end bone
    hand.head, hand.tail, hand.parent = (0.0, 0.0, 1.5), (0.5, 0.0, 1.5), hips
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def _linear(addon, obj):
    action_io = importlib.import_module(addon.__name__ + ".addon.action_io")
    for fc in action_io.iter_fcurves(obj.animation_data.action):
        for kp in fc.keyframe_points:
            kp.interpolation = 'LINEAR'


def _x(frames):
    """The walker's hips x: 0 at frame 1 to 1 m at frame 11, then held."""
    return 0.1 * (np.minimum(np.asarray(frames, dtype=float), 11.0) - 1.0)


def _car_x(frames):
    return 3.0 - 0.26 * (np.minimum(np.asarray(frames, dtype=float), 11.0) - 1.0)


@pytest.fixture
def tiny(addon, empty_file):
    scene = empty_file
    a = _rig("Walker")
    pb = a.pose.bones["Hips"]
    rest = np.array(a.data.bones["Hips"].matrix_local)[:3, :3]
    for f in (1, 11):
        pb.location = tuple(rest.T @ np.array([_x([f])[0], 0.0, 0.0]))
        pb.keyframe_insert("location", frame=f)
    _linear(addon, a)
    b = _rig("Receiver", location=(2.0, 0.0, 0.0))
    wall = _box("Wall", (0.2, 1.0, 2.0), (1.0, 0.0, 1.25))
    post = _box("Post", (0.3, 0.3, 0.4), (0.0, 0.0, 0.2))   # only the (static) container root reaches it
    car = _box("Car", (0.2, 1.0, 2.0), (3.0, 0.0, 1.25), role='KINEMATIC')
    for f in (1, 11):
        car.location = (_car_x([f])[0], 0.0, 1.25)
        car.keyframe_insert("location", frame=f)
    _linear(addon, car)
    scene.frame_set(1)
    frames = np.arange(1, 16)
    return pc.sample(scene, frames, armatures=[a, b], colliders=[wall, post, car], radii=0.05), frames


def _expected_depth(frames, box_x):
    """Capsules of radius 0.05 against a 0.2 m thick box at box_x: the hand spans [x, x + 0.5] at z = 1.5 and
    the hips stand at x from z = 1 to 1.5, both inside the box's height and depth, so the depth is
    0.05 + 0.1 - (distance from box_x to [x, x + 0.5]) when positive."""
    x = _x(frames)
    gap = np.maximum(0.0, np.maximum(box_x - (x + 0.5), x - box_x))
    return np.maximum(0.0, 0.15 - gap)


def test_positions_and_body_of_a_tiny_rig(tiny):
    pb, frames = tiny
    walker = pb.armatures["Walker"]
    assert walker.bone_names == ("joint_Root", "Hips", "UpperArm_R")
    assert walker.body.tolist() == [False, True, True]                    # the static container root is out
    assert pb.armatures["Receiver"].body.tolist() == [False, True, True]  # a still figure keeps its pelvis
    x = _x(frames)
    np.testing.assert_allclose(walker.position("pelvis"), np.column_stack([x, 0 * x, 0 * x + 1.0]), atol=1e-6)
    np.testing.assert_allclose(walker.position("upper_arm_r", "tail"), np.column_stack([x + 0.5, 0 * x, 0 * x + 1.5]),
                               atol=1e-6)
    positions = pc.bone_positions(pb, "Receiver", ("hips", "upper_arm_r"), point="mid")
    np.testing.assert_allclose(positions["hips"], np.tile([2.0, 0.0, 1.25], (len(frames), 1)), atol=1e-6)
    np.testing.assert_allclose(positions["upper_arm_r"], np.tile([2.25, 0.0, 1.5], (len(frames), 1)), atol=1e-6)
    with pytest.raises(KeyError):
        walker.index("foot_l")


def test_static_penetration_known_depths(tiny):
    pb, frames = tiny
    depths = pc.static_penetration(pb, "Walker")
    assert sorted(depths) == ["Post", "Wall"]  # the Kinematic car is not Static
    expected = _expected_depth(frames, 1.0)
    print("wall depth per frame (mm):", np.round(depths["Wall"] * 1000, 1))
    np.testing.assert_allclose(depths["Wall"], expected, atol=1e-6)
    assert expected[4] == pytest.approx(0.05) and expected[0] == 0.0 and expected[-1] == pytest.approx(0.15)
    np.testing.assert_array_equal(depths["Post"], 0.0)
    deepest, where = pc.max_static_penetration(pb, "Walker")
    np.testing.assert_allclose(deepest, expected, atol=1e-6)
    assert where[0] is None and where[-1] in ("Hips -> Wall", "UpperArm_R -> Wall")
    # The container root alone reaches the post: counted, it would be 0.3 m deep in it.
    walker = pb.armatures["Walker"]
    walker.body[:] = True
    np.testing.assert_allclose(pc.static_penetration(pb, "Walker", ["Post"])["Post"], 0.05 + 0.15, atol=1e-6)


def test_contact_with_a_moving_box_and_frames_after_the_keys(tiny):
    pb, frames = tiny
    car = pb.boxes["Car"]
    assert car.role == 'KINEMATIC'
    np.testing.assert_allclose(car.centres[:, 0], _car_x(frames), atol=1e-6)
    np.testing.assert_allclose(car.half, np.tile([0.1, 0.5, 1.0], (len(frames), 1)), atol=1e-6)
    expected = _expected_depth(frames, _car_x(frames))
    np.testing.assert_allclose(pc.penetration(pb.armatures["Walker"], car), expected, atol=1e-6)
    np.testing.assert_array_equal(pc.contact_frames(pb, "Walker", "Car"), [8, 9])
    np.testing.assert_array_equal(pc.contact_frames(pb, "Walker", "Car", depth=0.2), [])
    # The car drives through the still receiver (hips at x = 2, hand to 2.5) on its way.
    cx = _car_x(frames)
    gap = np.maximum(0.0, np.maximum(cx - 2.5, 2.0 - cx))
    np.testing.assert_allclose(pc.penetration(pb.armatures["Receiver"], car), np.maximum(0.0, 0.15 - gap), atol=1e-6)
    np.testing.assert_array_equal(pc.contact_frames(pb, "Receiver", "Car"), [3, 4, 5])


def test_close_frames_between_two_armatures(tiny):
    pb, frames = tiny
    close, dist = pc.close_frames(pb, "Walker", "upper_arm_r", "Receiver", "pelvis", 0.85)
    # The hand's tip (x + 0.5, 0, 1.5) is nearest the receiver's hips segment x = 2, z 1..1.5.
    np.testing.assert_allclose(dist, 1.5 - _x(frames), atol=1e-6)
    np.testing.assert_array_equal(close, np.arange(8, 16))


def test_max_displacement_per_frame(tiny):
    pb, frames = tiny
    step, bone = pc.max_displacement(pb.armatures["Walker"])
    assert step.shape == (len(frames) - 1,)
    np.testing.assert_allclose(step[:10], 0.1, atol=1e-6)   # frames 1 -> 11: 0.1 m a frame
    np.testing.assert_allclose(step[10:], 0.0, atol=1e-9)   # held after the last key
    assert set(bone[:10]) <= {"Hips", "UpperArm_R"}
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    speed = pc.bone_speed(pb.armatures["Walker"], "pelvis", fps)
    np.testing.assert_allclose(speed, np.where(frames[1:] <= 11, 0.1 * fps, 0.0), atol=1e-6)


def test_geometry_against_brute_force():
    rng = np.random.default_rng(7)
    for _ in range(200):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        centre, half = rng.normal(size=3), rng.uniform(0.05, 1.0, size=3)
        a, b = rng.normal(size=3) * 1.5, rng.normal(size=3) * 1.5
        t = np.linspace(0.0, 1.0, 4001)[:, None]
        brute = pc.box_sdf(a + t * (b - a), centre, q, half).min()
        got = float(pc.segment_box_distance(a[None], b[None], centre[None], q[None], half[None])[0])
        assert got <= brute + 1e-9 and got == pytest.approx(brute, abs=2e-3 * np.linalg.norm(b - a))
        # The box's own signed distance: inside is minus the distance to the nearest face.
        assert pc.box_sdf(centre, centre, q, half) == pytest.approx(-half.min())
        c, d = rng.normal(size=3), rng.normal(size=3)
        s = np.linspace(0.0, 1.0, 401)
        pts_p = a + s[:, None] * (b - a)
        pts_q = c + s[:, None] * (d - c)
        grid = np.linalg.norm(pts_p[:, None] - pts_q[None], axis=-1).min()
        assert pc.segment_distance(a, b, c, d) == pytest.approx(grid, abs=0.02) and \
            pc.segment_distance(a, b, c, d) <= grid + 1e-9
    # Degenerate segments: a point against a segment, parallel segments.
    assert pc.segment_distance([0, 0, 0], [0, 0, 0], [1, -1, 0], [1, 1, 0]) == pytest.approx(1.0)
    assert pc.segment_distance([0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 1, 0]) == pytest.approx(np.sqrt(2.0))


def test_bone_names_of_the_shared_rigs():
    bandai = ("joint_Root", "Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L",
              "Hand_L", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "LowerLeg_L", "Foot_L",
              "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
    parts = {"pelvis": "Hips", "head": "Head", "foot_l": "Foot_L", "foot_r": "Foot_R", "hand_l": "Hand_L",
             "hand_r": "Hand_R", "upper_arm_r": "UpperArm_R", "shin_l": "LowerLeg_L", "toe_r": "Toes_R",
             "forearm_l": "LowerArm_L"}
    for part, bone in parts.items():
        assert pc.find_bone(bandai, part) == bone
    cmu = ("Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg",
           "RightLeg", "RightFoot", "LowerBack", "Spine", "Neck", "Head", "LeftShoulder", "LeftArm",
           "LeftForeArm", "LeftHand", "LThumb", "RightHand")
    assert [pc.find_bone(cmu, p) for p in ("pelvis", "foot_l", "foot_r", "hand_l", "hand_r", "head")] == \
        ["Hips", "LeftFoot", "RightFoot", "LeftHand", "RightHand", "Head"]
    assert pc.find_bone(["mixamorig:Hips", "mixamorig:LeftHandThumb1", "mixamorig:LeftHand"], "hand_l") == \
        "mixamorig:LeftHand"
    assert pc.segment_radius("Chest") == pytest.approx(0.10) and pc.segment_radius("Head", 1.4) == \
        pytest.approx(0.095 * 0.8)


def test_capture_walks_through_the_wall_scene(empty_file, shared_data):
    """On the shared walk, the capture (no bake) walks through demo_scenes' wall: a positive control of the
    penetration check on a real rig; its static joint_Root is not counted. Prints the sampling speed."""
    import demo_scenes
    built = demo_scenes.scene_wall(shared_data)
    scene = bpy.context.scene
    frames = np.arange(built.start, built.end + 31)
    t = time.perf_counter()
    pb = pc.sample(scene, frames, armatures=[built.armature], colliders=pc.scene_colliders(scene))
    seconds = time.perf_counter() - t
    walker = pb.armatures[built.armature.name]
    assert not walker.body[walker.bone_names.index("joint_Root")]
    # Blender invented a 118 mm tail for the zero-length Toes_L end joint: the capsule is cut to a toe.
    toe = walker.index("Toes_L")
    height = pc.figure_height(walker.heads, walker.body)
    assert 1.2 < height < 1.8
    assert np.linalg.norm(walker.tails[0, toe] - walker.heads[0, toe]) > 0.1
    np.testing.assert_allclose(np.linalg.norm(walker.ends[:, toe] - walker.heads[:, toe], axis=-1),
                               pc.END_LENGTH["toe"] * height / pc.REFERENCE_HEIGHT, rtol=1e-6)
    depth, where = pc.max_static_penetration(pb, built.armature.name)
    step, _ = pc.max_displacement(walker)
    hips = walker.position("pelvis")
    print(f"sampled {len(frames)} frames in {seconds:.2f} s; capture {depth.max() * 1000:.0f} mm into the wall "
          f"at frame {frames[np.argmax(depth)]} ({where[np.argmax(depth)]}); largest move {step.max() * 1000:.0f} "
          f"mm/frame; hips from y {hips[0, 1]:.2f} to {hips[-1, 1]:.2f} m")
    assert depth.max() > 0.15                    # the capture walks straight through the 2 m wall
    assert depth[0] == 0.0                       # it starts 2.5 m before it
    assert 0.02 < step.max() < 0.2               # a walk, with no jump anywhere (m per frame)


def _one_bone_track(shapes: dict, head, rotation) -> pc.ArmatureTrack:
    head = np.asarray(head, dtype=float)[None, None]
    return pc.ArmatureTrack(name="A", frames=np.array([1]), bone_names=("B",), heads=head, tails=head + 0.1,
                            radii=np.array([0.0]), body=np.array([True]),
                            rotations=np.asarray(rotation, dtype=float)[None, None],
                            shapes={"B": {k: np.asarray(v, dtype=float) for k, v in shapes.items()}})


def test_exact_shapes_known_depths():
    """The bake's own shapes against a 2 x 2 x 2 m box at the origin: a sphere, a capsule and a box
    (turned 45 degrees so a corner leads), each placed to go a known depth in."""
    wall = pc.BoxTrack(name="W", role="STATIC", frames=np.array([1]), centres=np.zeros((1, 3)),
                       axes=np.eye(3)[None], half=np.ones((1, 3)))
    eye = np.eye(3)
    sphere = _one_bone_track({"kind": [2], "size": [0.1, 0, 0], "pos": [0.0, 0.0, 0.5], "quat": [1, 0, 0, 0]},
                             (1.07, 0.0, -0.5), eye)
    assert pc.exact_penetration_by_shape(sphere, wall)[0][1][0] == pytest.approx(0.03, abs=1e-9)
    # A capsule (r 0.05, half-length 0.2) along world x after the bone's 90 degree turn about y, its tip 2 cm in.
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    capsule = _one_bone_track({"kind": [3], "size": [0.05, 0.2, 0], "pos": [0, 0, 0], "quat": [1, 0, 0, 0]},
                              (1.0 + 0.25 - 0.02, 0.3, 0.0), turn)
    assert pc.exact_penetration_by_shape(capsule, wall)[0][1][0] == pytest.approx(0.02, abs=1e-6)
    # A cube of half-size 0.1 turned 45 degrees about z: its leading edge sqrt(2)*0.1 from its centre.
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    spin = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cube = _one_bone_track({"kind": [6], "size": [0.1, 0.1, 0.1], "pos": [0, 0, 0], "quat": [1, 0, 0, 0]},
                           (1.0 + np.sqrt(2) * 0.1 - 0.015, 0.2, 0.3), spin)
    assert pc.exact_penetration_by_shape(cube, wall)[0][1][0] == pytest.approx(0.015, abs=1e-6)
    # A collider's corner into a flat body box: the box's grid misses it, the corners do not.
    plate = _one_bone_track({"kind": [6], "size": [0.5, 0.5, 0.05], "pos": [0, 0, 0], "quat": [1, 0, 0, 0]},
                            (1.0, 1.0, 1.0 + 0.05 - 0.01), eye)
    assert pc.exact_penetration_by_shape(plate, wall)[0][1][0] == pytest.approx(0.01, abs=1e-6)
    clear = _one_bone_track({"kind": [2], "size": [0.1, 0, 0], "pos": [0, 0, 0], "quat": [1, 0, 0, 0]},
                            (1.2, 0.0, 0.0), eye)
    assert pc.exact_penetration_by_shape(clear, wall)[0][1][0] == 0.0


def test_exact_shapes_are_the_runs_own(empty_file, shared_data, run_scene):
    """On a real bake the shapes placed by the played bones are where the run had its geoms."""
    import demo_scenes
    built = demo_scenes.scene_wall(shared_data)
    scene = bpy.context.scene
    character = run_scene(built).sim.characters[0]
    run = character.result()
    frames = np.arange(built.start + 8, built.end - 12)  # past the blend-in, before the recover window
    track = pc.sample(scene, frames, [built.armature]).armatures[built.armature.name]
    pos, rot = run.sample(frames.astype(float))
    names = list(character.h.skeleton.names)
    model = character.model
    worst = 0.0
    for i, kind, size, centre, _ in pc.shape_poses(track):
        b = names.index(track.bone_names[i])
        body = int(character.h.body_ids[b])
        local = [g for g in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body])
                 if model.geom_contype[g] or model.geom_conaffinity[g]]
        expected = [pos[:, b] + rot[:, b] @ model.geom_pos[g] for g in local]
        worst = max(worst, min(float(np.abs(centre - e).max()) for e in expected))
    print(f"bake's shapes as played against the run's geoms: {worst * 1000:.2f} mm at most")
    assert worst <= 0.002
