"""The stunt scene through the installed add-on (issue 4, Must show): the scenes of
tools/demo_scenes.py are built from the shared Bandai clips, Simulate Range runs on
the active armature and the checks read what Blender now plays (the bakes), plus
the per-step contact record of the run (``job.contacts`` of the finished job, from the ``run_scene`` fixture).
"""
from __future__ import annotations

import importlib
import math

import bpy
import demo_scenes
import numpy as np
import pytest
from blend_helpers import bone_heads, clip_range, import_bvh, simulate_built


simulate = simulate_built


def bone_track(obj, bone: str, frames) -> np.ndarray:
    """World head of ``bone`` at ``frames`` as Blender evaluates it, (F, 3)."""
    return bone_heads(obj, frames)[:, obj.pose.bones.find(bone)]


def object_rotations(obj, frames) -> list:
    scene = bpy.context.scene
    keep = scene.frame_current
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append(obj.matrix_world.to_quaternion())
    scene.frame_set(keep)
    return out


def captured(obj, bone: str, frames) -> np.ndarray:
    """The same bone with our own bake muted: the capture."""
    track = obj.animation_data.nla_tracks.get("Stunt Double")
    if track is not None:
        track.mute = True
    try:
        return bone_track(obj, bone, frames)
    finally:
        if track is not None:
            track.mute = False


def test_obstacle_is_not_crossed(empty_file, shared_data, run_scene):
    """(a) The capture walks through the box; the double never sinks into it by more than 1 cm."""
    built = demo_scenes.scene_obstacle(shared_data)
    frames = np.arange(built.start, built.end + 1)
    box = built.props["Obstacle"]
    lo = np.array(box.location) - np.array(box.scale) / 2
    hi = np.array(box.location) + np.array(box.scale) / 2
    cap = bone_heads(built.armature, frames)
    inside = np.all((cap > lo) & (cap < hi), axis=2).any()
    job = run_scene(built)
    contacts = int(job.contacts.static_contacts.sum())
    print(f"obstacle: capture inside the box: {bool(inside)}; {contacts} figure-box contact-steps, deepest "
          f"{job.contacts.penetration.max() * 1000:.1f} mm over {len(job.contacts.penetration)} steps")
    assert inside
    assert contacts > 0
    assert job.contacts.penetration.max() <= 0.010
    meta = built.armature.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]
    assert meta["static_penetration_max_mm"] <= 10.0


def test_limp_figure_collapses_against_a_wall(empty_file, shared_data, addon, run_scene):
    """(b) joint_strength keyed to 0 from the first wall contact: the root ends under 0.4 m."""
    built = demo_scenes.scene_wall(shared_data)
    obj = built.armature
    obj.stunt_double.recover_frames = 0.0
    obj.stunt_double.blend_out = 0.0
    job = run_scene(built)
    contact = job.frame_of(job.contacts.first_contact["Wall"])
    props = obj.stunt_double
    props.joint_strength = 1.0
    props.keyframe_insert("joint_strength", frame=built.start)
    props.joint_strength = 0.0
    props.keyframe_insert("joint_strength", frame=math.floor(contact))
    action_io = importlib.import_module(addon.__name__ + ".addon.action_io")
    for fc in action_io.iter_fcurves(obj.animation_data.action):
        if fc.data_path == "stunt_double.joint_strength":
            for kp in fc.keyframe_points:
                kp.interpolation = 'CONSTANT'  # full strength up to the contact, limp from it on
    simulate(built)
    meta = obj.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]
    z = bone_track(obj, "Hips", [built.end])[0, 2] - meta["floor_height"]
    print(f"limp from the wall contact at frame {contact:.1f}: root height {z:.2f} m at frame {built.end}")
    assert z < 0.4


