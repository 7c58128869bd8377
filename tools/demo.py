"""make demo: install the built extension into a private Blender profile, load a
clip, Simulate Range, save the .blend and print the metrics.

Run with a Python that has bpy (make demo uses .venv/bpy50).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "tools"))

import blender_env  # noqa: E402
import synth_bvh  # noqa: E402

KNOWN_UNITS = (1.0, 0.01, 0.0254, 0.056444)  # metres, centimetres, inches, CMU's cgspeed units


def auto_scale(bvh: Path) -> float:
    """The file-unit-to-metre factor that makes the skeleton human-sized."""
    import numpy as np
    depth, offsets, stack = 0, [], [np.zeros(3)]
    for line in bvh.read_text(errors="replace").splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "OFFSET":
            pos = stack[-1] + np.array([float(w) for w in words[1:4]])
            offsets.append(pos)
            stack.append(pos)
            depth += 1
        elif words[0] == "}":
            stack.pop()
        elif words[0] == "MOTION":
            break
    pts = np.array(offsets)
    extent = float(np.max(np.ptp(pts, axis=0))) or 1.0
    return min(KNOWN_UNITS, key=lambda s: abs(np.log(extent * s / 1.7)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--dist", type=Path, default=REPO / "dist")
    ap.add_argument("--bvh", type=Path, help="a BVH clip; default: a generated 4 s walk")
    ap.add_argument("--scale", type=float, help="metres per BVH unit; default: guessed from the skeleton")
    ap.add_argument("--start", type=int)
    ap.add_argument("--end", type=int)
    ap.add_argument("--output", type=Path, default=REPO / "out" / "demo.blend")
    args = ap.parse_args(argv)

    out = args.output.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    profile = tempfile.TemporaryDirectory(prefix="stunt_double_demo_")
    blender_env.prepare_user_dirs(Path(profile.name))
    import bpy
    module = blender_env.install_extension(blender_env.find_extension_zip(args.dist))
    print(f"installed {module} into a private Blender {bpy.app.version_string} profile")

    if args.bvh is None:
        bvh = out.parent / "demo_walk.bvh"
        synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=4.0, fps=30, naming="mixamo"), bvh)
        print(f"generated a 4 s walk clip: {bvh}")
    else:
        bvh = args.bvh.resolve()
        if not bvh.is_file():
            print(f"demo: error: no such BVH file: {bvh}", file=sys.stderr)
            return 2
    scale = args.scale or auto_scale(bvh)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(bvh), global_scale=scale, update_scene_fps=True, update_scene_duration=True)
    obj = bpy.context.object
    lo, hi = (int(v) for v in obj.animation_data.action.frame_range)
    start = args.start if args.start is not None else lo + 1
    end = args.end if args.end is not None else hi
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = lo, hi
    print(f"clip {bvh.name}: {hi - lo + 1} frames at {scene.render.fps / scene.render.fps_base:g} fps, "
          f"scale {scale:g} m/unit; simulating frames {start}-{end}")
    try:
        bpy.ops.stunt_double.simulate_range(frame_start=start, frame_end=end)
    except RuntimeError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 1
    props = obj.stunt_double
    print(f"tracking error mean {props.last_mean_error:.1f} mm, max {props.last_max_error:.1f} mm, "
          f"{props.last_seconds:.2f} s")
    track = obj.animation_data.nla_tracks.get("Stunt Double")
    strip = track.strips[0]
    print(f"baked '{strip.action.name}' on NLA track '{track.name}' frames {strip.frame_start:g}-{strip.frame_end:g}, "
          f"blend in {strip.blend_in:g} / out {strip.blend_out:g}")
    bpy.ops.wm.save_as_mainfile(filepath=str(out))
    print(f"saved {out}")
    sheet = out.with_name(out.stem + "_preview.png")
    bpy.ops.stunt_double.render_preview(filepath=str(sheet), frames=8)  # issue 6: contact sheet
    print(f"preview contact sheet (capture left, simulation right in every cell): {sheet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
