"""The capture as the animator sees it: the armature sampled with Stunt Double's own tracks muted."""
from __future__ import annotations

from . import rig, tracks


def sample_without_bake(scene, obj, frame_start: int, frame_end: int, in_place_loops: bool) -> rig.RigSamples:
    """Sample ``obj`` over the range minus our own earlier result (and its next motion).

    Only what is ours is muted: whatever the user put on the same track still plays.

    Args:
        scene: the scene it plays in.
        obj: the armature.
        frame_start: first frame.
        frame_end: last frame.
        in_place_loops: detect an in-place loop and sample it travelling (plain runs only: layers and a
            hand-off mix in motions of their own).
    Returns:
        The samples.
    """
    muted = tracks.mute_own([obj])
    samples = None
    try:
        samples = rig.sample_rig(scene, obj, frame_start, frame_end, in_place_loops=in_place_loops)
        return samples
    finally:
        tracks.unmute(muted)
        if muted and (samples is None or samples.sampler == "frame_set"):  # evaluated with them muted
            scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)
