#!/usr/bin/env bash
# make test-gui: install what the GUI tests need (Debian packages, the mujoco-core wheel for Blender's Python).
# Usage: tests/gui/provision.sh CACHE_DIR PIP_PYTHON
# Never fails the build on its own: if the packages cannot be installed, test_gui.py skips and says why.
set -uo pipefail
CACHE=${1:-build/gui}
PIP_PYTHON=${2:-python3}
# 4.1.0 ships cp311 manylinux wheels, which Debian 12's Python 3.11 (Blender 3.4.1) loads.
MUJOCO=${MUJOCO:-4.1.0}
mkdir -p "$CACHE"

need=()
command -v blender >/dev/null 2>&1 || need+=(blender)
command -v Xvfb >/dev/null 2>&1 || need+=(xvfb)
command -v xdotool >/dev/null 2>&1 || need+=(xdotool)
command -v import >/dev/null 2>&1 || need+=(imagemagick)
[ -x /usr/bin/python3 ] && /usr/bin/python3 -c "import numpy" >/dev/null 2>&1 || need+=(python3-numpy)
if ((${#need[@]})); then
    SUDO=""
    [ "$(id -u)" = 0 ] || SUDO="sudo -n"
    echo "test-gui: installing ${need[*]}"
    if ! DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${need[@]}"; then
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get update -q &&
            DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${need[@]}" ||
            echo "test-gui: could not install ${need[*]}; the GUI tests will be skipped" >&2
    fi
fi

# mujoco-core for Blender's own Python (Debian's Blender runs on the system Python).
BPY_VER=$(/usr/bin/python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || echo 3.11)
TAG=cp${BPY_VER/./}
SITE="$CACHE/site-$TAG"
if [ ! -d "$SITE/mujoco" ] || [ "$(cat "$SITE/.mujoco-version" 2>/dev/null)" != "$MUJOCO" ]; then
    mkdir -p "$CACHE/wheels"
    "$PIP_PYTHON" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
        --python-version "$BPY_VER" --platform manylinux_2_28_x86_64 -d "$CACHE/wheels" "mujoco-core==$MUJOCO" &&
    WHEEL=$(ls "$CACHE"/wheels/mujoco_core-"$MUJOCO"-"$TAG"-*manylinux*x86_64*.whl | head -1) &&
    rm -rf "$SITE.tmp" && "$PIP_PYTHON" -m zipfile -e "$WHEEL" "$SITE.tmp" && echo "$MUJOCO" >"$SITE.tmp/.mujoco-version" &&
        rm -rf "$SITE" && mv "$SITE.tmp" "$SITE" ||
        echo "test-gui: could not fetch the mujoco-core wheel; the GUI tests will be skipped" >&2
fi
echo "test-gui: mujoco-core $(cat "$SITE/.mujoco-version" 2>/dev/null) for Blender's Python in $SITE"
exit 0
