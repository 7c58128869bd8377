"""Batch bakes on Dask (issue 14): ``python -m stunt_double_batch batch`` on a real local cluster of 2
workers and on a separately started ``dask scheduler`` / ``dask worker`` pair.

The manifest has 14 jobs: two shots made here (.blend files: two Bandai armatures in one, a CMU armature in
the other), eight library clips cut short from the shared Bandai and CMU clips (BVH at 30 and 120 fps, and
one turned into glTF here), a shot naming a missing armature, a shot whose saved settings make the
simulation diverge, a shot with too short a timeout and a job with a bad setting. While it runs, the test
kills one job's Blender process (SIGKILL) and another job's Dask worker: both jobs must run again and
complete. Checked: every output
opens, every baked result is bit-identical to the single-shot CLI run in this process on the same input,
two jobs of the same clip bake bit-identically on whichever workers ran them (and on the separate
worker), the failures carry their message while the rest complete, the summary lists every job, and a
rerun skips the unchanged jobs.

dask comes from ``.venv/batch`` (``make test`` builds it; ``STUNT_DOUBLE_BATCH_SITE`` overrides), put on
the path of the batch's own processes only, so this test process stays as it is.
"""
from __future__ import annotations

import csv
import importlib
import json
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import bpy
import pytest
import synth_bvh
from conftest import DIST, REPO

import blender_env

CLIP_FRAMES = 24
CMU_FRAMES = 48  # 0.4 s at 120 fps
CMU_SCALE = 0.056444  # the cgspeed clips' units to metres
SETTINGS = {"blend_in": 3, "blend_out": 3, "recover_frames": 4}
VICTIM = "walks/walk_normal_001"  # its first Blender process is killed mid-run
WORKER_VICTIM = "walks/run_active_001"  # the Dask worker running it is killed mid-run


def _batch_site() -> Path | None:
    if os.environ.get("STUNT_DOUBLE_BATCH_SITE"):
        return Path(os.environ["STUNT_DOUBLE_BATCH_SITE"])
    found = sorted((REPO / ".venv" / "batch" / "lib").glob("python*/site-packages"))
    return found[-1] if found else None


@pytest.fixture(scope="module")
def batch_env() -> dict:
    site = _batch_site()
    if site is None or not (site / "distributed").is_dir():
        pytest.fail(f"dask is not installed for the batch tests (looked in {REPO / '.venv' / 'batch'}): "
                    "run `make test`, which builds .venv/batch, or set STUNT_DOUBLE_BATCH_SITE")
    # The Blender user folders of this session go along: the batch's Blender processes use the extension
    # installed there (and its bundled mujoco-core), as a studio's Blender with Stunt Double installed would.
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(site)])
    return env


def _cut_bvh(src: Path, dst: Path, frames: int) -> Path:
    head, motion = src.read_text().split("MOTION", 1)
    lines = motion.strip().splitlines()
    frame_time = next(ln for ln in lines[:3] if ln.startswith("Frame Time"))
    data = [ln for ln in lines if ln and ln[0] in "-0123456789."][:frames]
    dst.write_text(f"{head}MOTION\nFrames: {frames}\n{frame_time}\n" + "\n".join(data) + "\n")
    return dst


def _import(path: Path, scale: float = 0.01):
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, update_scene_fps=True,
                            update_scene_duration=True)
    return bpy.context.object


GLTF_EXPORT = """
import os, sys
import bpy
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.import_anim.bvh(filepath=sys.argv[1], global_scale=0.01, update_scene_fps=True, update_scene_duration=True)
walk, scene = bpy.context.object, bpy.context.scene
scene.frame_start, scene.frame_end = (int(f) for f in walk.animation_data.action.frame_range)
bpy.ops.export_scene.gltf(filepath=sys.argv[2], export_format='GLB', export_animations=True)
sys.stdout.flush()
os._exit(0)
"""


