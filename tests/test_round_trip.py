"""The same inputs give the same bake, bit for bit, also after the .blend is saved and reopened."""
from __future__ import annotations

import bpy
import synth_bvh
from blend_helpers import import_bvh


def baked_fingerprint(addon, obj) -> str:
    strip = obj.animation_data.nla_tracks["Stunt Double"].strips[0]
    return addon.addon.action_io.action_fingerprint(strip.action)


def test_bake_is_bit_identical_after_save_and_reopen(empty_file, tmp_path, addon):
    path = tmp_path / "walk.bvh"
    synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=3.0, fps=30, naming="cmu"), path)
    obj = import_bvh(path, 1.0)
    name = obj.name
    assert bpy.ops.stunt_double.simulate_range(frame_start=5, frame_end=70) == {"FINISHED"}
    first = baked_fingerprint(addon, obj)
    # Again in the same session: the capture now plays from the pushed-down strip, same result.
    assert bpy.ops.stunt_double.simulate_range(frame_start=5, frame_end=70) == {"FINISHED"}
    assert baked_fingerprint(addon, obj) == first
    blend = tmp_path / "baked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects[name]
    assert baked_fingerprint(addon, obj) == first  # saved as baked
    for o in bpy.context.view_layer.objects:
        o.select_set(o is obj)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.stunt_double.simulate_range(frame_start=5, frame_end=70) == {"FINISHED"}
    assert baked_fingerprint(addon, obj) == first
