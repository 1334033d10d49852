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

# With no arguments (make test): everything but the whole-graph launches in two processes
# (pytest-xdist; a module's tests stay together, so its fixtures are built once), then the
# whole-graph launches (-m graph) alone: they measure the safety chain's timing in real time and
# must not share the two cores with other tests. With arguments: one pytest run of those.
run_pytest() {
  local r=0
  .venv/bin/python3 -m pytest "$@" || r=$?
  if [ "$r" -eq 5 ]; then
    echo "[tests] FAILED: pytest collected no tests ($*)" >&2
    r=1
  fi
  return "$r"
}
rc=0
if [ "$#" -eq 0 ]; then
  run_pytest -m "not graph" -n "${CQTD_TEST_WORKERS:-2}" --dist loadscope || rc=$?
  run_pytest -m graph || rc=$?
else
  run_pytest "$@" || rc=$?
fi
if [ "$rc" -ne 0 ] && [ -n "$(ls -A "$tmp")" ]; then
  echo "[tests] ROS logs kept in $tmp" >&2
else
  rm -rf "$tmp"
fi
exit "$rc"
