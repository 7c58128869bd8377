"""What the importers' defaults get wrong, noticed on the armature about to be simulated (issue 11).

Notes, not refusals: each is shown in the run summary and the panel, and stored on the bake.
"""
from __future__ import annotations

from ..sim import plausibility


def notes(scene, obj, samples, animation_end: float | None, parts: list, height: float) -> tuple[str, ...]:
    """The notes on ``samples``; ``parts`` (``body_parts.recognise`` on the first captured frame) and ``height``
    (``humanoid.figure_height`` plus the head's top) as the sampler found them."""
    out = []
    hi = animation_end
    if hi is not None and samples.frame_end == scene.frame_end and hi > samples.frame_end + 1:
        out.append(f"the scene range ends at frame {scene.frame_end} and cuts the animation, which runs to frame "
                   f"{hi:g}: set the scene's End (or a custom Stunt Double range) to simulate the rest (the BVH "
                   "importer leaves scenes at 1-250 unless Update Scene Duration is ticked)")
    out += plausibility.figure_notes(parts, samples.world_heads, samples.world_rot, samples.fps,
                                     height, float(getattr(obj.stunt_double, "body_mass", 70.0)))
    return tuple(out)


