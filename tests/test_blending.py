"""The bake blends into and out of the capture, and the capture itself is never touched."""
from __future__ import annotations

import importlib

import bpy
import numpy as np
import pytest
import synth_bvh
from blend_helpers import bone_heads, census, import_bvh


@pytest.fixture
def walk(empty_file, tmp_path):
    path = tmp_path / "walk.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=4.0, fps=24, naming="unity"), path)
    return import_bvh(path, 1.0)


def fingerprint(addon, action) -> str:
    return addon.addon.action_io.action_fingerprint(action)


def test_outside_range_is_original_and_ends_blend(walk, addon):
    obj = walk
    capture = obj.animation_data.action
    fp = fingerprint(addon, capture)
    start, end = 20, 80
    obj.stunt_double.blend_in = 6
    obj.stunt_double.blend_out = 8
    frames = np.arange(1, 97)
    before = bone_heads(obj, frames)
    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}
    after = bone_heads(obj, frames)
    outside = (frames < start) | (frames > end)
    assert np.abs(after[outside] - before[outside]).max() < 1e-6
    # Inside the range the simulation plays (it differs, a little, from the capture).
    assert np.abs(after[(frames > start + 6) & (frames < end - 8)] - before[(frames > start + 6) & (frames < end - 8)]).max() > 1e-5
    step_after = np.linalg.norm(np.diff(after, axis=0), axis=2).max(axis=1)
    step_before = np.linalg.norm(np.diff(before, axis=0), axis=2).max(axis=1)
    for lo, hi in ((start - 2, start + 8), (end - 10, end + 2)):
        w = (frames[:-1] >= lo) & (frames[:-1] <= hi)
        print(f"frames {lo}-{hi}: largest per-frame bone move {step_after[w].max() * 1000:.1f} mm baked, "
              f"{step_before[w].max() * 1000:.1f} mm captured")
        assert step_after[w].max() <= step_before[w].max() + 0.002
    assert fingerprint(addon, capture) == fp
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    assert (strip.frame_start, strip.frame_end, strip.blend_in, strip.blend_out) == (start, end, 6, 8)

    assert bpy.ops.stunt_double.clear() == {"FINISHED"}
    assert obj.animation_data.action == capture
    assert fingerprint(addon, capture) == fp
    assert np.abs(bone_heads(obj, frames) - before).max() < 1e-9


def test_resimulate_replaces_previous_result(walk, addon):
    obj = walk
    for strength in (1.0, 0.5):
        obj.stunt_double.joint_strength = strength
        assert bpy.ops.stunt_double.simulate_range(frame_start=10, frame_end=50) == {"FINISHED"}
    tracks = [t.name for t in obj.animation_data.nla_tracks]
    baked = [a for a in bpy.data.actions if a.get("stunt_double")]
    assert tracks.count("Stunt Double") == 1
    assert len(baked) == 1
    assert baked[0]["stunt_double"]["settings"]["joint_strength"] == 0.5
    # The second run tracked the capture, not the first bake.
    assert obj.animation_data.nla_tracks["Stunt Double"].strips[0].action == baked[0]


def test_cancelled_job_leaves_scene_exactly(walk, addon):
    obj = walk
    bpy.ops.stunt_double.simulate_range(frame_start=10, frame_end=50)
    before = census()
    frame = bpy.context.scene.frame_current
    runner = importlib.import_module(addon.__name__ + ".addon.runner")
    job = runner.SimulationJob(bpy.context.scene, obj, 5, 90, runner.settings_from_props(obj.stunt_double))
    job.step(40)
    del job  # what ESC does: the job is dropped before finish()
    assert census() == before
    assert bpy.context.scene.frame_current == frame


def test_nla_strip_under_active_action_is_sampled(walk, addon):
    """Evaluated means NLA-aware: an NLA-only capture is tracked too."""
    obj = walk
    capture = obj.animation_data.action
    track = obj.animation_data.nla_tracks.new()
    track.name = "Mocap"
    strip = track.strips.new("Mocap", 1, capture)
    if hasattr(strip, "action_slot") and hasattr(obj.animation_data, "action_slot"):
        strip.action_slot = obj.animation_data.action_slot
    obj.animation_data.action = None
    fp = fingerprint(addon, capture)
    assert bpy.ops.stunt_double.simulate_range(frame_start=10, frame_end=60) == {"FINISHED"}
    assert obj.stunt_double.last_mean_error < 10.0
    assert fingerprint(addon, capture) == fp
    assert [t.name for t in obj.animation_data.nla_tracks] == ["Mocap", "Stunt Double"]