def _write_manifest(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, shared_data):
    """Clips, the shots (shot.blend: 'Hero' and 'Sidekick', simulated over frames 2-20; jump.blend: one CMU
    armature, frames 2-60), the failing jobs' inputs and the manifest."""
    root = tmp_path_factory.mktemp("batch")
    bandai = shared_data / "bvh" / "bandai_namco_dataset1"
    clips = root / "clips"
    clips.mkdir()
    for name in ("walk_normal_001", "run_active_001"):
        _cut_bvh(bandai / f"dataset-1_{name}.bvh", clips / f"{name}.bvh", CLIP_FRAMES)
    for folder, names, source, frames in (
            ("fights", ("dataset-1_kick_normal_001", "dataset-1_punch_normal_001"), bandai, CLIP_FRAMES),
            ("cmu", ("02_01",), shared_data / "bvh" / "cmu_cgspeed_motionbuilder", CMU_FRAMES),
            ("cmu", ("131_03",), shared_data / "bvh" / "cmu_cgspeed_3dsmax", CMU_FRAMES)):
        (root / folder).mkdir(exist_ok=True)
        for name in names:
            _cut_bvh(source / f"{name}.bvh", root / folder / f"{name.replace('dataset-1_', '')}.bvh", frames)
    solo = root / "solo"
    solo.mkdir()
    _cut_bvh(bandai / "dataset-1_walk_normal_001.bvh", solo / "walk_normal_001.bvh", CLIP_FRAMES)

    gl = root / "gl"
    gl.mkdir()
    # In a process of its own: after a glTF export, bpy 4.2 crashes at exit (exit code 139, the tests passed).
    subprocess.run([sys.executable, "-c", GLTF_EXPORT, str(solo / "walk_normal_001.bvh"), str(gl / "walk.glb")],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300)
    assert (gl / "walk.glb").is_file()

    bpy.ops.wm.read_homefile(use_empty=True)
    hero = _import(bandai / "dataset-1_kick_normal_001.bvh")
    hero.name = "Hero"
    sidekick = _import(bandai / "dataset-1_punch_normal_001.bvh")
    sidekick.name = "Sidekick"
    sidekick.location.x = 3.0
    shot = root / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(shot))

    # One CMU armature at 120 fps (the first 0.8 s of the playground clip 01_14): the job names no armature.
    bpy.ops.wm.read_homefile(use_empty=True)
    _import(_cut_bvh(shared_data / "bvh" / "cmu_cgspeed_motionbuilder" / "01_14.bvh", root / "jump_src.bvh", 96),
            CMU_SCALE).name = "Jumper"
    bpy.ops.wm.save_as_mainfile(filepath=str(root / "jump.blend"))

    # Stiff undamped servos, saved on the armature: the run blows up (as in test_bad_input).
    synth = synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=2.0, fps=30, naming="mixamo"),
                                root / "synth_walk.bvh")
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(synth), global_scale=1.0, update_scene_fps=True,
                            update_scene_duration=True)
    wild = bpy.context.object
    wild.stunt_double.gain_mode = "MANUAL"
    wild.stunt_double.joint_stiffness = 40.0
    wild.stunt_double.joint_damping = 0.0
    bpy.ops.wm.save_as_mainfile(filepath=str(root / "wild.blend"))
    defaults = "\n".join(f"{k} = {v}" for k, v in SETTINGS.items())
    manifest = _write_manifest(root / "shots.toml", f"""
[defaults]
{defaults}

[[shot]]
name = "hero"
blend = "shot.blend"
armatures = ["Hero", "Sidekick"]
start = 2
end = 20
joint_strength = 0.8

[[shot]]
name = "jump"
blend = "jump.blend"
start = 2
end = 60

[[shot]]
name = "diverges"
blend = "wild.blend"
start = 2
end = 40

[[shot]]
name = "too_slow"
blend = "shot.blend"
armatures = ["Hero"]
timeout = 0.3

[[shot]]
name = "missing_armature"
blend = "shot.blend"
armatures = ["Nobody"]

[[library]]
name = "walks"
clips = "clips"
scale = 0.01

[[library]]
name = "again"
clips = "solo/*.bvh"
scale = 0.01

[[library]]
name = "fights"
clips = "fights"
scale = 0.01

[[library]]
name = "cmu"
clips = "cmu/*.bvh"
scale = {CMU_SCALE}

[[library]]
name = "gltf"
clips = "gl/*.glb"

[[library]]
name = "bad_setting"
clips = "solo/*.bvh"
scale = 0.01
settling_time = 99.0
""")
    return {"root": root, "manifest": manifest, "shot": shot, "out": root / "out", "clips": clips}


def _batch(env, *args, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "stunt_double_batch", "batch", *map(str, args)], env=env,
                            cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return int(next(ln for ln in fh if ln.startswith("PPid:")).split()[1])


