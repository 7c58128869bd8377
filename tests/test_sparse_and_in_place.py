"""Sparse actions and in-place loops (issue 11).

A sparse action keys only some bones; the rest keep the pose Blender showed before the run, also once the
result sits on the NLA (Blender would otherwise drop them to their defaults around and under it). An
in-place game loop (feet cycling, root put) is simulated on a moving floor and still tracks."""
from __future__ import annotations

import re

import bpy
import numpy as np
import synth_bvh
from blend_helpers import bone_heads, import_bvh


def walk_clip(tmp_path, in_place=False, duration=3.0):
    clip = synth_bvh.generate(motion="walk", duration=duration, fps=30, naming="mixamo")
    if in_place:  # a game loop: the root's horizontal channels (BVH is Y-up: X and Z) held at the start
        root = clip.channels[0]
        for axis in ("Xposition", "Zposition"):
            k = root.index(axis)
            clip.frames[:, k] = clip.frames[0, k]
    path = tmp_path / f"walk{'_in_place' if in_place else ''}.bvh"
    synth_bvh.write_bvh(clip, path)
    return path


def drop_keys(addon, action, pattern: str) -> list[str]:
    io = addon.addon.action_io
    doomed = [fc for fc in io.iter_fcurves(action) if re.search(pattern, fc.data_path)]
    names = sorted({fc.data_path for fc in doomed})
    if hasattr(action, "layers") and action.layers:
        fcurves = action.layers[0].strips[0].channelbags[0].fcurves
    else:
        fcurves = action.fcurves
    for fc in doomed:
        fcurves.remove(fc)
    return names


def test_sparse_action_keeps_the_unkeyed_pose(empty_file, tmp_path, addon):
    obj = import_bvh(walk_clip(tmp_path), 1.0)
    action = obj.animation_data.action
    dropped = drop_keys(addon, action, r'"mixamorig:Left(Arm|ForeArm)"')
    assert len(dropped) == 2
    arm = obj.pose.bones["mixamorig:LeftArm"]
    arm.rotation_euler = (0.0, 0.0, -1.1)  # the importer's pose for a bone the action leaves alone
    fingerprint = addon.addon.action_io.action_fingerprint(action)
    frames = np.arange(1, 90)
    before = bone_heads(obj, frames)
    start, end = 20, 60
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    after = bone_heads(obj, frames)
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    err = np.linalg.norm(after - before, axis=2).max(axis=1)
    outside = (frames < start) | (frames > end)
    windows = ((frames >= start) & (frames < start + strip.blend_in)) | \
              ((frames > end - strip.blend_out) & (frames <= end))
    hand = obj.pose.bones.find("mixamorig:LeftHand")
    hand_err = np.linalg.norm(after[:, hand] - before[:, hand], axis=1)
    print(f"sparse action: outside the range max {err[outside].max() * 1000:.2f} mm, in the blend windows max "
          f"{err[windows].max() * 1000:.1f} mm, left hand inside max {hand_err[~outside].max() * 1000:.1f} mm")
    assert err[outside].max() < 1e-4        # the unkeyed arm stays where the importer put it
    assert err[windows].max() < 0.06
    assert hand_err[~outside].max() < 0.06
    assert addon.addon.action_io.action_fingerprint(action) == fingerprint  # the capture is not edited
    assert bpy.ops.stunt_double.clear() == {"FINISHED"}
    assert "Stunt Double Held" not in obj.animation_data.nla_tracks
    np.testing.assert_allclose(bone_heads(obj, frames[::10]), before[::10], atol=1e-5)


def test_in_place_loop_tracks_on_a_moving_floor(empty_file, tmp_path, addon):
    obj = import_bvh(walk_clip(tmp_path, in_place=True), 1.0)
    start, end = 2, 85
    frames = np.arange(start, end + 1)
    before = bone_heads(obj, frames)
    root = obj.pose.bones.find("mixamorig:Hips")
    assert np.ptp(before[:, root, :2], axis=0).max() < 0.1  # the loop does stay put
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    after = bone_heads(obj, frames)
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    inside = (frames >= start + strip.blend_in) & (frames <= end - strip.blend_out)
    deform = [i for i, b in enumerate(obj.data.bones) if b.use_deform]
    err = np.linalg.norm(after[:, deform] - before[:, deform], axis=2)[inside]
    notes = obj.stunt_double.last_notes
    print(f"in-place walk: mean {err.mean() * 1000:.2f} mm, max {err.max() * 1000:.1f} mm; {notes}")
    assert "in-place loop" in notes and "moving" in notes
    assert err.mean() <= 0.010
    assert err.max() <= 0.060


def test_travelling_walk_is_not_taken_for_a_loop(empty_file, tmp_path, addon):
    obj = import_bvh(walk_clip(tmp_path), 1.0)
    assert bpy.ops.stunt_double.simulate_range(frame_start=2, frame_end=85) == {"FINISHED"}
    assert "in-place" not in obj.stunt_double.last_notes
