# Stunt Double: build, test, demo and bench.
# Only Python 3.11 and make are needed; everything else comes from PyPI into .venv/.

PYTHON ?= python3.11
VENV := .venv
BPY_42 := 4.2.23
BPY_50 := 5.0.1
# The numpy that Blender 4.2-5.0 ship; without the pin pip pulls numpy 2 beside bpy 4.2.
NUMPY := 1.26.4
# mujoco-core: the release the zips bundle (blender_manifest.toml) and the oldest one still supported.
# The suite runs on the engine its zip bundles, so the 4.0.1 run uses zips built with --mujoco $(MUJOCO_OLD).
MUJOCO := 4.1.0
MUJOCO_OLD := 4.0.1
DIST_OLD := dist-mj401
RUFF := 0.17.7
PY42 := $(VENV)/bpy42/bin/python
PY50 := $(VENV)/bpy50/bin/python
BVH ?=
SCENE ?=
PYTEST_ARGS ?= -q

SOURCES := $(shell find __init__.py blender_manifest.toml README.md addon operators panels sim -type f \
             \( -name '*.py' -o -name '*.toml' -o -name '*.md' \) 2>/dev/null)

.PHONY: all venv extension lint test test-42 test-50 test-50-old test-gui demo bench clean help

all: test

help:
	@echo "make demo       simulate a built-in walk (or BVH=clip.bvh) and save out/demo.blend"
	@echo "make demo SCENE=obstacle|wall|topple|kick|car|ledge|boxes|tunnel|layers|handoff   a stunt scene -> out/<name>.blend"
	@echo "make test       build the extension and run the suite on bpy $(BPY_42) and $(BPY_50) with mujoco-core $(MUJOCO),"
	@echo "                and on bpy $(BPY_50) with mujoco-core $(MUJOCO_OLD)"
	@echo "make extension  build and validate dist/stunt_double-*.zip"
	@echo "make lint       ruff $(RUFF) on the shipped code (rules in pyproject.toml)"
	@echo "make test-gui   real-window tests: Debian's Blender 3.4 under Xvfb, screenshots in out/gui/"
	@echo "make bench      print speed ratios on mujoco-core $(MUJOCO) and $(MUJOCO_OLD) side by side"
	@echo "make bench-memory  peak memory against figures, frames and repeated runs"

$(VENV)/bpy42/.ready:
	$(PYTHON) -m venv $(VENV)/bpy42
	$(PY42) -m pip install --quiet --disable-pip-version-check "bpy==$(BPY_42)" "numpy==$(NUMPY)" \
		"mujoco-core==$(MUJOCO)" pytest
	touch $@

$(VENV)/bpy50/.ready:
	$(PYTHON) -m venv $(VENV)/bpy50
	$(PY50) -m pip install --quiet --disable-pip-version-check "bpy==$(BPY_50)" "numpy==$(NUMPY)" \
		"mujoco-core==$(MUJOCO)" pytest
	touch $@

venv: $(VENV)/bpy42/.ready $(VENV)/bpy50/.ready

# issue 14: dask for `stunt-double batch`, in its own venv; tests/test_batch.py puts its site-packages on the
# batch processes' path (both bpy venvs are Python 3.11, like this one).
DASK := 2026.8.0
$(VENV)/batch/.ready:
	$(PYTHON) -m venv $(VENV)/batch && $(VENV)/batch/bin/python -m pip install --quiet --disable-pip-version-check "dask[distributed]==$(DASK)"
	touch $@

test-42 test-50 test-50-old: $(VENV)/batch/.ready

$(VENV)/lint/.ready:
	$(PYTHON) -m venv $(VENV)/lint
	$(VENV)/lint/bin/python -m pip install --quiet --disable-pip-version-check "ruff==$(RUFF)"
	touch $@

# The shipped code only (what the zips hold); the rule set is [tool.ruff.lint] in pyproject.toml.
lint: $(VENV)/lint/.ready
	$(VENV)/lint/bin/ruff check __init__.py addon operators panels sim stunt_double_batch

dist/.built: $(VENV)/bpy50/.ready $(SOURCES)
	$(PY50) tools/build_extension.py --blender-python $(PY50) --output-dir dist
	touch $@

$(DIST_OLD)/.built: $(VENV)/bpy50/.ready $(SOURCES)
	$(PY50) tools/build_extension.py --blender-python $(PY50) --output-dir $(DIST_OLD) --mujoco $(MUJOCO_OLD)
	touch $@

extension: dist/.built

test-42: $(VENV)/bpy42/.ready dist/.built
	cd tests && STUNT_DOUBLE_DIST=$(CURDIR)/dist ../$(PY42) -m pytest $(PYTEST_ARGS) --ignore=gui .

test-50: $(VENV)/bpy50/.ready dist/.built
	cd tests && STUNT_DOUBLE_DIST=$(CURDIR)/dist ../$(PY50) -m pytest $(PYTEST_ARGS) --ignore=gui .

test-50-old: $(VENV)/bpy50/.ready $(DIST_OLD)/.built
	cd tests && STUNT_DOUBLE_DIST=$(CURDIR)/$(DIST_OLD) ../$(PY50) -m pytest $(PYTEST_ARGS) --ignore=gui .

test: test-42 test-50 test-50-old

# Real-window tests (issue 6): installs blender/xvfb/xdotool/imagemagick/python3-numpy if missing, fetches the
# mujoco-core wheel for Blender's Python into build/gui, then drives Debian's Blender 3.4 under Xvfb.
GUI_CACHE := build/gui
test-gui: $(VENV)/bpy50/.ready
	MUJOCO=$(MUJOCO) tests/gui/provision.sh $(GUI_CACHE) $(PY50)
	STUNT_DOUBLE_GUI=1 STUNT_DOUBLE_GUI_CACHE=$(CURDIR)/$(GUI_CACHE) STUNT_DOUBLE_GUI_OUT=$(CURDIR)/out/gui \
		$(PY50) -m pytest -p no:cacheprovider --confcutdir tests/gui $(PYTEST_ARGS) tests/gui

demo: $(VENV)/bpy50/.ready dist/.built
ifneq ($(SCENE),)
	$(PY50) tools/demo_scenes.py $(SCENE) --dist dist --output out/$(SCENE).blend
else
	$(PY50) tools/demo.py --dist dist --output out/demo.blend $(if $(BVH),--bvh "$(BVH)")
endif

bench: $(VENV)/bpy50/.ready dist/.built $(DIST_OLD)/.built
	$(PY50) tools/bench.py --dist dist --dist $(DIST_OLD)

# issue 14: batch throughput with 1 and 2 workers and the overhead per job against single-shot processes
.PHONY: bench-batch
bench-batch: $(VENV)/bpy50/.ready $(VENV)/batch/.ready
	$(PY50) tools/bench_batch.py

# issue 13: peak memory against figures, frames and three runs in one session (a fresh Blender per case)
.PHONY: bench-memory
bench-memory: $(VENV)/bpy50/.ready dist/.built
	$(PY50) tools/bench_memory.py --dist dist

clean:
	rm -rf dist $(DIST_OLD) wheels out .pytest_cache tests/.pytest_cache