def _kill_mid_run(proc: subprocess.Popen, out: Path, limit: float = 300.0) -> dict:
    """As soon as each has started: SIGKILL VICTIM's first Blender process, and WORKER_VICTIM's Dask worker."""
    deadline = time.monotonic() + limit
    todo = {VICTIM: out / "jobs" / VICTIM / "attempt-1.pid", WORKER_VICTIM: out / "jobs" / WORKER_VICTIM /
            "attempt-1.pid"}
    killed = {}
    while todo and time.monotonic() < deadline and proc.poll() is None:
        for job, pidfile in list(todo.items()):
            text = pidfile.read_text().strip() if pidfile.is_file() else ""
            if not text:
                continue
            pid = int(text)
            if job == WORKER_VICTIM:
                worker = _parent(pid)
                assert worker != proc.pid  # the worker process, not the batch's own
                os.kill(worker, signal.SIGKILL)
                killed[job] = (pid, worker)
            else:
                os.kill(pid, signal.SIGKILL)
                killed[job] = pid
            del todo[job]
        time.sleep(0.02)
    assert not todo, f"{list(todo)} never started; batch output:\n{proc.communicate()[0]}"
    return killed


@pytest.fixture(scope="module")
def first_run(workspace, batch_env):
    out = workspace["out"]
    started = time.perf_counter()
    proc = _batch(batch_env, workspace["manifest"], "--workers", "2", "--out", out)
    killed = _kill_mid_run(proc, out)
    stdout, _ = proc.communicate(timeout=900)
    wall = time.perf_counter() - started
    print(stdout)
    records = {p.parent.relative_to(out / "jobs").as_posix(): json.loads(p.read_text())
               for p in (out / "jobs").rglob("record.json")}
    return {"code": proc.returncode, "stdout": stdout, "records": records, "killed": killed, "wall": wall}


# How the single-shot CLI reproduces each job that bakes: shots (armatures in turn, extra options) and clips
# (the clip file as the workspace cut it, its import scale; None: glTF).
SHOTS = {"hero": ("shot.blend", ("Hero", "Sidekick"), ["--start", "2", "--end", "20", "--joint-strength", "0.8"]),
         "jump": ("jump.blend", ("Jumper",), ["--start", "2", "--end", "60"])}
CLIPS = {"walks/walk_normal_001": ("clips/walk_normal_001.bvh", 0.01),
         "walks/run_active_001": ("clips/run_active_001.bvh", 0.01),
         "again/walk_normal_001": ("solo/walk_normal_001.bvh", 0.01),
         "fights/kick_normal_001": ("fights/kick_normal_001.bvh", 0.01),
         "fights/punch_normal_001": ("fights/punch_normal_001.bvh", 0.01),
         "cmu/02_01": ("cmu/02_01.bvh", CMU_SCALE),
         "cmu/131_03": ("cmu/131_03.bvh", CMU_SCALE),
         "gltf/walk": ("gl/walk.glb", None)}
OK_JOBS = set(SHOTS) | set(CLIPS)
FAILED_JOBS = {"missing_armature", "bad_setting/walk_normal_001", "diverges", "too_slow"}


def test_batch_reports_failures_and_completes_the_rest(first_run):
    assert first_run["code"] == 1, first_run["stdout"]  # some job failed, the batch still finished
    recs = first_run["records"]
    assert set(recs) == OK_JOBS | FAILED_JOBS
    assert {j for j, r in recs.items() if r["status"] == "ok"} == OK_JOBS, first_run["stdout"]
    assert "armature 'Nobody' not found" in recs["missing_armature"]["message"]
    assert "settling_time" in recs["bad_setting/walk_normal_001"]["message"]
    assert "diverged at frame" in recs["diverges"]["message"] and "nothing was baked" in recs["diverges"]["message"]
    assert recs["missing_armature"]["attempts"] == 1  # a bad input is not a crash: no retry
    assert recs["too_slow"]["message"] == "timed out after 0.3 s" and recs["too_slow"]["attempts"] == 1
    assert "local cluster of 2 workers" in first_run["stdout"]
    assert "FAILED  missing_armature: armature 'Nobody' not found" in first_run["stdout"]
    assert f"done {len(OK_JOBS)}  failed {len(FAILED_JOBS)}  running 0" in first_run["stdout"]
    running = [int(m) for m in re.findall(r"  running (\d+)  ", first_run["stdout"])]
    assert max(running) == 2  # both workers busy at once, one job per worker process
    workers = {r["worker"] for r in recs.values() if r.get("worker")}
    assert len(workers) >= 2, workers  # both workers took jobs (a restarted worker has a new address)