def test_dynamic_obstacle_topples(empty_file, shared_data):
    """(c) The post topples (> 45 deg, baked on its own track) and the figure's baked root departs > 0.3 m."""
    built = demo_scenes.scene_topple(shared_data)
    post, obj = built.props["Post"], built.armature
    frames = np.arange(built.start, built.end + 1)
    before = bone_track(obj, "Hips", frames)
    simulate(built)
    q = object_rotations(post, [built.start, built.end])
    tilt = math.degrees(q[0].rotation_difference(q[1]).angle)
    after = bone_track(obj, "Hips", frames)
    departs = float(np.linalg.norm(after - before, axis=1).max())
    track = post.animation_data.nla_tracks["Stunt Double"]
    print(f"topple: 15 kg post turned {tilt:.0f} deg by frame {built.end}; baked root departs {departs:.2f} m")
    assert tilt > 45.0
    assert departs > 0.3
    assert track.strips[0].action["stunt_double"]["scene_run"]
    # Clear on the figure removes the prop's bake too, and the post is back where it stood.
    assert bpy.ops.stunt_double.clear() == {'FINISHED'}
    assert post.animation_data.nla_tracks.get("Stunt Double") is None
    q = object_rotations(post, [built.end])
    assert math.degrees(q[0].rotation_difference(post.matrix_basis.to_quaternion()).angle) < 1e-3


def test_kick_scales_with_impact_scale(empty_file, shared_data, run_scene):
    """(d) The receiver's head is thrown further as its impact scale goes 0.5 -> 1 -> 2."""
    built = demo_scenes.scene_kick(shared_data)
    receiver = built.others[0]
    frames = np.arange(built.start, built.end + 1)
    cap = captured(receiver, "Head", frames)
    out = {}
    for scale in (0.5, 1.0, 2.0):
        receiver.stunt_double.impact_scale = scale
        job = run_scene(built)
        assert job.contacts.first_figure_contact is not None, "the kick never reached the receiver"
        head = bone_track(receiver, "Head", frames)
        out[scale] = float(np.linalg.norm(head - cap, axis=1).max())
        hit = job.frame_of(job.contacts.first_figure_contact)
        print(f"kick, receiver impact scale {scale:g}: foot meets the receiver at frame {hit:.1f}, head "
              f"displaced up to {out[scale] * 1000:.0f} mm")
    assert out[0.5] < out[1.0] < out[2.0]


def test_car_throws_the_walker(empty_file, shared_data, run_scene):
    """(e) A 10 m/s kinematic box: the root moves > 1 m along +X within 1 s of contact."""
    built = demo_scenes.scene_car(shared_data)
    job = run_scene(built)
    fps = job.sim.ref.fps
    contact = job.frame_of(job.contacts.first_contact["Car"])
    f0 = int(math.floor(contact))
    f1 = min(built.end, f0 + int(round(fps)))
    hips = bone_track(built.armature, "Hips", [f0, f1])
    moved = float(hips[1, 0] - hips[0, 0])
    print(f"car: contact at frame {contact:.1f}; root moves {moved:.2f} m along the car in {(f1 - f0) / fps:.2f} s")
    assert moved > 1.0


def test_hand_hit_does_not_tunnel(empty_file, shared_data, run_scene):
    """100 N*s on the walker's hand, straight at a static wall beside it: the hand never gets through."""
    built = demo_scenes.scene_tunnel(shared_data)
    axis, sign, wall = built.info["axis"], built.info["sign"], built.info["wall"]
    job = run_scene(built)
    hand = bone_track(built.armature, "Hand_R", np.arange(built.start, built.end + 1))[:, axis]
    thickness = built.info["thickness"]
    far_face = wall + sign * thickness / 2
    beyond = (hand - far_face) * sign > 0
    print(f"hand hit 100 N*s: touches the panel at frame {job.frame_of(job.contacts.first_contact['HandWall']):.1f}, "
          f"deepest {job.contacts.penetration.max() * 1000:.1f} mm, hand beyond the panel on {int(beyond.sum())} frames")
    assert "HandWall" in job.contacts.first_contact
    assert abs(job.frame_of(job.contacts.first_contact["HandWall"]) - built.info["frame"]) < 3  # the hit drove it there
    assert not beyond.any()
    assert job.contacts.penetration.max() < thickness / 2


