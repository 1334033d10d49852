#!/usr/bin/env bash
# `make demo`: the simulated two-robot mission through the whole ROS graph (cqtd_ros1.demo).
# Expects scripts/setup.sh to have run. Arguments go to the demo (e.g. --out DIR).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
set +u   # catkin's setup.bash reads unset variables
# shellcheck disable=SC1091
source catkin_ws/devel/setup.bash
set -u
exec .venv/bin/python3 -m cqtd_ros1.demo "$@"