def test_killed_job_is_retried_and_completes(first_run, workspace):
    rec = first_run["records"][VICTIM]
    assert rec["status"] == "ok" and rec["attempts"] == 2, rec
    first_log = (workspace["out"] / "jobs" / VICTIM / "attempt-1.log")
    assert first_log.is_file()
    assert int((workspace["out"] / "jobs" / VICTIM / "attempt-1.pid").read_text()) == first_run["killed"][VICTIM]
    assert f"ok      {VICTIM} (" in first_run["stdout"] and "2 attempts" in first_run["stdout"]
    assert rec["worker_restarts"] == 0


def test_job_whose_worker_dies_runs_again_and_completes(first_run):
    rec = first_run["records"][WORKER_VICTIM]
    blender_pid, worker_pid = first_run["killed"][WORKER_VICTIM]
    assert rec["status"] == "ok" and rec["worker_restarts"] == 1, rec
    assert rec["attempts"] == 1  # Dask ran it again on a live worker, a fresh first attempt there
    assert f"ok      {WORKER_VICTIM} (" in first_run["stdout"] and "after its worker died" in first_run["stdout"]
    assert not Path(f"/proc/{blender_pid}").exists()  # its Blender went down with the worker
    assert not Path(f"/proc/{worker_pid}").exists()


def test_no_job_runs_again_after_its_record(first_run, workspace):
    """A worker that dies must not make Dask run the jobs it had finished once more (their results held on
    it): nothing in a job's folder is newer than its record, and the record's log is there."""
    for job, rec in first_run["records"].items():
        folder = workspace["out"] / "jobs" / job
        written = (folder / "record.json").stat().st_mtime
        later = [p.name for p in folder.iterdir() if p.is_file() and p.stat().st_mtime > written]
        assert not later, (job, later)
        if rec["status"] == "ok" or rec.get("exit_code") is not None:
            assert Path(rec["outputs"]["log"]).is_file(), job


def test_records_hold_settings_figures_and_versions(first_run, addon_module):
    rec = first_run["records"]["hero"]
    assert rec["settings"] == {**SETTINGS, "joint_strength": 0.8}
    assert rec["range"] == [2, 20]
    run, side = rec["armatures"]
    assert run["armature"] == "Hero" and (run["frame_start"], run["frame_end"]) == (2, 20)
    assert side["armature"] == "Sidekick" and (side["frame_start"], side["frame_end"]) == (2, 20)
    assert side["bake_sha256"] != run["bake_sha256"] and len(rec["outputs"]["previews"]) == 2
    assert 0 < run["mean_error_mm"] <= run["max_error_mm"] < 200
    assert run["meta"]["settings"]["joint_strength"] == pytest.approx(0.8)
    assert run["meta"]["settings"]["recover_frames"] == pytest.approx(4)
    assert isinstance(run["meta"]["glitch_frames"], list)
    assert run["release"] == {"end_target": "CAPTURE", "recover_from_frame": 16.0, "recover_frames": 4.0,
                              "blend_out_frames": 3.0, "end_frame": 20}
    assert rec["versions"]["blender"] == bpy.app.version_string
    assert rec["versions"]["mujoco"] == importlib.import_module("mujoco").__version__
    log = Path(rec["outputs"]["log"]).read_text()
    assert f"add-on {addon_module} (" in log  # the installed extension, not the source tree
    assert rec["versions"]["dask"] and rec["versions"]["mujoco"] and rec["versions"]["stunt_double"] == "0.1.0"
    assert len(rec["content_hash"]) == 64 and rec["wall_time_s"] > 0
    assert 0 < rec["cpu_time_s"] < 4 * rec["wall_time_s"]  # its Blender process's own CPU time
    for r in first_run["records"].values():
        if r["status"] == "ok":
            for png in r["outputs"]["previews"]:
                assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


SINGLE_SHOT_OPTIONS = ["--blend-in", "3", "--blend-out", "3", "--recover-frames", "4"]  # SETTINGS, as options


def _plain(value):
    return value.to_list() if hasattr(value, "to_list") else value.to_dict() if hasattr(value, "to_dict") \
        else float(value)


