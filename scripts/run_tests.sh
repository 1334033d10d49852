#!/usr/bin/env bash
# Run the whole test suite: the Python 3.8 check, then pytest inside the catkin devel environment.
# Expects scripts/setup.sh to have run (`make test` does that). Extra arguments go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

scripts/check_py38.sh

# ROS writes logs and its home under these: keep them in a throw-away folder (kept if tests fail).
tmp="$(mktemp -d "${TMPDIR:-/tmp}/cqtd-tests.XXXXXX")"
export ROS_HOME="$tmp/ros_home" ROS_LOG_DIR="$tmp/ros_log"

# catkin's setup.bash reads unset variables, so source it with nounset off.
set +u
# shellcheck disable=SC1091
source catkin_ws/devel/setup.bash
set -u

rc=0
.venv/bin/python3 -m pytest "$@" || rc=$?
if [ "$rc" -eq 5 ]; then
  echo "[tests] FAILED: pytest collected no tests" >&2
  rc=1
fi
if [ "$rc" -ne 0 ] && [ -n "$(ls -A "$tmp")" ]; then
  echo "[tests] ROS logs kept in $tmp" >&2
else
  rm -rf "$tmp"
fi
exit "$rc"
