"""The GUI tests drive Debian's Blender 3.4 under Xvfb; they run only through ``make test-gui``.

``make test`` collects ``tests/`` with the bpy module already imported by
``tests/conftest.py``; these tests start their own Blender instead, so they are
left out unless ``STUNT_DOUBLE_GUI=1`` (set by ``make test-gui``, which also runs
pytest with ``--confcutdir tests/gui`` so that conftest is not loaded).
"""
import os

if os.environ.get("STUNT_DOUBLE_GUI") != "1":
    collect_ignore_glob = ["test_*.py"]