def _bake(action_io, action) -> tuple[str, dict]:
    """A bake as the record holds it: the keyframes' fingerprint and the bake's metadata (settings with the
    blend-in and -out, tracking figures, glitches, releases), through JSON as the record went."""
    meta = action.get("stunt_double")
    return action_io.action_fingerprint(action), json.loads(json.dumps(meta.to_dict(), default=_plain))


@pytest.mark.parametrize("job", sorted(SHOTS))
def test_shot_bake_is_bit_identical_to_the_single_shot_cli(job, first_run, workspace, addon, tmp_path, capsys):
    """The shot's input opened here, then `simulate` for each armature in turn, as `blender -b FILE -c
    stunt_double simulate` would run (the later armatures in the file the earlier one saved)."""
    rec = first_run["records"][job]
    blend, armatures, options = SHOTS[job]
    assert Path(rec["outputs"]["blend"]) == workspace["out"] / "jobs" / job / blend  # under --out
    action_io = importlib.import_module(addon.__name__ + ".addon.action_io")
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    bpy.ops.wm.open_mainfile(filepath=str(workspace["root"] / blend))
    assert not any(a.get("stunt_double") for a in bpy.data.actions)  # the input was never written
    assert [r["armature"] for r in rec["armatures"]] == list(armatures)
    for name, run in zip(armatures, rec["armatures"]):
        code = cli.main(["simulate", "--armature", name, *options, *SINGLE_SHOT_OPTIONS,
                         "--output", str(tmp_path / "cli.blend")])
        assert code == 0, capsys.readouterr().err
        assert _bake(action_io, bpy.data.actions[f"{name}_StuntDouble"]) == (run["bake_sha256"], run["meta"]), name


@pytest.mark.parametrize("job", sorted(CLIPS))
def test_clip_bake_is_bit_identical_to_the_single_shot_cli(job, first_run, workspace, addon, tmp_path, capsys):
    """A library clip: imported as an animator would (the clip's frame rate, the scene spanning the clip),
    then the same command."""
    rec = first_run["records"][job]
    clip, scale = CLIPS[job]
    action_io = importlib.import_module(addon.__name__ + ".addon.action_io")
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    if scale is None:  # glTF keys are in seconds: the scene at the clip's 30 keys per second
        scene.render.fps, scene.render.fps_base = 30, 1.0
        bpy.ops.import_scene.gltf(filepath=str(workspace["root"] / clip))
        obj = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    else:
        obj = _import(workspace["root"] / clip, scale)
    scene.frame_start, scene.frame_end = (int(round(f)) for f in obj.animation_data.action.frame_range)
    code = cli.main(["simulate", "--armature", obj.name, *SINGLE_SHOT_OPTIONS,
                     "--output", str(tmp_path / "clip.blend")])
    assert code == 0, capsys.readouterr().err
    run = rec["armatures"][0]
    assert _bake(action_io, bpy.data.actions[f"{obj.name}_StuntDouble"]) == (run["bake_sha256"], run["meta"])


def test_every_output_opens(first_run, workspace, addon):
    """Every baked .blend opens with its recorded bakes; every clip imports back with its skeleton and
    length; every contact sheet is a PNG."""
    action_io = importlib.import_module(addon.__name__ + ".addon.action_io")
    opened = 0
    for job in sorted(OK_JOBS):
        rec = first_run["records"][job]
        outs = rec["outputs"]
        if outs["blend"]:
            bpy.ops.wm.open_mainfile(filepath=outs["blend"])
            for run in rec["armatures"]:
                assert _bake(action_io, bpy.data.actions[run["action"]]) == (run["bake_sha256"], run["meta"]), job
            opened += 1
        if outs["clip"]:
            clip, scale = CLIPS[job]
            bpy.ops.wm.read_homefile(use_empty=True)
            src = workspace["root"] / clip
            if scale is None:
                bpy.ops.import_scene.gltf(filepath=outs["clip"])
                obj = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
                assert len(obj.data.bones) == len(_glb_motion(src)[0]), job
            else:
                obj = _import(Path(outs["clip"]), scale)
                joints = [ln.split()[1] for ln in src.read_text().splitlines()
                          if ln.strip().startswith(("ROOT", "JOINT"))]
                assert [b.name for b in obj.data.bones][:len(joints)] == joints, job
                frames = int(src.read_text().split("Frames:")[1].split()[0])
                assert f"Frames: {frames}\n" in Path(outs["clip"]).read_text(), job
            lo, hi = obj.animation_data.action.frame_range
            assert hi > lo, job  # it plays
            opened += 1
        assert len(outs["previews"]) == len(rec["armatures"]), job
        for png in outs["previews"]:
            assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    assert opened == len(OK_JOBS)


