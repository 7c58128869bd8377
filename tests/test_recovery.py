"""Return to the capture: a shoved figure is back on the captured pose at frame_end, and the
NLA blend-out hands over with no jump larger than the capture's own motion."""
from __future__ import annotations

import importlib

import bpy
import numpy as np
import pytest
from blend_helpers import bone_heads, clip_range, import_bvh


@pytest.mark.parametrize("clip", ["bandai_namco_dataset1/dataset-1_walk_normal_001.bvh",
                                  "cmu_cgspeed_motionbuilder/02_01.bvh"])
def test_chest_hit_recovers_and_blends_out(empty_file, shared_data, addon, clip):
    obj = import_bvh(shared_data / "bvh" / clip)
    start, end = clip_range(obj)
    end = min(end, start + int(3.0 * bpy.context.scene.render.fps))
    frames = np.arange(start - 3, end + 4)
    frames = frames[(frames >= start - 3)]
    before = bone_heads(obj, frames)
    runner = importlib.import_module(addon.__name__ + ".addon.runner")
    schedule = importlib.import_module(addon.__name__ + ".sim.schedule")
    props = obj.stunt_double
    props.recover_frames = 15
    props.blend_out = 8
    settings = runner.settings_from_props(props)
    chest = [n for n in ("Chest", "Spine1") if n in obj.pose.bones][0]
    mid = (start + end) / 2
    job = runner.SimulationJob(bpy.context.scene, obj, start, end, settings,
                               impulses=(schedule.Impulse(mid, chest, (150.0, 0.0, 0.0)),))
    summary = job.finish(obj)
    result, ref = job.sim.result(), job.sim.ref
    err = np.linalg.norm(result.body_pos - ref.heads, axis=2).mean(axis=1)
    k_mid = int((mid - start) / ref.fps / ref.dt)
    after = bone_heads(obj, frames)
    step_after = np.linalg.norm(np.diff(after, axis=0), axis=2).max(axis=1)
    step_before = np.linalg.norm(np.diff(before, axis=0), axis=2).max(axis=1)
    window = (frames[:-1] >= end - 8 - 2) & (frames[:-1] <= end + 2)
    print(f"{clip}: 150 N s on {chest} at frame {mid:g}: pose error peaks {err[k_mid:].max() * 1000:.0f} mm, "
          f"{err[-1] * 1000:.1f} mm at frame_end; blend-out largest per-frame bone move "
          f"{step_after[window].max() * 1000:.1f} mm vs capture {step_before[window].max() * 1000:.1f} mm; "
          f"{summary.report}")
    assert err[k_mid:].max() > 0.05      # the hit is visible
    assert err[-1] <= 0.02               # back on the capture at frame_end
    assert step_after[window].max() <= step_before[window].max() + 0.002
