"""Real-window tests: Debian's Blender 3.4 under Xvfb with the add-on enabled as a legacy add-on.

One Blender instance runs for the whole module. ``driver.py`` (inside Blender)
executes commands this file writes into a control folder; real input goes in
with xdotool (sidebar tab, Esc, Ctrl+Z, Ctrl+Shift+Z) and screenshots come out
with ImageMagick's ``import -window root`` into ``out/gui/``.

Run with ``make test-gui`` (it installs the Debian packages and fetches the
mujoco-core wheel for Blender's Python first). Skips only when no ``blender``,
``Xvfb``, ``xdotool`` or ``import`` can be found after that.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
OUT = Path(os.environ.get("STUNT_DOUBLE_GUI_OUT", REPO / "out" / "gui"))
CACHE = Path(os.environ.get("STUNT_DOUBLE_GUI_CACHE", REPO / "build" / "gui"))
SCREEN = (1600, 1000)
ADDON_FILES = ("__init__.py", "blender_manifest.toml", "addon", "operators", "panels", "sim")
MODULE = "stunt_double"
TIMEOUT = 60.0

MAIN_PROPS = {"use_custom_range", "body_mass", "gain_mode", "settling_time", "joint_strength", "use_root_actuator",
              "root_settling_time", "root_strength", "recover_frames", "blend_in", "blend_out", "show_advanced"}
MAIN_OPS = {"stunt_double.simulate_range", "stunt_double.clear", "stunt_double.export_mjcf"}
VIEW_PROPS = {"show_ghost", "ghost_offset", "error_scale", "line_width", "preview_frames"}
VIEW_OPS = {"stunt_double.render_preview"}

sys.path.insert(0, str(REPO / "tools"))


def _missing_tools() -> list[str]:
    return [t for t in ("blender", "Xvfb", "xdotool", "import") if shutil.which(t) is None]


def _mujoco_site() -> Path | None:
    found = sorted(CACHE.glob("site-cp*/mujoco"))
    return found[-1].parent if found else None


class Gui:
    """The running Blender: commands, input and screenshots."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.control = root / "control"
        self.control.mkdir()
        self.n = 0
        self.display = None
        self.xvfb = None
        self.blender = None
        self.log = root / "blender.log"

    # processes -------------------------------------------------------------------------------
    def start(self, blend: Path, site: Path) -> None:
        r, w = os.pipe()
        self.xvfb = subprocess.Popen(
            ["Xvfb", "-displayfd", str(w), "-screen", "0", f"{SCREEN[0]}x{SCREEN[1]}x24", "-nolisten", "tcp"],
            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(w)
        with os.fdopen(r) as fh:
            self.display = ":" + fh.readline().strip()
        scripts = self.root / "scripts"
        addon = scripts / "addons" / MODULE
        addon.mkdir(parents=True)
        for name in ADDON_FILES:
            src = REPO / name
            (shutil.copytree(src, addon / name, ignore=shutil.ignore_patterns("__pycache__"))
             if src.is_dir() else shutil.copy2(src, addon / name))
        env = dict(os.environ, DISPLAY=self.display, BLENDER_USER_SCRIPTS=str(scripts),
                   BLENDER_USER_CONFIG=str(self.root / "config"), PYTHONPATH=str(site),
                   PYTHONDONTWRITEBYTECODE="1")
        env.pop("PYTHONHOME", None)
        self.env = env
        self.blender = subprocess.Popen(
            ["blender", "--factory-startup", "-noaudio", "-p", "0", "0", str(SCREEN[0]), str(SCREEN[1]),
             str(blend), "--python", str(HERE / "driver.py"), "--", str(self.control), MODULE],
            env=env, stdout=self.log.open("w"), stderr=subprocess.STDOUT)

    def stop(self) -> None:
        if self.blender is not None and self.blender.poll() is None:
            try:
                self.call("quit", timeout=5)
                self.blender.wait(10)
            except Exception:
                pass
            if self.blender.poll() is None:
                self.blender.kill()
                self.blender.wait()
        if self.xvfb is not None and self.xvfb.poll() is None:
            self.xvfb.terminate()
            self.xvfb.wait()

    # commands --------------------------------------------------------------------------------
    def call(self, op: str, timeout: float = TIMEOUT, **args):
        self.n += 1
        name = f"{self.n:04d}"
        tmp = self.control / f"cmd_{name}.tmp"
        tmp.write_text(json.dumps({"op": op, "args": args}))
        tmp.rename(self.control / f"cmd_{name}.json")
        res = self.control / f"res_{name}.json"
        deadline = time.monotonic() + timeout
        while not res.exists():
            if self.blender.poll() is not None:
                raise RuntimeError(f"Blender exited ({self.blender.returncode}) during {op!r}:\n{self.tail()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no answer to {op!r} within {timeout} s:\n{self.tail()}")
            time.sleep(0.05)
        out = json.loads(res.read_text())
        if not out["ok"]:
            raise RuntimeError(f"{op} failed in Blender: {out['error']}\n{out.get('traceback', '')}")
        return out["value"]

    def wait_for(self, what: str, check, timeout: float = TIMEOUT, interval: float = 0.1):
        deadline = time.monotonic() + timeout
        value = None
        while time.monotonic() < deadline:
            value = check()
            if value:
                return value
            time.sleep(interval)
        raise TimeoutError(f"timed out waiting for {what}; last: {value}\n{self.tail()}")

    def tail(self, n: int = 40) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    # input / output --------------------------------------------------------------------------
    def xdotool(self, *args: str) -> None:
        subprocess.run(["xdotool", *args], env=self.env, check=True, timeout=10)

    def key(self, keys: str, at: tuple[int, int]) -> None:
        self.xdotool("mousemove", str(at[0]), str(at[1]))
        time.sleep(0.15)
        self.xdotool("key", "--clearmodifiers", keys)

    def click(self, at: tuple[int, int]) -> None:
        self.xdotool("mousemove", str(at[0]), str(at[1]))
        time.sleep(0.1)
        self.xdotool("click", "1")

    def screenshot(self, name: str) -> np.ndarray:
        OUT.mkdir(parents=True, exist_ok=True)
        path = OUT / f"{name}.png"
        subprocess.run(["import", "-window", "root", str(path)], env=self.env, check=True, timeout=20)
        raw = subprocess.run(["convert", str(path), "-depth", "8", "rgb:-"], capture_output=True,
                             check=True, timeout=20).stdout
        return np.frombuffer(raw, dtype=np.uint8).reshape(SCREEN[1], SCREEN[0], 3)


def _centre(rect) -> tuple[int, int]:
    x, y, w, h = rect
    return int(x + w / 2), int(y + h / 2)


@pytest.fixture(scope="module")
def gui():
    missing = _missing_tools()
    if missing:
        pytest.skip(f"cannot run the GUI tests: {', '.join(missing)} not installed (make test-gui installs them)")
    site = _mujoco_site()
    if site is None:
        pytest.skip(f"no mujoco-core wheel unpacked under {CACHE} (make test-gui fetches it)")
    version = subprocess.run(["blender", "--version"], capture_output=True, text=True, timeout=60).stdout
    print(version.splitlines()[0] if version else "blender: unknown version")
    root = Path(tempfile.mkdtemp(prefix="stunt_double_gui_"))
    import synth_bvh

    # Long enough that the modal run spans several timer slices however fast the simulation gets.
    bvh = synth_bvh.write_bvh(synth_bvh.generate(motion="walk", duration=15.0, fps=30, naming="mixamo"),
                              root / "walk.bvh")
    blend = root / "start.blend"
    subprocess.run(["blender", "-b", "--factory-startup", "--python-expr",
                    "import bpy; bpy.ops.wm.read_homefile(use_empty=True); "
                    f"bpy.ops.wm.save_as_mainfile(filepath={str(blend)!r})"],
                   env=dict(os.environ, BLENDER_USER_CONFIG=str(root / "config")),
                   capture_output=True, check=True, timeout=120)
    g = Gui(root)
    g.bvh = bvh
    started = time.monotonic()
    g.start(blend, site)
    try:
        info = g.wait_for("Blender to start", lambda: _try(g, "ping"), timeout=90)
        print(f"Blender {info['version']} (Python {info['python']}) up in {time.monotonic() - started:.1f} s "
              f"on display {g.display}")
        yield g
    finally:
        g.stop()
        shutil.copy2(g.log, OUT / "blender.log") if OUT.is_dir() else None


def _try(g: Gui, op: str, **args):
    try:
        return g.call(op, timeout=2, **args)
    except TimeoutError:
        return None


def _drawn(g: Gui, panel: str, max_age: float = 5.0):
    probe = g.call("probe")
    entry = probe["drawn"].get(panel)
    if entry is None or entry["age"] > max_age:
        return None
    return {tuple(i) for i in entry["items"]}


def _items(drawn, kind):
    return {name for k, name in drawn if k == kind}


def _show_stunt_double_tab(g: Gui, layout) -> str:
    """Bring the Stunt Double tab forward as a user would: Ctrl+Tab cycles the sidebar's tabs, else click them."""
    sx, sy, sw, sh = layout["sidebar"]
    g.call("reset_probe")
    time.sleep(0.5)
    if _drawn(g, "main", max_age=60):
        return "already shown"
    # The tabs run down the sidebar's right edge: click along the strip until our panel draws.
    # (Ctrl+Tab would cycle them too, but over an armature it also toggles Pose Mode.)
    for y in range(sy + 10, sy + min(sh, 600), 12):
        g.call("reset_probe")
        g.click((sx + sw - 10, y))
        time.sleep(0.3)
        if _drawn(g, "main", max_age=60):
            return f"clicked tab at y={y}"
    raise AssertionError("could not bring the Stunt Double sidebar tab forward")


def test_01_sidebar_tab_draws_every_control(gui):
    # A softer double than the default, so the ghost's error colours vary along the walk.
    setup = gui.call("setup", bvh=str(gui.bvh), ghost_offset=[0.0, -0.9, 0.0], settings={"settling_time": 0.3})
    assert setup["import"] == ["FINISHED"]
    gui.armature = setup["armature"]
    time.sleep(0.5)
    layout = gui.call("layout")
    gui.layout = layout
    how = _show_stunt_double_tab(gui, layout)
    # Widen the sidebar by dragging its left edge, as an animator would for a long panel.
    for dx in (0, 2, 4, -2, 6):
        sx, sy, sw, sh = layout["sidebar"]
        if sw >= 330:
            break
        y = sy + sh // 2
        gui.xdotool("mousemove", str(sx + dx + 1), str(y))
        time.sleep(0.15)
        gui.xdotool("mousemove", str(sx + dx), str(y))
        time.sleep(0.3)
        gui.xdotool("mousedown", "1")
        for step in range(1, 13):
            gui.xdotool("mousemove", str(sx + dx - 12 * step), str(y))
            time.sleep(0.03)
        gui.xdotool("mouseup", "1")
        time.sleep(0.4)
        layout = gui.call("layout")
    gui.layout = layout
    print(f"Stunt Double tab shown ({how}); sidebar at {layout['sidebar']}")
    gui.xdotool("mousemove", str(_centre(layout["viewport"])[0]), str(_centre(layout["viewport"])[1]))
    time.sleep(0.6)
    main = _drawn(gui, "main")
    view = _drawn(gui, "view")
    assert main is not None and view is not None, "the panels' draw did not run"
    assert MAIN_PROPS <= _items(main, "prop"), f"missing: {MAIN_PROPS - _items(main, 'prop')}"
    assert MAIN_OPS <= _items(main, "operator"), f"missing: {MAIN_OPS - _items(main, 'operator')}"
    assert VIEW_PROPS <= _items(view, "prop"), f"missing: {VIEW_PROPS - _items(view, 'prop')}"
    assert VIEW_OPS <= _items(view, "operator")
    img = gui.screenshot("01_sidebar")
    x, y, w, h = layout["sidebar"]
    crop = img[y:y + h, x:x + w].reshape(-1, 3)
    colours = len(np.unique(crop, axis=0))
    print(f"sidebar crop {w}x{h}: {colours} colours, std {crop.std():.1f}")
    assert colours > 40 and crop.std() > 8, "the sidebar screenshot is blank"
    assert img.std() > 8


def test_02_simulate_reports_progress_and_escape_changes_nothing(gui):
    before = gui.call("census")
    gui.before = before
    assert gui.call("simulate", hold_at=0.3) == ["RUNNING_MODAL"]
    status = gui.wait_for("the run to reach 30 %", lambda: (s := gui.call("sim_status"))["held"] and s)
    assert status["n_progress"] >= 2 and max(status["progress"]) >= 20, status
    assert not status["returns"]
    time.sleep(1.5)
    gui.screenshot("02_progress")  # the viewport header reads "Stunt Double: simulating 'walk' 30% (Esc to cancel)"
    gui.key("Escape", _centre(gui.layout["viewport"]))
    status = gui.wait_for("Esc to cancel the run", lambda: (s := gui.call("sim_status"))["returns"] and s, timeout=15)
    gui.call("release")
    assert ["ESC", "PRESS"] in status["events"], status["events"]
    assert status["returns"] == [["CANCELLED"]] and status["cleanups"] >= 1
    assert not status["track"] and not status["has_result"]
    assert gui.call("census") == before
    print(f"cancelled at {max(status['progress'])} % after {status['n_progress']} progress updates")
    time.sleep(1.5)
    gui.screenshot("03_cancelled")


def test_03_simulate_to_completion_bakes_the_track(gui):
    assert gui.call("simulate") == ["RUNNING_MODAL"]
    t0 = time.monotonic()
    status = gui.wait_for("the run to finish", lambda: (s := gui.call("sim_status"))["returns"] and s, timeout=120)
    print(f"modal run finished in {time.monotonic() - t0:.1f} s, {status['n_progress']} progress updates, "
          f"mean error {status['last_mean_error']:.1f} mm")
    assert status["returns"] == [["FINISHED"]], status
    assert status["track"] and status["has_result"]
    assert status["n_progress"] >= 3 and status["progress"] == sorted(status["progress"])
    after = gui.call("census")
    gui.after = after
    assert after != gui.before
    assert any(t[0] == "Stunt Double" for t in after["objects"][gui.armature]["tracks"])
    gui.call("set_frame", frame=40)
    gui.call("frame_view", zoom_out=3)
    gui.call("reset_probe")
    time.sleep(0.8)
    probe = gui.wait_for("the ghost to draw", lambda: (p := gui.call("probe"))["overlay"].get("objects") and p,
                         timeout=10)
    ghost = probe["overlay"]["objects"][gui.armature]
    print(f"ghost at frame 40: {ghost['bones']} bones, error mean {ghost['mean_error_mm']:.1f} / "
          f"max {ghost['max_error_mm']:.1f} mm")
    assert ghost["bones"] >= 15 and probe["draw_handlers"] == 1
    assert _drawn(gui, "last_run") is not None
    gui.screenshot("04_baked_ghost")


def test_04_undo_and_redo_round_trip(gui):
    at = _centre(gui.layout["viewport"])
    gui.key("ctrl+z", at)
    gui.wait_for("Ctrl+Z to undo the bake", lambda: gui.call("census") == gui.before, timeout=15)
    # The viewport redraws without the ghost (there is no bake to compare with any more).
    gui.call("reset_probe")
    gui.wait_for("a redraw without the ghost",
                 lambda: (p := gui.call("probe"))["overlay"].get("objects") == {} and p["draws"], timeout=15)
    time.sleep(1.0)  # software OpenGL: let the whole window finish drawing
    gui.screenshot("05_undo")
    gui.key("ctrl+shift+z", at)
    gui.wait_for("Ctrl+Shift+Z to redo the bake", lambda: gui.call("census") == gui.after, timeout=15)
    gui.call("reset_probe")
    gui.wait_for("the ghost to come back", lambda: gui.call("probe")["overlay"].get("objects"), timeout=15)
    time.sleep(1.0)
    gui.screenshot("06_redo")


def test_05_save_reload_play(gui):
    path = gui.root / "baked.blend"
    assert gui.call("save", path=str(path)) == str(path)
    gui.call("open", path=str(path))
    opened = gui.wait_for("the file to load", lambda: gui.call("loaded"), timeout=30)
    assert opened["draw_handlers"] == 1 and opened["app_handlers"] == 2 and opened["cache"] == 0, opened
    assert gui.call("census") == gui.after
    pose = gui.call("pose", frame=60)
    print(f"frame 60: the baked pose differs from the capture by up to {pose['max_diff_to_capture'] * 1000:.1f} mm")
    assert pose["max_diff_to_capture"] > 1e-3
    gui.call("play", **{"from": 30})
    time.sleep(2.0)
    gui.screenshot("07_reloaded_playing")
    time.sleep(1.0)
    played = gui.call("stop")["frames"]
    frames = [f for f, _ in played]
    print(f"played {len(set(frames))} distinct frames in 3 s: {frames} (software OpenGL drops frames)")
    assert len(set(frames)) >= 5 and max(frames) > 30  # (playback loops at the end of the range)
    roots = np.array([p for _, p in played])
    assert np.ptp(roots, axis=0).max() > 0.1  # the figure moves
    probe = gui.call("probe")
    assert probe["draw_handlers"] == 1 and probe["app_handlers"] == 2
