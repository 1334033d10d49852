#!/usr/bin/env bash
# Set up everything `make test` needs, idempotently:
#   1. ROS 1: /opt/ros/noetic if present, else Debian packages from docker/ros-packages.txt
#   2. .venv from the system interpreter (/usr/bin/python3), seeing the system site-packages (rospy)
#   3. Python requirements and the core package `cqtd` (editable) into .venv
#   4. the catkin workspace, built with the venv's interpreter
#   5. the planner's numba-compiled loops, compiled into numba's cache
# Steps 3 and 4 leave stamp files under .venv/ keyed on a hash of their inputs; a re-run skips them.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PY="$VENV/bin/python3"
WS="$ROOT/catkin_ws"

log() { printf '[setup] %s\n' "$*"; }

# stamp_key EXTRA FILE...: hash of EXTRA (e.g. the interpreter) and the names and contents of FILEs.
stamp_key() {
  local extra="$1"; shift
  { printf '%s\n' "$extra" "$@"; cat -- "$@"; } | sha256sum | cut -d' ' -f1
}
stamp_ok() { [ -f "$VENV/.stamp-$1" ] && [ "$(cat "$VENV/.stamp-$1")" = "$2" ]; }
stamp_write() { printf '%s\n' "$2" >"$VENV/.stamp-$1"; }

# --- 1. ROS 1 ---------------------------------------------------------------------------------
if [ -d /opt/ros/noetic ]; then
  log "ROS: using /opt/ros/noetic"
  set +u  # ROS setup files read unset variables
  # shellcheck disable=SC1091
  source /opt/ros/noetic/setup.bash
  set -u
else
  mapfile -t pkgs < <(sed -e 's/#.*//' -e 's/[[:space:]]//g' docker/ros-packages.txt | grep -v '^$')
  missing=()
  for p in "${pkgs[@]}"; do
    dpkg-query -W -f='${db:Status-Abbrev}' "$p" 2>/dev/null | grep -q '^ii' || missing+=("$p")
  done
  if [ "${#missing[@]}" -gt 0 ]; then
    log "apt: installing ${#missing[@]} missing package(s): ${missing[*]}"
    sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
    $sudo apt-get update
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y --no-install-recommends "${missing[@]}"
  else
    log "apt: all ${#pkgs[@]} packages present"
  fi
fi

# --- 2. venv ----------------------------------------------------------------------------------
# Recreate it when it is missing or was not made from /usr/bin/python3 with system site-packages.
if ! [ -x "$PY" ] || ! grep -qx 'home = /usr/bin' "$VENV/pyvenv.cfg" 2>/dev/null ||
   ! grep -qx 'include-system-site-packages = true' "$VENV/pyvenv.cfg" 2>/dev/null; then
  log "venv: creating .venv from /usr/bin/python3 ($(/usr/bin/python3 --version))"
  rm -rf "$VENV"
  /usr/bin/python3 -m venv --system-site-packages "$VENV"
fi

# --- 3. Python packages -----------------------------------------------------------------------
pip_hash="$(stamp_key "$PY $("$PY" --version 2>&1)" requirements.txt pyproject.toml)"
if stamp_ok pip "$pip_hash"; then
  log "pip: up to date (skipped)"
else
  log "pip: installing requirements.txt and the core package (editable)"
  # Editable installs from pyproject.toml (PEP 660) need pip >= 21.3 (Ubuntu 20.04's venv has 20.0).
  "$PY" -m pip install --quiet 'pip>=21.3'
  "$PY" -m pip install --quiet -r requirements.txt
  "$PY" -m pip install --quiet -e .
  stamp_write pip "$pip_hash"
fi

# --- 4. catkin workspace ----------------------------------------------------------------------
# src/CMakeLists.txt links to Debian's /usr/share/catkin/cmake/toplevel.cmake; on a Noetic laptop
# that link dangles, so point it at Noetic's copy (catkin_make would fail on the dangling link).
top="$WS/src/CMakeLists.txt"
noetic_top=/opt/ros/noetic/share/catkin/cmake/toplevel.cmake
if [ -L "$top" ] && ! [ -e "$top" ] && [ -f "$noetic_top" ]; then
  log "catkin: relinking src/CMakeLists.txt to $noetic_top"
  ln -sfn "$noetic_top" "$top"
fi
mapfile -t ws_inputs < <(find "$WS/src" -type f \( -name package.xml -o -name CMakeLists.txt \
  -o -name setup.py -o -name '*.msg' -o -name '*.srv' -o -name '*.action' -o -name CATKIN_IGNORE \
  -o -path '*/nodes/*' \) | sort)   # node scripts: catkin makes a relay per script
ws_hash="$(stamp_key "$PY" "${ws_inputs[@]}")"
if stamp_ok catkin "$ws_hash" && [ -f "$WS/devel/setup.bash" ]; then
  log "catkin: workspace up to date (skipped)"
else
  # catkin caches the interpreter (and CMake the source path) in build/: start over when either changed.
  cache="$WS/build/CMakeCache.txt"
  if [ -f "$cache" ]; then
    cached_py="$(sed -n 's/^PYTHON_EXECUTABLE:[A-Z]*=//p' "$cache")"
    cached_src="$(sed -n 's/^CMAKE_HOME_DIRECTORY:[A-Z]*=//p' "$cache")"
    if [ "$cached_py" != "$PY" ] || [ "$cached_src" != "$WS/src" ]; then
      log "catkin: cached interpreter/source path changed; removing build/ and devel/"
      rm -rf "$WS/build" "$WS/devel"
    fi
  fi
  log "catkin: catkin_make (log: .venv/catkin_make.log)"
  # --force-cmake: re-read the CMakeLists (their file(GLOB nodes/*) picks up new node scripts).
  if ! (cd "$WS" && catkin_make --force-cmake -DPYTHON_EXECUTABLE="$PY") >"$VENV/catkin_make.log" 2>&1; then
    tail -n 40 "$VENV/catkin_make.log" >&2
    log "catkin: catkin_make FAILED (full log: .venv/catkin_make.log)"
    exit 1
  fi
  stamp_write catkin "$ws_hash"
fi

# --- 5. compiled loops ------------------------------------------------------------------------
# numba compiles the planner's loops on first use and caches them beside the sources (seconds
# when cold, a fraction of one after): compile them here, so no node or test pays that inside
# a deadline after an update.
log "numba: compiling the planner's loops (cached)"
"$PY" -c "from cqtd.planning.astar import warm_up_kernels; warm_up_kernels()"
log "done"
