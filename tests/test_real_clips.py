"""Every shared clip, unperturbed, flat ground, default settings, through the
installed add-on's Simulate Range: the bake tracks the capture."""
from __future__ import annotations

import re

import bpy
import numpy as np
import pytest
from blend_helpers import bone_heads, clip_range, import_bvh
from blend_helpers import DATA

CLIPS = sorted(p.relative_to(DATA).as_posix() for p in (DATA / "bvh").glob("*/*.bvh")) if DATA.is_dir() else ["missing"]
GLITCH_MARGIN_S = 0.5


def simulated_bones(action, iter_fcurves) -> list[str]:
    names = []
    for fc in iter_fcurves(action):
        m = re.match(r'pose\.bones\["(.+)"\]', fc.data_path)
        if m and m.group(1) not in names:
            names.append(m.group(1))
    return names


@pytest.mark.parametrize("clip", CLIPS)
def test_bake_tracks_capture(empty_file, shared_data, addon, clip):
    obj = import_bvh(shared_data / clip)
    start, end = clip_range(obj)
    frames = np.arange(start, end + 1)
    before = bone_heads(obj, frames)

    assert bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end) == {"FINISHED"}

    after = bone_heads(obj, frames)
    track = obj.animation_data.nla_tracks["Stunt Double"]
    strip = track.strips[0]
    meta = strip.action["stunt_double"].to_dict()
    names = simulated_bones(strip.action, addon.addon.action_io.iter_fcurves)
    index = [obj.pose.bones.find(n) for n in names]
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    inside = (frames >= start + strip.blend_in) & (frames <= end - strip.blend_out)
    err = np.linalg.norm(after[:, index] - before[:, index], axis=2)[inside]
    near = np.zeros(len(frames), dtype=bool)
    for g in meta["glitch_frames"]:
        near |= np.abs(frames - g) <= GLITCH_MARGIN_S * fps
    clean = err.copy()
    clean[near[inside]] = 0.0
    for bone, glitch_frames in meta["small_glitches"].items():  # a finger the capture spins: its subtree only
        sub = [bone] + [b.name for b in obj.data.bones[bone].children_recursive]
        cols = [k for k, n in enumerate(names) if n in sub]
        for g in glitch_frames:
            rows = np.abs(frames[inside] - g) <= GLITCH_MARGIN_S * fps
            clean[np.ix_(rows, cols)] = 0.0
    print(f"{clip}: {len(names)} bones, {end - start} frames: mean {err.mean() * 1000:.2f} mm, "
          f"max {err.max() * 1000:.1f} mm, max away from {len(meta['glitch_frames'])} capture glitches "
          f"(+{len(meta['small_glitches'])} finger ones) "
          f"{clean.max() * 1000:.1f} mm, deepest foot {meta['foot_penetration_clean_mm']:.1f} mm "
          f"({meta['foot_penetration_mm']:.1f} mm incl. glitches)")
    assert len(names) >= 20
    assert err.mean() <= 0.010
    assert clean.max() <= 0.060
    # The feet stand on the floor and carry the body (issue 10): a landing presses a sole a little into it.
    assert meta["foot_penetration_clean_mm"] <= 20.0
    # Unperturbed, the root never lets go, and the bake blends back into the capture.
    assert not meta["releases"] and not meta["held"]
    # The sim's own metric agrees with what Blender now plays.
    assert abs(meta["mean_error_mm"] - err.mean() * 1000) < 1.0
