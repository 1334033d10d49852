#!/usr/bin/env bash
# roslaunch <machine env-loader=...>: run a remote command inside this repository's ROS environment.
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$ROOT/catkin_ws/devel/setup.bash"
exec "$@"