def test_library_clips_come_back_as_bvh_with_the_same_skeleton(first_run, workspace):
    for job in ("walks/walk_normal_001", "walks/run_active_001"):
        rec = first_run["records"][job]
        out = Path(rec["outputs"]["clip"])
        assert out.suffix == ".bvh" and rec["outputs"]["blend"] is None
        assert not list(out.parent.glob("*.blend"))  # the .blend was not asked for
        src = workspace["clips"] / out.name
        text = out.read_text()
        assert f"Frames: {CLIP_FRAMES}\n" in text
        assert "Frame Time: 0.033333" in text  # 30 fps, as the clip
        joints = [ln.split()[1] for ln in text.splitlines() if ln.strip().startswith(("ROOT", "JOINT"))]
        assert joints == [ln.split()[1] for ln in src.read_text().splitlines()
                          if ln.strip().startswith(("ROOT", "JOINT"))]
        # The clip's own axes and units (Y up, cm): every joint's offset as in the source.
        assert _offsets(text) == pytest.approx(_offsets(src.read_text()), abs=2e-4)
        first = [float(v) for v in text.split("Frame Time:")[1].splitlines()[1].split()]
        orig = [float(v) for v in src.read_text().split("Frame Time:")[1].splitlines()[1].split()]
        assert first[6:9] == pytest.approx(orig[6:9], abs=1e-3)  # the hips start where the capture does
        bpy.ops.wm.read_homefile(use_empty=True)
        obj = _import(out)  # it opens, and plays the simulated motion
        assert [b.name for b in obj.data.bones] == joints[:len(obj.data.bones)]
        assert obj.animation_data.action.frame_range[1] == pytest.approx(CLIP_FRAMES)


def _offsets(text: str) -> list[float]:
    """The joints' OFFSETs (End Sites left out: Blender gives zero-length end bones a length)."""
    out, owner = [], None
    for ln in text.split("MOTION")[0].splitlines():
        words = ln.split()
        if words[:1] in (["ROOT"], ["JOINT"], ["End"]):
            owner = words[0]
        elif words[:1] == ["OFFSET"] and owner != "End":
            out += [float(v) for v in words[1:]]
    return out


def _glb(path: Path) -> dict:
    data = path.read_bytes()
    length = int.from_bytes(data[12:16], "little")
    assert data[:4] == b"glTF" and data[16:20] == b"JSON"
    return json.loads(data[20:20 + length])


def _glb_motion(path: Path) -> tuple[list[str], int, float]:
    """(skin joint names, keys of the densest sampler, its end time in s)."""
    doc = _glb(path)
    joints = [doc["nodes"][j]["name"] for j in doc["skins"][0]["joints"]]
    inputs = [doc["accessors"][s["input"]] for s in doc["animations"][0]["samplers"]]
    dense = max(inputs, key=lambda a: a["count"])
    return joints, dense["count"], dense["max"][0]


def test_gltf_clip_comes_back_as_gltf_at_its_key_rate(first_run, workspace):
    rec = first_run["records"]["gltf/walk"]
    out = Path(rec["outputs"]["clip"])
    assert out.name == "walk.glb"
    joints, keys, end = _glb_motion(out)
    src_joints, src_keys, src_end = _glb_motion(workspace["root"] / "gl" / "walk.glb")
    assert joints == src_joints
    assert keys == src_keys == CLIP_FRAMES and end == pytest.approx(src_end, abs=1e-4)  # 30 keys per second
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(out))
    assert any(o.type == 'ARMATURE' for o in bpy.data.objects)


def test_same_job_bakes_bit_identically_on_any_worker(first_run, workspace):
    a, b = first_run["records"]["walks/walk_normal_001"], first_run["records"]["again/walk_normal_001"]
    assert a["armatures"][0]["bake_sha256"] == b["armatures"][0]["bake_sha256"]
    assert Path(a["outputs"]["clip"]).read_bytes() == Path(b["outputs"]["clip"]).read_bytes()
    assert a["armatures"][0]["bake_sha256"] != first_run["records"]["walks/run_active_001"]["armatures"][0][
        "bake_sha256"]


