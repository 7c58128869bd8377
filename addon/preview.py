"""Rendered preview: a Workbench contact sheet of the capture against the simulation.

``render_contact_sheet`` renders N evenly spaced frames of the baked range.
Each cell shows, side by side from an orthographic side camera that follows
the figure, the capture (left, blue: a temporary copy of the armature with the
Stunt Double track muted) and the simulation (right, orange: the armature
itself), both dressed in a temporary stick-figure mesh skinned to the bones.
Because the camera is orthographic and the copy is shifted by exactly half the
frame width, the two halves of a cell line up pixel for pixel: wherever the
simulation leaves the capture, their silhouettes differ.

Everything happens in a temporary scene that is deleted afterwards, so the
user's scene, its settings and its data are left as they were. Works headless
(the bpy module, ``blender -b``) and in the UI.
"""
from __future__ import annotations

import math
import os
import struct
import tempfile
import time
import zlib
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..sim.errors import StuntDoubleError
from . import bake

CAPTURE_COLOR = (0.35, 0.55, 0.95, 1.0)
SIM_COLOR = (1.0, 0.45, 0.1, 1.0)
LABEL_COLOR = (0.9, 0.9, 0.9, 1.0)
BACKGROUND = (0.13, 0.13, 0.14)
FLOOR = (0.42, 0.42, 0.44)
DIVIDER = (0.3, 0.3, 0.32)
LABEL_BAND = 0.12  # top fraction of a cell that holds the labels


