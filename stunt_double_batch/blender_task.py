"""One batch task inside Blender; run, never imported by the batch package.

    python blender_task.py SPEC.json                          (the pip ``bpy`` module)
    blender -b --python blender_task.py -- SPEC.json          (a Blender binary)

SPEC (written by ``stunt_double_batch.task``) names a library clip to import,
simulate with ``-c stunt_double simulate``'s own code (``addon.cli.main``) and
write back in its format, or a shot (.blend) whose armatures are simulated in
turn. Every run of ``cli.main`` writes its ``--record``; this script exits
with the first non-zero status, after printing the CLI's one-line error.
"""
import importlib
import importlib.util
import json
import os
import sys


def _spec_path() -> str:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    if len(argv) != 1:
        sys.exit("usage: blender_task.py SPEC.json")
    return argv[0]


def _addon(addon_path):
    """The Stunt Double add-on package: enabled in this Blender, else installed, else the source tree."""
    import addon_utils
    import bpy

    for mod in bpy.context.preferences.addons.keys():  # noqa: SIM118 - iterating the collection gives Addons
        if mod == "stunt_double" or mod.endswith(".stunt_double"):
            return importlib.import_module(mod)
    for mod in addon_utils.modules(refresh=False):
        if mod.__name__.endswith(".stunt_double") or mod.__name__ == "stunt_double":
            addon_utils.enable(mod.__name__, default_set=False)
            return importlib.import_module(mod.__name__)
    if addon_path and os.path.isfile(os.path.join(addon_path, "__init__.py")):
        name = "stunt_double"
        spec = importlib.util.spec_from_file_location(name, os.path.join(addon_path, "__init__.py"),
                                                      submodule_search_locations=[addon_path])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module("stunt_double")  # pip install of the repository
    module.register()
    return module


def _import_clip(bpy, spec):
    path, fmt, imp = spec["input"], spec["clip_format"], spec["import_settings"]
    scene = bpy.context.scene
    before = set(bpy.data.objects)
    axes = {}
    if "up_axis" in imp:
        axes["axis_up"] = imp["up_axis"].upper()
    if "forward_axis" in imp:
        axes["axis_forward"] = imp["forward_axis"].upper()
    if fmt == "bvh":
        if "fps" in imp:
            scene.render.fps, scene.render.fps_base = _fps(imp["fps"])
        bpy.ops.import_anim.bvh(filepath=path, global_scale=imp.get("scale", 1.0), use_fps_scale="fps" in imp,
                                update_scene_fps="fps" not in imp, update_scene_duration=True, **axes)
    elif fmt == "fbx":
        bpy.ops.import_scene.fbx(filepath=path, global_scale=imp.get("scale", 1.0), **axes)
    else:
        # glTF keys are in seconds: sample them at the clip's own key rate unless fps is given.
        fps = imp.get("fps") or gltf_key_rate(path)
        if fps:
            scene.render.fps, scene.render.fps_base = _fps(fps)
        bpy.ops.import_scene.gltf(filepath=path)
    new = [o for o in bpy.data.objects if o not in before]
    armatures = [o for o in new if o.type == 'ARMATURE']
    if len(armatures) != 1:
        raise RuntimeError(f"{os.path.basename(path)}: expected one armature, the import made {len(armatures)}")
    obj = armatures[0]
    ad = obj.animation_data
    if ad is None or ad.action is None:
        raise RuntimeError(f"{os.path.basename(path)}: the clip has no animation")
    # The scene spans the clip (importers only ever lengthen it), so the export covers the clip exactly.
    lo, hi = ad.action.frame_range
    scene.frame_start, scene.frame_end = int(round(lo)), int(round(hi))
    return obj


def gltf_json(path: str) -> dict:
    """The JSON of a .gltf or the JSON chunk of a .glb."""
    import struct

    with open(path, "rb") as fh:
        data = fh.read()
    if data[:4] == b"glTF":
        length, kind = struct.unpack_from("<I4s", data, 12)
        if kind != b"JSON":
            raise RuntimeError(f"{os.path.basename(path)}: the GLB does not start with its JSON chunk")
        return json.loads(data[20:20 + length])
    return json.loads(data)


def gltf_key_rate(path: str):
    """Keys per second of the first animation (its densest sampler: count - 1 over its span), or None.

    Exporters drop the keys of channels that do not move, so the sampler with the most keys tells the rate.
    """
    doc = gltf_json(path)
    try:
        inputs = [doc["accessors"][s["input"]] for s in doc["animations"][0]["samplers"]]
    except (KeyError, IndexError):
        return None
    acc = max(inputs, key=lambda a: a.get("count", 0), default=None)
    if acc is None or acc.get("count", 0) < 2 or "max" not in acc:
        return None
    span = float(acc["max"][0]) - float(acc["min"][0])
    return round((acc["count"] - 1) / span, 3) if span > 0 else None


def _fps(fps: float):
    whole = round(fps)
    return (int(whole), 1.0) if abs(whole - fps) < 1e-9 else (int(round(fps)), round(fps) / fps)