def test_summary_lists_every_job(first_run, workspace):
    out = workspace["out"]
    with open(out / "summary.csv", newline="") as fh:
        rows = {r["job"]: r for r in csv.DictReader(fh)}
    assert set(rows) == OK_JOBS | FAILED_JOBS
    assert rows["missing_armature"]["status"] == "failed" and "Nobody" in rows["missing_armature"]["message"]
    assert float(rows["hero"]["mean_error_mm"]) > 0
    html = (out / "summary.html").read_text()
    assert all(job in html for job in rows)
    sheets = sum(len(r["outputs"]["previews"]) for r in first_run["records"].values() if r["status"] == "ok")
    assert sheets == len(OK_JOBS) + 1  # one per armature: the shot has two
    assert html.count("data:image/png;base64,") == sheets  # inlined
    assert "src=\"http" not in html and "<link" not in html


def test_rerun_skips_unchanged_jobs(first_run, workspace, batch_env):
    out = workspace["out"]
    before = {j: (out / "jobs" / j / "record.json").read_text() for j in OK_JOBS}
    proc = _batch(batch_env, workspace["manifest"], "--workers", "2", "--out", out)
    stdout, _ = proc.communicate(timeout=600)
    assert proc.returncode == 1, stdout  # the failures are tried again and fail again
    assert f"{len(FAILED_JOBS)} job(s) to run" in stdout, stdout
    assert f"{len(OK_JOBS)} unchanged job(s) skipped" in stdout, stdout
    for job, text in before.items():
        assert (out / "jobs" / job / "record.json").read_text() == text
    with open(out / "summary.csv", newline="") as fh:
        rows = {r["job"]: r["status"] for r in csv.DictReader(fh)}
    assert rows == {**dict.fromkeys(OK_JOBS, "skipped"), **dict.fromkeys(FAILED_JOBS, "failed")}


def test_rerun_of_unchanged_jobs_takes_under_a_tenth_of_the_first_run(first_run, workspace, batch_env):
    """The manifest without its failing jobs: every job is unchanged, none runs, no cluster starts."""
    failing = {f'name = "{j.split("/")[0]}"' for j in FAILED_JOBS}
    text = workspace["manifest"].read_text()
    blocks = text.split("\n[[")
    kept = [blocks[0]] + [b for b in blocks[1:] if not any(f"\n{name}\n" in b + "\n" for name in failing)]
    assert len(kept) == len(blocks) - len(failing)
    manifest = _write_manifest(workspace["root"] / "unchanged.toml", "\n[[".join(kept))
    started = time.perf_counter()
    proc = _batch(batch_env, manifest, "--workers", "2", "--out", workspace["out"])
    stdout, _ = proc.communicate(timeout=300)
    seconds = time.perf_counter() - started
    assert proc.returncode == 0, stdout
    assert f"{len(OK_JOBS)} jobs: 0 baked, 0 failed, {len(OK_JOBS)} unchanged (skipped)" in stdout, stdout
    assert seconds < 0.1 * first_run["wall"], (seconds, first_run["wall"])


def test_same_manifest_on_a_separately_started_scheduler(workspace, batch_env, first_run, tmp_path):
    """A `dask scheduler` and a `dask worker` on localhost; the bake matches the local cluster's.

    This worker's Blender has no Stunt Double installed (empty user folders), so the batch loads the
    add-on from the source tree beside the batch package, with the venv's mujoco-core.
    """
    sched_file = tmp_path / "scheduler.json"
    env = dict(batch_env)
    for var in ("RESOURCES", "CONFIG", "SCRIPTS", "EXTENSIONS", "DATAFILES"):
        (tmp_path / "user" / var.lower()).mkdir(parents=True)
        env[f"BLENDER_USER_{var}"] = str(tmp_path / "user" / var.lower())
    common = {"env": env, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--scheduler-file", str(sched_file)], **common)
    worker = None
    try:
        deadline = time.monotonic() + 120
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                                   "--no-dashboard", "--name", "farm-worker"], **common)
        manifest = _write_manifest(workspace["root"] / "farm.toml", "[defaults]\n" + "\n".join(
            f"{k} = {v}" for k, v in SETTINGS.items()) + '\n[[library]]\nname = "again"\nclips = "solo/*.bvh"\n'
            "scale = 0.01\n")
        proc = _batch(batch_env, manifest, "--scheduler", address, "--out", tmp_path / "farm")
        stdout, _ = proc.communicate(timeout=600)
        assert proc.returncode == 0, stdout
        assert f"on {address}" in stdout
        rec = json.loads((tmp_path / "farm" / "jobs" / "again" / "walk_normal_001" / "record.json").read_text())
        local = first_run["records"]["again/walk_normal_001"]
        assert rec["status"] == "ok" and rec["worker"] != local["worker"]
        assert f"add-on stunt_double ({REPO})" in Path(rec["outputs"]["log"]).read_text()
        if rec["versions"]["mujoco"] == local["versions"]["mujoco"]:  # as in `make test`: the venv's = the bundled
            assert rec["armatures"][0]["bake_sha256"] == local["armatures"][0]["bake_sha256"]
    finally:
        for p in (worker, scheduler):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_bad_manifest_is_refused_before_anything_runs(workspace, batch_env, tmp_path):
    bad = _write_manifest(tmp_path / "bad.toml", '[[shot]]\nblend = "x.blend"\njoint_strenght = 1\n')
    proc = _batch(batch_env, bad)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert "unknown key(s) joint_strenght" in stdout
    assert not (tmp_path / "bad_batch").exists()


