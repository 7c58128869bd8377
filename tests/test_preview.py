"""Rendered preview (Workbench contact sheet) and the capture ghost overlay, on the installed extension.

The contact sheet's cells show the capture (left half) and the simulation
(right half) through an orthographic camera with the capture copy shifted by
exactly half the frame, so their silhouettes can be compared pixel for pixel.
"""
from __future__ import annotations

import importlib
import struct
import time

import bpy
import numpy as np
import pytest
import synth_bvh
from blend_helpers import bone_heads, census

W, H = 1280, 720


def _mod(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


@pytest.fixture(scope="module")
def walk_bvh(tmp_path_factory):
    clip = synth_bvh.generate(motion="walk", duration=4.0, fps=30, naming="mixamo")
    return synth_bvh.write_bvh(clip, tmp_path_factory.mktemp("clips") / "walk.bvh")


@pytest.fixture
def walk(empty_file, walk_bvh):
    bpy.ops.import_anim.bvh(filepath=str(walk_bvh), global_scale=1.0, update_scene_fps=True,
                            update_scene_duration=True)
    obj = bpy.context.object
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = (int(f) for f in obj.animation_data.action.frame_range)
    # A soft double, so a shove shows for a while (the default settles in 0.1 s).
    obj.stunt_double.settling_time = 0.4
    obj.stunt_double.root_settling_time = 0.8
    return obj


def _bake(addon, obj, impulses=()):
    runner = _mod(addon, "addon.runner")
    scene = bpy.context.scene
    settings = runner.settings_from_props(obj.stunt_double)
    job = runner.SimulationJob(scene, obj, 2, 120, settings, impulses=impulses)
    return job.finish(obj)


def _scene_state() -> dict:
    scene = bpy.context.scene
    r = scene.render
    return {
        "census": census(),
        "data": {k: sorted(getattr(bpy.data, k).keys()) for k in
                 ("objects", "meshes", "cameras", "curves", "scenes", "images", "collections", "armatures")},
        "scene": (scene.frame_current, scene.camera, r.engine, r.resolution_x, r.resolution_y, r.filepath,
                  r.film_transparent, scene.display.shading.color_type),
        "links": {o.name: sorted(c.name for c in o.users_collection) for o in bpy.data.objects},
        "users": {a.name: a.users for a in bpy.data.actions},
    }


def _png_size(path) -> tuple[int, int]:
    with open(path, "rb") as fh:
        head = fh.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def _sheet(addon, obj, path, **kw):
    preview = _mod(addon, "addon.preview")
    t = time.perf_counter()
    result = preview.render_contact_sheet(bpy.context.scene, obj, str(path), **kw)
    return result, time.perf_counter() - t


def test_contact_sheet_halves_match_without_a_shove_and_leaves_the_scene_alone(addon, walk, tmp_path):
    _bake(addon, walk)
    bpy.context.scene.frame_set(17)
    before = _scene_state()
    result, seconds = _sheet(addon, walk, tmp_path / "calm.png", frames=8, resolution=(W, H))
    print(f"contact sheet: 8 frames at {W}x{H} in {seconds:.2f} s (rendering {result.render_seconds:.2f} s)")
    assert _scene_state() == before
    assert _png_size(result.filepath) == (4 * W, 2 * H)
    assert len(result.frames) == 8 and result.frames[0] == 2 and result.frames[-1] == 120
    mismatch = [result.mismatch(i) for i in range(8)]
    print("calm mismatch per cell:", " ".join(f"{m:.3f}" for m in mismatch))
    for i in range(8):
        cap, sim = result.halves(i)
        assert cap.sum() > 2000 and sim.sum() > 2000, "both figures are drawn in every cell"
    assert max(mismatch) < 0.08


def test_contact_sheet_halves_differ_when_the_figure_is_shoved(addon, walk, tmp_path):
    schedule = _mod(addon, "sim.schedule")
    # Forward along the walk (-Y here), i.e. across the side camera's view.
    summary = _bake(addon, walk, impulses=(schedule.Impulse(30, "mixamorig:Spine2", (0.0, 150.0, 0.0)),))
    assert summary.max_error_mm > 100
    result, seconds = _sheet(addon, walk, tmp_path / "shoved.png", frames=8, resolution=(W, H))
    print(f"shoved contact sheet: {seconds:.2f} s")
    mismatch = [result.mismatch(i) for i in range(8)]
    print("shoved mismatch per cell:", " ".join(f"{m:.3f}" for m in mismatch))
    assert max(mismatch) > 0.25
    assert mismatch[0] < 0.08  # before the hit the halves still agree


def test_render_preview_operator_and_cli_flag(addon, walk, tmp_path, capsys):
    with pytest.raises(RuntimeError, match="no Stunt Double result"):
        bpy.ops.stunt_double.render_preview(filepath=str(tmp_path / "none.png"))
    _bake(addon, walk)
    out = tmp_path / "op.png"
    assert bpy.ops.stunt_double.render_preview(filepath=str(out), frames=3, resolution_x=320,
                                               resolution_y=180, columns=3) == {"FINISHED"}
    assert _png_size(out) == (3 * 320, 180)

    cli = _mod(addon, "addon.cli")
    sheet = tmp_path / "cli.png"
    code = cli.main(["simulate", "--armature", walk.name, "--start", "2", "--end", "60",
                     "--output", str(tmp_path / "cli.blend"), "--preview", str(sheet), "--preview-frames", "4"])
    assert code == 0, capsys.readouterr().err
    assert _png_size(sheet) == (4 * W, H)
    assert "preview of 4 frames" in capsys.readouterr().out
    assert cli.main(["simulate", "--armature", walk.name, "--output", str(tmp_path / "x.blend"),
                     "--preview", str(tmp_path / "missing" / "p.png")]) == 2


def test_ghost_samples_the_capture_and_colours_by_error(addon, walk):
    overlay = _mod(addon, "addon.overlay")
    scene = bpy.context.scene
    frames = np.arange(2, 121)
    captured = bone_heads(walk, frames)
    schedule = _mod(addon, "sim.schedule")
    _bake(addon, walk, impulses=(schedule.Impulse(30, "mixamorig:Spine2", (0.0, 150.0, 0.0)),))
    view = scene.stunt_double_view
    assert overlay.ghost_geometry(scene, walk, view) is None  # not sampled yet: the draw would schedule it
    samples = overlay.ensure_capture(scene, walk)
    assert samples.frame_start == 2 and samples.frame_end == 120
    np.testing.assert_allclose(samples.heads, captured, atol=1e-5)  # the capture, not the bake
    scene.frame_set(40)
    geo = overlay.ghost_geometry(scene, walk, view)
    n = len(geo["names"])
    assert geo["coords"].shape == (2 * n, 3) and geo["colors"].shape == (2 * n, 4)
    np.testing.assert_allclose(geo["coords"][0::2] - np.array(view.ghost_offset),
                               samples.heads[38][[walk.pose.bones.find(b) for b in geo["names"]]], atol=1e-6)
    assert geo["errors_mm"].max() > 50  # the shove
    red = geo["colors"][0::2][np.argmax(geo["errors_mm"])]
    assert red[0] > 0.9 and red[1] < 0.5
    # Outside the baked range nothing is drawn; a new bake invalidates the samples.
    scene.frame_set(1)
    assert overlay.ghost_geometry(scene, walk, view) is None
    _bake(addon, walk)
    assert overlay.cached_capture(walk) is None
    colors = overlay.error_colors(np.array([0.0, 25.0, 50.0, 500.0]), 50.0)
    np.testing.assert_allclose(colors[0], overlay.GREEN)
    np.testing.assert_allclose(colors[1], overlay.YELLOW)
    np.testing.assert_allclose(colors[2], overlay.RED)
    np.testing.assert_allclose(colors[3], overlay.RED)


def test_ghost_handlers_do_not_leak_across_files_or_reloads(addon, addon_module, walk, tmp_path):
    overlay = _mod(addon, "addon.overlay")
    assert overlay.live_draw_handlers() == 1 and overlay.app_handler_count() == 2
    _bake(addon, walk)
    overlay.ensure_capture(bpy.context.scene, walk)
    path = tmp_path / "ghost.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    added = overlay._counts["added"]
    for _ in range(3):
        bpy.ops.wm.open_mainfile(filepath=str(path))
        assert overlay._cache == {}  # samples never outlive their file
        assert overlay.live_draw_handlers() == 1 and overlay.app_handler_count() == 2
        bpy.ops.wm.read_homefile(use_empty=True)
        assert overlay.live_draw_handlers() == 1 and overlay.app_handler_count() == 2
    # Every load removed the handler before adding it again: one live handler, never two.
    assert overlay._counts["added"] - added == 6 and overlay._counts["removed"] - (added - 1) == 6
    bpy.ops.preferences.addon_disable(module=addon_module)
    try:
        assert overlay.live_draw_handlers() == 0 and overlay.app_handler_count() == 0
        assert not hasattr(bpy.types.Scene, "stunt_double_view")
    finally:
        bpy.ops.preferences.addon_enable(module=addon_module)
    overlay = _mod(addon, "addon.overlay")
    assert overlay.live_draw_handlers() == 1 and overlay.app_handler_count() == 2