def _export_clip(bpy, spec, obj):
    path, fmt, imp = spec["clip_output"], spec["clip_format"], spec["import_settings"]
    scene = bpy.context.scene
    for o in bpy.context.view_layer.objects:
        o.select_set(o is obj)
    bpy.context.view_layer.objects.active = obj
    if fmt == "bvh":
        # Same skeleton, units and frame rate as the clip (the importer's scale undone).
        bpy.ops.export_anim.bvh(filepath=path, frame_start=scene.frame_start, frame_end=scene.frame_end,
                                global_scale=1.0 / imp.get("scale", 1.0), rotate_mode='NATIVE',
                                root_transform_only=False)
        bvh_to_clip_axes(path, imp.get("forward_axis", "-Z").upper(), imp.get("up_axis", "Y").upper())
    elif fmt == "fbx":
        axes = {k: imp[n].upper() for k, n in (("axis_up", "up_axis"), ("axis_forward", "forward_axis")) if n in imp}
        bpy.ops.export_scene.fbx(filepath=path, use_selection=True, object_types={'ARMATURE'}, **axes,
                                 global_scale=1.0 / imp.get("scale", 1.0), bake_anim=True,
                                 bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
                                 add_leaf_bones=False)
    else:
        bpy.ops.export_scene.gltf(filepath=path, export_format='GLB' if path.lower().endswith(".glb")
                                  else 'GLTF_SEPARATE', use_selection=True, export_animations=True,
                                  export_animation_mode='SCENE', export_frame_range=True)


def bvh_to_clip_axes(path: str, forward: str, up: str) -> None:
    """Rewrite a BVH that Blender exported (Z up) in the clip's own axes, undoing the importer's conversion.

    The importer maps the clip into Blender by C = axis_conversion(forward, up); here every offset and root
    position becomes C^T p and every joint rotation C^T R C, written back in the joint's own channel order.
    """
    from math import degrees, radians

    from bpy_extras.io_utils import axis_conversion
    from mathutils import Euler, Vector

    c = axis_conversion(from_forward=forward, from_up=up).to_3x3()
    if c == c.Identity(3):
        return
    ci = c.transposed()
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    out, channels, motion = [], [], False
    for line in lines:
        words = line.split()
        if not motion and words and words[0] == "OFFSET":
            v = ci @ Vector([float(w) for w in words[1:4]])
            indent = line[:len(line) - len(line.lstrip())]
            out.append(f"{indent}OFFSET {v.x:.6f} {v.y:.6f} {v.z:.6f}")
            continue
        if not motion and words and words[0] == "CHANNELS":
            channels.append(words[2:])
        if words and words[0] == "Frame" and words[1].startswith("Time"):
            motion = True
            out.append(line)
            previous = [None] * len(channels)
            continue
        if not motion or not words or words[0].startswith("Frames"):
            out.append(line)
            continue
        values, i, new = [float(w) for w in words], 0, []
        for j, chans in enumerate(channels):
            vals = dict(zip(chans, values[i:i + len(chans)]))
            i += len(chans)
            pos = [n for n in chans if n.endswith("position")]
            rot = [n for n in chans if n.endswith("rotation")]
            p = ci @ Vector([vals.get(a + "position", 0.0) for a in "XYZ"])
            order = "".join(n[0] for n in rot)[::-1]  # BVH lists the outermost rotation first
            r = Euler([radians(vals[a + "rotation"]) for a in "XYZ" if a + "rotation" in vals] if len(rot) == 3
                      else (0.0, 0.0, 0.0), order if len(rot) == 3 else "XYZ")
            m = ci @ r.to_matrix() @ c
            e = m.to_euler(order, previous[j]) if previous[j] is not None else m.to_euler(order)
            previous[j] = e
            for n in chans:
                if n in pos:
                    new.append(p["XYZ".index(n[0])])
                else:
                    new.append(degrees(e["XYZ".index(n[0])]))
        out.append(" ".join(f"{v:.6f}" for v in new))
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(out) + "\n")


def main() -> int:
    with open(_spec_path(), encoding="utf-8") as fh:
        spec = json.load(fh)
    import bpy

    addon = _addon(spec.get("addon_path"))
    import mujoco

    print(f"Stunt Double batch task: add-on {addon.__name__} ({os.path.dirname(addon.__file__)}), "
          f"Blender {bpy.app.version_string}, mujoco {mujoco.__version__} ({os.path.dirname(mujoco.__file__)})",
          flush=True)
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    os.makedirs(spec["job_dir"], exist_ok=True)
    if spec["kind"] == "shot":
        bpy.ops.wm.open_mainfile(filepath=spec["input"], load_ui=False)
        armatures = spec["armatures"] or [None]
        obj = None
    else:
        bpy.ops.wm.read_homefile(use_empty=True)  # keeps the add-on enabled
        obj = _import_clip(bpy, spec)
        armatures = [obj.name]
    for n, name in enumerate(armatures):
        argv = list(spec["argv_per_armature"][n])
        if name is not None:
            argv[1:1] = ["--armature", name]
        status = cli.main(argv)
        if status != 0:
            return status
    if spec["kind"] == "clip":
        _export_clip(bpy, spec, obj)
        if spec["discard_blend"] and os.path.exists(spec["blend_path"]):
            os.remove(spec["blend_path"])
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except Exception as ex:  # the batch reads the last line
        import traceback

        traceback.print_exc()
        print(f"stunt_double: error: {type(ex).__name__}: {ex}", file=sys.stderr, flush=True)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # skip bpy's teardown: the files are written