def test_a_blender_older_than_4_2_is_refused(workspace, batch_env, tmp_path):
    """`--blender` with Debian's Blender 3.4: shots need `blender -c` (4.2+), so the batch refuses it up front
    with the version it found, before any job runs. (No 4.2+ binary here to bake through: the binary mode's
    bakes are not run by this suite.)"""
    import shutil

    blender = shutil.which("blender")
    if blender is None:
        pytest.skip("no blender binary on PATH")
    sys.path.insert(0, str(REPO))
    from stunt_double_batch import cli

    version = cli.blender_version(blender)
    if version is None or version >= cli.MIN_BLENDER:
        pytest.skip(f"{blender} is Blender {version}: this test needs one older than 4.2")
    proc = _batch(batch_env, workspace["manifest"], "--blender", blender, "--out", tmp_path / "old")
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 2, stdout
    assert f"is Blender {version[0]}.{version[1]}; the batch needs Blender 4.2 or later" in stdout
    assert not (tmp_path / "old").exists()


def test_two_jobs_writing_one_file_are_refused(workspace):
    sys.path.insert(0, str(REPO))
    from stunt_double_batch import manifest

    clash = _write_manifest(workspace["root"] / "clash.toml", '[[shot]]\nname = "a"\nblend = "shot.blend"\n'
                            '[[shot]]\nname = "b"\nblend = "shot.blend"\n')
    with pytest.raises(manifest.ManifestError, match=r"would both write .*shot_stunt_double\.blend"):
        manifest.load(clash)
    jobs, out = manifest.load(clash, workspace["root"] / "elsewhere")  # under --out each has its own folder
    assert [j.output for j in jobs] == [str(out / "jobs" / n / "shot.blend") for n in ("a", "b")]


def test_content_hash_follows_inputs_settings_and_code(workspace):
    sys.path.insert(0, str(REPO))
    from stunt_double_batch import hashing, manifest

    jobs, _ = manifest.load(workspace["manifest"], workspace["out"])
    ident = {"stunt_double": "0.1.0", "sources": hashing.source_digest(REPO), "engine": {}}
    base = {j.id: hashing.job_hash(j, ident) for j in jobs}
    assert base == {j.id: hashing.job_hash(j, ident) for j in manifest.load(workspace["manifest"],
                                                                              workspace["out"])[0]}
    hero = next(j for j in jobs if j.id == "hero")
    hero.settings = {**hero.settings, "joint_strength": 0.7}
    assert hashing.job_hash(hero, ident) != base["hero"]
    assert hashing.job_hash(jobs[0], {**ident, "stunt_double": "0.2.0"}) != base[jobs[0].id]
    assert hashing.job_hash(jobs[0], {**ident, "sources": "0" * 64}) != base[jobs[0].id]


def test_batch_package_stays_out_of_the_extension():
    with zipfile.ZipFile(blender_env.find_extension_zip(DIST)) as zf:
        names = zf.namelist()
    assert not any(n.startswith("stunt_double_batch/") or "dask" in n for n in names)
    assert "addon/cli.py" in names
    source = (REPO / "stunt_double_batch").rglob("*.py")
    offenders = [p.name for p in source if p.name != "blender_task.py" and "import bpy" in p.read_text()]
    assert not offenders  # bpy only inside the Blender process