def test_a_figure_alone_stands_on_the_scene_ground(empty_file, shared_data, addon):
    """One job for one figure or many: the scene's Ground setting holds for a figure alone too. The walk,
    lifted 0.3 m off Blender's ground, walks on its own capture floor by default; with Ground at Z = 0 it
    drops onto Blender's ground."""
    runner = importlib.import_module(addon.__name__ + ".addon.runner")
    heights = {}
    for ground in ("CAPTURE", "ZERO"):
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.context.scene.stunt_double_scene.ground = ground
        obj = import_bvh(shared_data / demo_scenes.WALK)
        obj.location.z = 0.3
        start, end = clip_range(obj)
        end = min(end, start + 60)
        job, _ = runner.run(bpy.context.scene, obj, start, end, runner.settings_from_props(obj.stunt_double),
                            report=lambda _message: None)
        assert not job.is_scene  # no collider, no other figure: no contact record is kept
        meta = obj.animation_data.nla_tracks["Stunt Double"].strips[0].action["stunt_double"]
        pelvis = bone_track(obj, "Hips", [end])[0, 2]
        heights[ground] = (float(meta["floor_height"]), float(pelvis))
        print(f"ground {ground}: floor {heights[ground][0]:.3f} m, pelvis at the end {heights[ground][1]:.3f} m")
    assert 0.25 <= heights["CAPTURE"][0] <= 0.35
    assert heights["ZERO"][0] == 0.0
    assert heights["CAPTURE"][1] - heights["ZERO"][1] >= 0.2


@pytest.mark.parametrize("name", ["obstacle", "kick", "topple"])
def test_contact_record_matches_the_contacts(empty_file, shared_data, addon, run_scene, monkeypatch, name):
    """The contact record, step by step, is what the step's contacts say: figure-Static contacts and their
    depth, contacts between two figures, and the step each collider was first touched."""
    stunt_scene = importlib.import_module(addon.__name__ + ".addon.stunt_scene")
    read = stunt_scene.ContactLog._read
    wrong, firsts = [], {}

    def checked(log, k):
        read(log, k)
        d = log.world.data
        geoms = d.contact.geom[:d.ncon]
        own = log.owner[geoms]
        figure = own >= 0
        stat = log.static_geom[geoms]
        hit = (figure[:, 0] & stat[:, 1]) | (figure[:, 1] & stat[:, 0])
        depth = max(0.0, -float(d.contact.dist[:d.ncon][hit].min())) if hit.any() else 0.0
        pair = figure[:, 0] & figure[:, 1] & (own[:, 0] != own[:, 1])
        if (log.static_contacts[k], log.penetration[k], log.figure_contacts[k]) != (hit.sum(), depth, pair.sum()):
            wrong.append(k)
        for g in geoms[figure.any(axis=1)].ravel().tolist():
            if g in log.collider_of:
                firsts.setdefault(log.collider_of[g], k)
        if pair.any():
            firsts.setdefault(None, k)

    monkeypatch.setattr(stunt_scene.ContactLog, "_read", checked)
    built = getattr(demo_scenes, "scene_" + name)(shared_data)
    job = run_scene(built)
    figure_first = firsts.pop(None, None)
    print(f"{name}: first contacts {firsts}, first figure contact {figure_first}, "
          f"{int(job.contacts.static_contacts.sum())} figure-static and {int(job.contacts.figure_contacts.sum())} "
          f"figure-figure contact-steps")
    assert not wrong, f"the record differs from the contacts at steps {wrong[:10]}"
    assert job.contacts.first_contact == firsts
    assert job.contacts.first_figure_contact == figure_first
    assert firsts or figure_first is not None  # the scene's figures do touch something
