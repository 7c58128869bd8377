"""Tests for tools/synth_bvh.py: file format, ground contact, gait, jump, determinism, units.

Plain pytest + numpy; no bpy. The BVH parser below is deliberately independent of the writer.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parent.parent / "tools" / "synth_bvh.py"
_spec = importlib.util.spec_from_file_location("synth_bvh", _PATH)
synth_bvh = importlib.util.module_from_spec(_spec)
sys.modules["synth_bvh"] = synth_bvh  # dataclasses need the module registered
_spec.loader.exec_module(synth_bvh)

MOTIONS = ("walk", "run", "idle", "jump")
NAMINGS = ("mixamo", "cmu", "unity", "rigify", "unknown")
DURATION = {"walk": 4.0, "run": 4.0, "idle": 4.0, "jump": 3.0}


def parse_bvh(text: str) -> dict:
    """Minimal BVH reader: joints, parents, offsets, channels, end sites and the frame matrix."""
    tokens = text.split()
    assert tokens[0] == "HIERARCHY", "file must start with HIERARCHY"
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    end_sites = 0
    stack: list[int] = []  # joint index per open brace; -2 marks an End Site block
    i = 1
    pending: int | None = None
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            assert (tok == "ROOT") == (not names), "exactly one ROOT, first"
            parent = next((s for s in reversed(stack) if s >= 0), -1)
            names.append(tokens[i + 1])
            parents.append(parent)
            offsets.append([])
            channels.append([])
            pending = len(names) - 1
            i += 2
        elif tok == "End" and tokens[i + 1] == "Site":
            end_sites += 1
            pending = -2
            i += 2
        elif tok == "{":
            assert pending is not None, "brace without a joint"
            stack.append(pending)
            pending = None
            i += 1
        elif tok == "}":
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            vals = [float(v) for v in tokens[i + 1 : i + 4]]
            if stack[-1] >= 0:
                offsets[stack[-1]] = vals
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            channels[stack[-1]] = tokens[i + 2 : i + 2 + n]
            assert all(c[1:] in ("position", "rotation") and c[0] in "XYZ" for c in channels[stack[-1]])
            i += 2 + n
        else:
            raise AssertionError(f"unexpected token {tok!r}")
    assert not stack, "unbalanced braces"
    assert tokens[i + 1] == "Frames:" and tokens[i + 3] == "Frame" and tokens[i + 4] == "Time:"
    n_frames = int(tokens[i + 2])
    frame_time = float(tokens[i + 5])
    motion_lines = [ln for ln in text.split("MOTION", 1)[1].strip().splitlines()[2:] if ln.strip()]
    width = sum(len(c) for c in channels)
    rows = [[float(v) for v in ln.split()] for ln in motion_lines]
    assert all(len(r) == width for r in rows), "every frame must hold the declared channel count"
    return {
        "names": names, "parents": parents, "offsets": np.array(offsets), "channels": channels,
        "end_sites": end_sites, "n_frames": n_frames, "frame_time": frame_time,
        "frames": np.array(rows).reshape(len(rows), width),
    }  # fmt: skip


@pytest.fixture(scope="module")
def clips() -> dict[str, synth_bvh.Clip]:
    return {m: synth_bvh.generate(m, duration=DURATION[m]) for m in MOTIONS}


@pytest.fixture(scope="module")
def fk(clips) -> dict[str, dict[str, np.ndarray]]:
    return {m: synth_bvh.forward_kinematics(c) for m, c in clips.items()}


def _foot_points(clip, pos, side: str) -> np.ndarray:
    """(3, F, 3): ankle, ball and toe tip of one foot."""
    r = clip.roles
    return np.stack([pos[r[f"{side}_foot"]], pos[r[f"{side}_toes"]], pos[r[f"{side}_toes"] + "_end"]])


def _contact_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return list(zip(edges[::2], edges[1::2]))


@pytest.mark.parametrize("naming", NAMINGS)
@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("all_pos", [False, True])
def test_every_naming_and_motion_writes_parseable_bvh(tmp_path, naming, motion, all_pos):
    clip = synth_bvh.generate(motion, duration=DURATION[motion], naming=naming, all_joint_positions=all_pos)
    path = synth_bvh.write_bvh(clip, tmp_path / f"{motion}_{naming}.bvh")
    bvh = parse_bvh(path.read_text())
    assert bvh["names"] == clip.names
    assert 20 <= len(bvh["names"]) <= 23
    assert len(set(bvh["names"])) == len(bvh["names"])
    assert bvh["parents"] == clip.parents
    assert bvh["end_sites"] == 5  # head, two hands, two toes
    assert bvh["n_frames"] == bvh["frames"].shape[0] == round(DURATION[motion] * 30)
    assert bvh["frame_time"] == pytest.approx(1 / 30, rel=1e-6)
    assert np.allclose(bvh["frames"], clip.frames, atol=1e-6)
    assert np.allclose(bvh["offsets"], clip.offsets, atol=1e-6)
    root_channels = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert bvh["channels"][0] == root_channels
    expected = 6 if all_pos else 3
    assert all(len(c) == expected for c in bvh["channels"][1:])
    if all_pos:  # Bandai style: position channels equal the offsets
        for sl, off in zip(clip.channel_slices()[1:], clip.offsets[1:]):
            assert np.allclose(clip.frames[:, sl][:, :3], off)


def test_naming_conventions():
    names = {n: synth_bvh.joint_names(n) for n in NAMINGS}
    assert names["mixamo"]["hips"] == "mixamorig:Hips"
    assert names["mixamo"]["left_upper_leg"] == "mixamorig:LeftUpLeg"
    assert names["cmu"]["spine"] == "LowerBack" and names["cmu"]["left_toes"] == "LeftToeBase"
    assert names["unity"]["right_lower_arm"] == "LowerArm_R" and names["unity"]["left_toes"] == "Toes_L"
    assert names["rigify"]["left_upper_leg"] == "DEF-thigh.L" and names["rigify"]["head"] == "DEF-spine.006"
    assert names["unknown"]["hips"] == "j00" and all(v.startswith("j") for v in names["unknown"].values())


def test_skeleton_proportions_and_axes(clips, fk):
    clip, pos = clips["idle"], fk["idle"]
    r = clip.roles
    head_top = pos[r["head"] + "_end"][0]
    assert head_top[1] == pytest.approx(1.75, abs=0.04)  # standing height ~ body height
    assert pos[r["left_upper_arm"]][0, 0] > 0 > pos[r["right_upper_arm"]][0, 0]  # left is +X
    toe = pos[r["left_toes"] + "_end"][0] - pos[r["left_foot"]][0]
    assert toe[2] > 0.15  # faces +Z
    tall = synth_bvh.generate("idle", height=1.5)
    assert np.allclose(tall.offsets, clip.offsets * 1.5 / 1.75)


@pytest.mark.parametrize("motion", MOTIONS)
def test_feet_touch_but_never_penetrate_floor(clips, fk, motion):
    clip, pos = clips[motion], fk[motion]
    for side in ("left", "right"):
        lowest = _foot_points(clip, pos, side)[..., 1].min(axis=0)
        assert lowest.min() >= -0.005
        assert abs(lowest.min()) <= 0.005
    # Every body point stays above the floor.
    assert min(p[:, 1].min() for p in pos.values()) >= -0.005


def test_walk_speed_and_planted_feet(clips, fk):
    clip, pos = clips["walk"], fk["walk"]
    root = pos[clip.roles["hips"]]
    t = (clip.n_frames - 1) * clip.frame_time
    assert (root[-1, 2] - root[0, 2]) / t >= 1.2
    assert np.abs(root[:, 0]).max() < 0.05  # straight line along +Z
    for side in ("left", "right"):
        ankle, ball, tip = _foot_points(clip, pos, side)
        runs = _contact_runs(tip[:, 1] < 0.01)
        assert len(runs) >= 3
        for a, b in runs:
            xz = ball[a:b][:, [0, 2]]
            assert np.linalg.norm(xz - xz[0], axis=1).max() < 0.02, f"{side} foot slides in frames {a}-{b}"
        # The foot lies flat during each stance: the ankle comes down to its standing height.
        flat = fk["idle"][clips["idle"].roles[f"{side}_foot"]][0, 1]
        for a, b in runs:
            if b - a > 5:
                assert abs(ankle[a:b, 1].min() - flat) < 0.003


def test_walk_gait_features(clips, fk):
    clip, pos = clips["walk"], fk["walk"]
    r = clip.roles
    left_tip = pos[r["left_toes"] + "_end"][:, 1]
    right_tip = pos[r["right_toes"] + "_end"][:, 1]
    assert ((left_tip < 0.01) & (right_tip < 0.01)).any()  # double support
    assert not ((left_tip > 0.01) & (right_tip > 0.01)).any()  # never both feet in the air

    def knee_flex(side: str) -> np.ndarray:
        u = pos[r[f"{side}_upper_leg"]] - pos[r[f"{side}_lower_leg"]]
        v = pos[r[f"{side}_foot"]] - pos[r[f"{side}_lower_leg"]]
        cos = np.sum(u * v, 1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        return 180.0 - np.degrees(np.arccos(np.clip(cos, -1, 1)))

    assert knee_flex("left").max() > 45.0  # swing-phase knee flexion
    bob = pos[r["hips"]][:, 1]
    assert 0.02 < bob.max() - bob.min() < 0.08
    # Arms swing in opposition to the legs: left hand forward while the right foot is forward.
    rel_hand = pos[r["left_hand"]][:, 2] - pos[r["hips"]][:, 2]
    rel_foot = pos[r["right_foot"]][:, 2] - pos[r["hips"]][:, 2]
    assert np.corrcoef(rel_hand, rel_foot)[0, 1] > 0.5


def test_run_has_flight_phase(clips, fk):
    clip, pos = clips["run"], fk["run"]
    r = clip.roles
    root = pos[r["hips"]]
    assert (root[-1, 2] - root[0, 2]) / ((clip.n_frames - 1) * clip.frame_time) >= 2.5
    low = [_foot_points(clip, pos, s)[..., 1].min(axis=0) for s in ("left", "right")]
    assert ((low[0] > 0.01) & (low[1] > 0.01)).sum() >= 6


def test_jump_rises_and_lands(clips, fk):
    clip, pos = clips["jump"], fk["jump"]
    r = clip.roles
    root = pos[r["hips"]][:, 1]
    assert root.max() - root[0] >= 0.25
    assert root.min() < root[0] - 0.1  # crouch before take-off
    low = np.minimum(*[_foot_points(clip, pos, s)[..., 1].min(axis=0) for s in ("left", "right")])
    assert low.max() > 0.15  # both feet well off the floor at the apex
    assert abs(low[-1]) < 0.005 and abs(root[-1] - root[0]) < 0.01  # back to standing


def test_idle_stays_in_place(clips, fk):
    pos = fk["idle"]
    root = pos[clips["idle"].roles["hips"]]
    assert np.ptp(root, axis=0).max() < 0.05


@pytest.mark.parametrize("motion", MOTIONS)
def test_smooth_and_loopable(clips, motion):
    frames = clips[motion].frames[:, 3:]  # rotations (plus constant positions)
    assert np.abs(np.diff(frames, axis=0)).max() < 35.0  # no Euler flips or pops
    if motion in ("walk", "run", "idle"):  # the last frame flows back into the first one
        wrap = np.abs((frames[0] - frames[-1] + 180.0) % 360.0 - 180.0)
        assert wrap.max() <= np.abs(np.diff(frames, axis=0)).max() + 1e-6


def test_deterministic_bytes(tmp_path):
    a = synth_bvh.write_bvh(synth_bvh.generate("walk", naming="mixamo"), tmp_path / "a.bvh")
    b = synth_bvh.write_bvh(synth_bvh.generate("walk", naming="mixamo"), tmp_path / "b.bvh")
    assert a.read_bytes() == b.read_bytes()
    c = synth_bvh.write_bvh(synth_bvh.generate("walk", naming="mixamo", seed=1), tmp_path / "c.bvh")
    assert c.read_bytes() != a.read_bytes()


def test_cli_matches_api(tmp_path):
    out = tmp_path / "cli.bvh"
    assert synth_bvh.main(["--motion", "run", "--duration", "2", "--naming", "cmu", "-o", str(out)]) == 0
    api = synth_bvh.write_bvh(synth_bvh.generate("run", duration=2, naming="cmu"), tmp_path / "api.bvh")
    assert out.read_bytes() == api.read_bytes()


def test_units_scale_lengths_only():
    m = synth_bvh.generate("walk")
    cm = synth_bvh.generate("walk", units=100)
    assert np.allclose(cm.offsets, 100 * m.offsets)
    assert all(np.allclose(cm.end_sites[j], 100 * m.end_sites[j]) for j in m.end_sites)
    assert np.allclose(cm.frames[:, :3], 100 * m.frames[:, :3])
    assert np.allclose(cm.frames[:, 3:], m.frames[:, 3:])


def test_rotation_orders_give_same_pose():
    a = synth_bvh.generate("jump", duration=3.0, order="ZXY")
    b = synth_bvh.generate("jump", duration=3.0, order="ZYX")
    assert b.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    pa, pb = synth_bvh.forward_kinematics(a), synth_bvh.forward_kinematics(b)
    assert max(np.abs(pa[k] - pb[k]).max() for k in pa) < 1e-9


def test_forward_kinematics_matches_parsed_file(tmp_path, clips):
    """FK on the written (rounded) file agrees with the in-memory clip to well under a millimetre."""
    clip = clips["walk"]
    bvh = parse_bvh(synth_bvh.write_bvh(clip, tmp_path / "w.bvh").read_text())
    reread = synth_bvh.Clip(names=bvh["names"], parents=bvh["parents"], offsets=bvh["offsets"],
                            end_sites=clip.end_sites, channels=[tuple(c) for c in bvh["channels"]],
                            frames=bvh["frames"], frame_time=bvh["frame_time"])  # fmt: skip
    pa, pb = synth_bvh.forward_kinematics(clip), synth_bvh.forward_kinematics(reread)
    assert max(np.abs(pa[k] - pb[k]).max() for k in pa) < 1e-4


def test_bad_arguments():
    with pytest.raises(ValueError):
        synth_bvh.generate("dance")
    with pytest.raises(ValueError):
        synth_bvh.generate(naming="bogus")
    with pytest.raises(ValueError):
        synth_bvh.generate(order="XXY")
