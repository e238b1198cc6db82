#!/usr/bin/env bash
# One-command setup from nothing, idempotent: Debian packages, .venv with the pinned wheels,
# the toolgen package (editable) and the colcon-built interfaces package.
# Each step is skipped when its inputs have not changed, so a second run takes seconds.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
STAMPS="$VENV/.toolgen-stamps"

log() { printf '[setup] %s\n' "$*"; }
hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }
stamp_ok() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp_write() { mkdir -p "$STAMPS"; printf '%s' "$2" > "$STAMPS/$1"; }

# 1. Debian packages: open3d needs libusb to import; headless rendering needs Vulkan + Mesa.
DEB_PACKAGES=(libusb-1.0-0 libvulkan1 mesa-vulkan-drivers libgl1 libgomp1)
missing=()
for p in "${DEB_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  log "installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. Virtual environment and pinned Python dependencies.
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV"
  "$PY" -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip
fi
req_hash="$(hash_of "$ROOT/requirements.txt" "$ROOT/pyproject.toml")"
if ! stamp_ok requirements "$req_hash"; then
  log "installing pinned Python dependencies (first run: ~2 min)"
  "$VENV/bin/pip" install -q -r "$ROOT/requirements.txt"
  "$VENV/bin/pip" install -q --no-deps --no-build-isolation -e "$ROOT"
  stamp_write requirements "$req_hash"
fi

# 3. The ROS message wheels' exported CMake targets name include paths of the machine that built
#    them; point those paths at this interpreter's headers and this venv's numpy.
PY_INCLUDE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
SITE="$VENV/lib/python3.11/site-packages"
WHEEL_PREFIX=/opt/python/cp311-cp311
link() {  # link TARGET LINKNAME: create or re-point a symlink
  if [ "$(readlink "$2" 2>/dev/null)" != "$1" ]; then
    mkdir -p "$(dirname "$2")"
    [ -d "$2" ] && [ ! -L "$2" ] && { log "ERROR: $2 is a real directory; remove it"; exit 1; }
    ln -sfn "$1" "$2"
  fi
}
link "$PY_INCLUDE" "$WHEEL_PREFIX/include/python3.11"
link "$SITE" "$WHEEL_PREFIX/lib/python3.11/site-packages"

# 4. Interfaces: colcon builds ros2_ws and installs into the venv prefix, so the generated Python
#    module lands in site-packages and its libraries in .venv/lib (on the wheels' LD_LIBRARY_PATH):
#    nothing needs sourcing afterwards.
ws_hash="$(cd "$ROOT/ros2_ws/src" && find . -type f -not -name '*.pyc' | sort | xargs cat | sha256sum | cut -d' ' -f1)"
if ! stamp_ok interfaces "$ws_hash" || ! "$VENV/bin/python" -c 'import toolgen_interfaces.srv' 2>/dev/null; then
  log "building ros2_ws with colcon (~30 s)"
  (
    cd "$ROOT/ros2_ws"
    export PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
    colcon --log-base log build --merge-install --install-base "$VENV" --event-handlers console_cohesion- \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      > "$ROOT/ros2_ws/colcon-build.log" 2>&1 \
      || { tail -40 "$ROOT/ros2_ws/colcon-build.log"; log "ERROR: colcon build failed (full log: ros2_ws/colcon-build.log)"; exit 1; }
  )
  stamp_write interfaces "$ws_hash"
fi

log "ready: $VENV/bin/toolgen"