@dataclass
class PreviewResult:
    filepath: str
    frames: list
    seconds: float
    render_seconds: float
    cell_size: tuple
    columns: int
    # Alpha of every rendered cell, (N, H, W), top row first; the labels live in the top LABEL_BAND.
    alpha: np.ndarray = field(repr=False, default=None)

    def halves(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(capture, simulation) silhouettes of cell ``i`` below the label band, boolean (H', W/2)."""
        a = self.alpha[i]
        h, w = a.shape
        body = a[int(math.ceil(h * LABEL_BAND)) + 1:]
        return body[:, : w // 2] > 0.5, body[:, w // 2:] > 0.5

    def mismatch(self, i: int, tolerance_px: int = 2) -> float:
        """Silhouette disagreement of cell ``i``, 0 (same) to 1 (disjoint).

        The share of the two silhouettes' pixels farther than ``tolerance_px``
        from the other silhouette: a figure a pixel off (a few millimetres at
        1280 x 720) still matches, one pushed aside does not.
        """
        cap, sim = self.halves(i)
        union = np.count_nonzero(cap | sim)
        if not union:
            return 0.0
        off = np.count_nonzero(cap & ~_dilate(sim, tolerance_px)) + np.count_nonzero(sim & ~_dilate(cap, tolerance_px))
        return float(off) / union


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Square dilation of a boolean mask by ``r`` pixels."""
    if r <= 0:
        return mask
    out = mask.copy()
    h, w = mask.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
            xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
            out[yd, xd] |= mask[ys, xs]
    return out


def preview_frames(frame_start: int, frame_end: int, count: int) -> list[int]:
    """``count`` evenly spaced whole frames from start to end inclusive (no repeats)."""
    count = max(1, int(count))
    if count == 1 or frame_end <= frame_start:
        return [int(frame_start)]
    frames = np.round(np.linspace(frame_start, frame_end, count)).astype(int)
    return sorted(set(int(f) for f in frames))


def baked_range(obj) -> tuple[int, int]:
    track = bake.find_track(obj)
    if track is None or len(track.strips) == 0:
        raise StuntDoubleError(f"'{obj.name}' has no Stunt Double result to preview: Simulate Range first")
    action = track.strips[0].action
    meta = action.get("stunt_double") if action is not None else None
    if meta is not None:
        return int(meta["frame_start"]), int(meta["frame_end"])
    strip = track.strips[0]
    return int(strip.frame_start), int(strip.frame_end)


# Stick-figure mesh ---------------------------------------------------------------------------------

def _figure_mesh(obj, name: str):
    """A tapered box per deform bone in armature space, one vertex group per bone."""
    arm = obj.data
    bones = [b for b in arm.bones if b.use_deform and b.length > 1e-6] or [b for b in arm.bones if b.length > 1e-6]
    if not bones:
        raise StuntDoubleError(f"'{obj.name}' has no bones to draw")
    scale = float(np.cbrt(abs(np.linalg.det(np.array(obj.matrix_world)[:3, :3])))) or 1.0
    lengths = np.array([b.length for b in bones]) * scale
    height = float(np.max([b.head_local[2] for b in bones] + [b.tail_local[2] for b in bones]) -
                   np.min([b.head_local[2] for b in bones] + [b.tail_local[2] for b in bones])) * scale
    verts, faces, groups = [], [], []
    for b, length in zip(bones, lengths):
        m = np.array(b.matrix_local)
        x, y, z = m[:3, 0], m[:3, 1], m[:3, 2]
        head = np.array(b.head_local)
        r0 = float(np.clip(0.12 * length, 0.012 * max(height, 0.5), 0.035 * max(height, 0.5))) / scale
        r1 = r0 * 0.75
        base = len(verts)
        for t, r in ((0.0, r0), (b.length, r1)):
            c = head + y * t
            for sx, sz in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                verts.append(tuple(c + r * (sx * x + sz * z)))
        # sides, then caps
        for k in range(4):
            k1 = (k + 1) % 4
            faces.append((base + k, base + k1, base + 4 + k1, base + 4 + k))
        faces.append((base + 3, base + 2, base + 1, base + 0))
        faces.append((base + 4, base + 5, base + 6, base + 7))
        groups.append((b.name, list(range(base, base + 8))))
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    return mesh, groups


def _skinned(scene, mesh, groups, armature_obj, name: str, color):
    ob = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(ob)
    for bone, idx in groups:
        vg = ob.vertex_groups.new(name=bone)
        vg.add(idx, 1.0, 'REPLACE')
    mod = ob.modifiers.new("Armature", 'ARMATURE')
    mod.object = armature_obj
    ob.parent = armature_obj
    ob.matrix_parent_inverse.identity()
    ob.color = color
    return ob


def _text(scene, name: str, size: float):
    curve = bpy.data.curves.new(name, 'FONT')
    curve.size = size
    curve.align_x = 'CENTER'
    curve.align_y = 'CENTER'
    ob = bpy.data.objects.new(name, curve)
    scene.collection.objects.link(ob)
    ob.color = LABEL_COLOR
    return ob


# Images -------------------------------------------------------------------------------------------

def _linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def write_png(path: str, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG (plain zlib: no image data-blocks, no colour management)."""
    h, w, _ = rgb.shape
    raw = np.empty((h, 1 + w * 3), dtype=np.uint8)
    raw[:, 0] = 0
    raw[:, 1:] = rgb.reshape(h, w * 3)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw.tobytes(), 3)) + chunk(b"IEND", b""))
    with open(path, "wb") as fh:
        fh.write(png)


def _read_pixels(path: str, w: int, h: int) -> np.ndarray:
    """RGBA float pixels of an image file, (H, W, 4), top row first; the image data-block is removed."""
    img = bpy.data.images.load(path, check_existing=False)
    try:
        buf = np.empty(w * h * 4, dtype=np.float32)
        img.pixels.foreach_get(buf)
    finally:
        bpy.data.images.remove(img)
    return buf.reshape(h, w, 4)[::-1]


# The render ---------------------------------------------------------------------------------------

def _root_bone(obj) -> str:
    track = bake.find_track(obj)
    meta = track.strips[0].action.get("stunt_double") if track is not None and track.strips[0].action else None
    if meta is not None and meta.get("root_bone") in obj.pose.bones:
        return meta["root_bone"]
    roots = [pb for pb in obj.pose.bones if pb.parent is None]
    return (roots[0] if roots else obj.pose.bones[0]).name


def _world_points(obj) -> np.ndarray:
    """World heads and tails of every pose bone of an (evaluated) armature, (2 nb, 3)."""
    n = len(obj.pose.bones)
    h, t = np.empty(n * 3), np.empty(n * 3)
    obj.pose.bones.foreach_get("head", h)
    obj.pose.bones.foreach_get("tail", t)
    m = np.array(obj.matrix_world)
    pts = np.concatenate([h.reshape(-1, 3), t.reshape(-1, 3)])
    return pts @ m[:3, :3].T + m[:3, 3]


def render_contact_sheet(scene, obj, filepath: str, frames: int = 8, resolution: tuple = (1280, 720),
                         columns: int = 4, frame_range: tuple | None = None, report=None) -> PreviewResult:
    """Render the contact sheet of ``obj``'s bake to ``filepath`` (PNG) and return what was drawn.

    ``resolution`` is the size of each rendered frame; the sheet tiles them
    ``columns`` wide. ``frame_range`` defaults to the baked range.
    """
    started = time.perf_counter()
    if obj is None or obj.type != 'ARMATURE':
        raise StuntDoubleError("select the baked armature to preview")
    start, end = frame_range if frame_range is not None else baked_range(obj)
    track = bake.find_track(obj)
    if track is None:
        raise StuntDoubleError(f"'{obj.name}' has no Stunt Double result to preview: Simulate Range first")
    cells = preview_frames(start, end, frames)
    w, h = (int(resolution[0]) // 2) * 2, int(resolution[1])
    if w < 16 or h < 16:
        raise StuntDoubleError("the preview resolution must be at least 16 x 16")
    filepath = bpy.path.abspath(filepath)
    folder = os.path.dirname(os.path.abspath(filepath))
    if not os.path.isdir(folder):
        raise StuntDoubleError(f"the folder {folder} does not exist")

    user_frame = scene.frame_current, scene.frame_subframe
    had_render_result = "Render Result" in bpy.data.images
    tmp = bpy.data.scenes.new("Stunt Double Preview")
    created = []  # (collection, datablock) to remove, in order
    tmpdir = tempfile.TemporaryDirectory(prefix="stunt_double_preview_")
    try:
        tmp.render.fps, tmp.render.fps_base = scene.render.fps, scene.render.fps_base
        tmp.frame_start, tmp.frame_end = scene.frame_start, scene.frame_end
        tmp.collection.objects.link(obj)

        # The capture: a copy of the armature with the bake muted, parented to an offset empty.
        offset = bpy.data.objects.new("SD Preview Offset", None)
        created.append((bpy.data.objects, offset))
        tmp.collection.objects.link(offset)
        copy = obj.copy()
        created.append((bpy.data.objects, copy))
        copy.name = "SD Preview Capture"
        tmp.collection.objects.link(copy)
        parent_world = obj.parent.matrix_world @ obj.matrix_parent_inverse if obj.parent is not None else None
        copy.parent = offset
        copy.matrix_parent_inverse.identity()
        if parent_world is not None:
            copy.matrix_parent_inverse = parent_world
        copy_track = bake.find_track(copy)
        if copy_track is not None:
            copy_track.mute = True

        mesh, groups = _figure_mesh(obj, "SD Preview Figure")
        created.append((bpy.data.meshes, mesh))
        sim_fig = _skinned(tmp, mesh, groups, obj, "SD Preview Simulation", SIM_COLOR)
        created.append((bpy.data.objects, sim_fig))
        cap_fig = _skinned(tmp, mesh, groups, copy, "SD Preview Capture Figure", CAPTURE_COLOR)
        created.append((bpy.data.objects, cap_fig))

        # Pass 1: where the figure is at every cell frame (capture root; both figures' extents).
        root = _root_bone(obj)
        root_c, pts_c, pts_s = [], [], []
        for f in cells:
            tmp.frame_set(f)
            depsgraph = _depsgraph(tmp)
            copy_eval, obj_eval = copy.evaluated_get(depsgraph), obj.evaluated_get(depsgraph)
            pts_c.append(_world_points(copy_eval))
            pts_s.append(_world_points(obj_eval))
            m = np.array(copy_eval.matrix_world)
            root_c.append(m[:3, :3] @ np.array(copy_eval.pose.bones[root].head) + m[:3, 3])
        root_c = np.array(root_c)
        travel = root_c[-1] - root_c[0]
        travel[2] = 0.0
        right = travel / np.linalg.norm(travel) if np.linalg.norm(travel) > 0.2 else np.array([1.0, 0.0, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        back = np.cross(right, up)  # the camera's +Z: it looks along -back
        along_c = [(p - r) @ right for p, r in zip(pts_c, root_c)]
        along_s = [(p - r) @ right for p, r in zip(pts_s, root_c)]
        half_extent = max(float(np.max(np.abs(np.concatenate(along_c + along_s)))), 0.2)
        half_extent = min(half_extent, 3.0 * max(float(np.max(np.abs(np.concatenate(along_c)))), 0.2))
        zs = np.concatenate([p[:, 2] for p in pts_c + pts_s])
        zmin, zmax = float(np.min(zs)), float(np.max(zs))
        floor = bake_floor(obj, zmin)
        zmin = min(zmin, floor)
        aspect = h / w
        # Each half is d wide and the frame is 2 d * aspect high; leave room for the labels.
        d = max(2.0 * half_extent / 0.85, (zmax - zmin) / (2.0 * aspect * (1.0 - LABEL_BAND) * 0.88))
        frame_h = 2.0 * d * aspect
        zc = zmin - 0.06 * frame_h + frame_h / 2.0  # a little floor below the feet

        offset.location = tuple(-d * right)
        depth = float(max(np.max(np.abs((p - rc) @ back)) for p, rc in zip(pts_c + pts_s, list(root_c) * 2)))
        depth += 10.0 + 4.0 * d

        cam_data = bpy.data.cameras.new("SD Preview Camera")
        created.append((bpy.data.cameras, cam_data))
        cam_data.type = 'ORTHO'
        cam_data.ortho_scale = 2.0 * d
        cam_data.sensor_fit = 'HORIZONTAL'
        cam_data.clip_start = 0.01
        cam_data.clip_end = depth * 2.0 + 10.0
        cam = bpy.data.objects.new("SD Preview Camera", cam_data)
        created.append((bpy.data.objects, cam))
        tmp.collection.objects.link(cam)
        tmp.camera = cam
        rot = np.column_stack([right, up, back])

        label_size = 0.045 * frame_h
        label_c = _text(tmp, "SD Preview Label Capture", label_size)
        label_s = _text(tmp, "SD Preview Label Simulation", label_size)
        created += [(bpy.data.objects, label_c), (bpy.data.curves, label_c.data),
                    (bpy.data.objects, label_s), (bpy.data.curves, label_s.data)]
        for ob in (label_c, label_s):
            ob.matrix_world = _matrix(rot, np.zeros(3))

        r = tmp.render
        r.engine = 'BLENDER_WORKBENCH'
        r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
        r.film_transparent = True
        r.use_stamp = False
        r.image_settings.file_format = 'OPEN_EXR'
        r.image_settings.exr_codec = 'NONE'
        r.image_settings.color_mode = 'RGBA'
        r.use_compositing = False
        r.use_sequencer = False
        shading = tmp.display.shading
        shading.light = 'STUDIO'
        shading.color_type = 'OBJECT'
        for flag in ("show_shadows", "show_cavity", "show_object_outline", "show_specular_highlight"):
            if hasattr(shading, flag):
                setattr(shading, flag, flag == "show_specular_highlight")
        tmp.display.render_aa = 'FXAA'
        tmp.view_settings.view_transform = 'Standard'
        tmp.view_settings.look = 'None'

        alpha = np.empty((len(cells), h, w), dtype=np.float32)
        rgb_cells = np.empty((len(cells), h, w, 3), dtype=np.float32)
        t_render = time.perf_counter()
        for i, (f, rc) in enumerate(zip(cells, root_c)):
            tmp.frame_set(f)
            centre = rc.copy()
            centre -= (rc @ right) * right  # keep the capture root's position along `right` only
            centre += (rc @ right - d / 2.0) * right
            centre[2] = zc
            cam.matrix_world = _matrix(rot, centre + back * depth)
            top = zc + frame_h / 2.0 - LABEL_BAND * frame_h / 2.0
            label_c.location = tuple(centre - right * (d / 2.0) + up * (top - zc) + back * (depth * 0.5))
            label_s.location = tuple(centre + right * (d / 2.0) + up * (top - zc) + back * (depth * 0.5))
            label_c.data.body = f"Capture  {f}"
            label_s.data.body = f"Stunt Double  {f}"
            r.filepath = os.path.join(tmpdir.name, f"cell_{i:03d}")
            _render_still(tmp)
            path = r.filepath + ".exr"
            px = _read_pixels(path, w, h)
            alpha[i] = px[..., 3]
            rgb_cells[i] = px[..., :3]
            if report is not None:
                report(f"Stunt Double: preview frame {f} ({i + 1}/{len(cells)})")
        render_seconds = time.perf_counter() - t_render

        # Compose: background, a floor line per half, the divider, then the figures (premultiplied).
        floor_row = int(round((zc + frame_h / 2.0 - floor) / frame_h * h))
        columns = max(1, min(int(columns), len(cells)))
        rows = int(math.ceil(len(cells) / columns))
        sheet = np.empty((rows * h, columns * w, 3), dtype=np.float32)
        sheet[:] = _srgb_inverse(BACKGROUND)
        for i in range(len(cells)):
            y0, x0 = (i // columns) * h, (i % columns) * w
            cell = sheet[y0:y0 + h, x0:x0 + w]
            if 0 <= floor_row < h:
                cell[floor_row:min(h, floor_row + 2)] = _srgb_inverse(FLOOR)
            cell[:, w // 2 - 1:w // 2 + 1] = _srgb_inverse(DIVIDER)
            a = alpha[i][..., None]
            cell[:] = rgb_cells[i] + cell * (1.0 - a)
            cell[:, :1] = cell[:1, :] = 0.0  # thin cell borders
        write_png(filepath, (_linear_to_srgb(sheet) * 255.0 + 0.5).astype(np.uint8))
    finally:
        try:
            bpy.data.scenes.remove(tmp)
        except ReferenceError:
            pass
        # Objects first, then the data they used.
        for coll, block in sorted(reversed(created), key=lambda e: e[0] is not bpy.data.objects):
            try:
                coll.remove(block)
            except (ReferenceError, RuntimeError):
                pass
        if not had_render_result and "Render Result" in bpy.data.images:
            try:
                img = bpy.data.images["Render Result"]
                img.user_clear()  # Blender 3.x gives the render result a user; removing it would complain
                bpy.data.images.remove(img)
            except (ReferenceError, RuntimeError):
                pass
        tmpdir.cleanup()
        scene.frame_set(user_frame[0], subframe=user_frame[1])
    seconds = time.perf_counter() - started
    result = PreviewResult(filepath=filepath, frames=cells, seconds=seconds, render_seconds=render_seconds,
                           cell_size=(w, h), columns=columns, alpha=alpha)
    if report is not None:
        report(f"Stunt Double: preview of {len(cells)} frames at {w}x{h} written to {filepath} in {seconds:.2f} s "
               f"(rendering {render_seconds:.2f} s)")
    return result


def _render_still(scene) -> None:
    """Render ``scene`` at its current frame and write the still.

    The scene must also be the context scene: given only ``scene=`` the render
    pipeline skips the animation of a scene that is not the context's.
    """
    if hasattr(bpy.context, "temp_override"):  # Blender 3.2+
        with bpy.context.temp_override(scene=scene):
            bpy.ops.render.render(write_still=True, scene=scene.name)
    else:
        bpy.ops.render.render({"scene": scene}, write_still=True, scene=scene.name)


def _depsgraph(scene):
    """The evaluated depsgraph of ``scene``'s first view layer (``frame_set`` creates it)."""
    view_layer = scene.view_layers[0]
    depsgraph = view_layer.depsgraph
    if depsgraph is None:
        if hasattr(scene, "evaluated_depsgraph_get"):
            depsgraph = scene.evaluated_depsgraph_get(view_layer)
        else:
            raise StuntDoubleError("the preview scene could not be evaluated")
    return depsgraph


def bake_floor(obj, fallback: float) -> float:
    track = bake.find_track(obj)
    action = track.strips[0].action if track is not None and len(track.strips) else None
    meta = action.get("stunt_double") if action is not None else None
    if meta is not None and "floor_height" in meta:
        return float(meta["floor_height"])
    return fallback


def _srgb_inverse(c) -> np.ndarray:
    c = np.asarray(c, dtype=np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _matrix(rot: np.ndarray, loc: np.ndarray):
    from mathutils import Matrix

    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = loc
    return Matrix([list(row) for row in m])
