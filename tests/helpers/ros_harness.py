"""A real ROS master for node tests, and helpers to run nodes and wait on topics.

Each test module that needs ROS uses the ``ros_master`` fixture (see conftest.py): a ``roscore``
started on a free port, killed by its own PID at the end. Nodes are started with ``start_node``
(``rosrun``-like: ``python3 <script>`` with ``__name``/``__ns`` remaps and private params) and
stopped with SIGINT so their shutdown hooks (zero commands) run. ``wait_for`` polls a condition
with a timeout instead of sleeping blindly.
"""

import os
import subprocess
import sys
import time
from typing import Callable, Dict, List, Optional

from cqtd_ros1.mission import free_port, stop_process_group
from repo_paths import ROOT

REPO = str(ROOT)
NODES = {
    "cqtd_ros1": os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "nodes"),
    "go1_champ_bridge": os.path.join(REPO, "catkin_ws", "src", "go1_champ_bridge", "nodes"),
}


class RosMaster:
    """A roscore on a free port; ``env`` is the environment nodes must run with."""

    def __init__(self, log_dir: str):
        self.port = free_port()
        self.uri = "http://127.0.0.1:%d" % self.port
        self.env = dict(os.environ, ROS_MASTER_URI=self.uri, ROS_IP="127.0.0.1",
                        ROS_HOME=os.path.join(log_dir, "ros_home"),
                        ROS_LOG_DIR=os.path.join(log_dir, "ros_log"), PYTHONUNBUFFERED="1")
        os.environ["ROS_MASTER_URI"] = self.uri
        os.environ["ROS_IP"] = "127.0.0.1"
        self.log_dir = log_dir
        self.proc = subprocess.Popen(["roscore", "-p", str(self.port)], env=self.env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        self.nodes: List[subprocess.Popen] = []
        wait_for(self._up, 20.0, "roscore on port %d" % self.port)

    def _up(self) -> bool:
        import rosgraph
        return rosgraph.is_master_online(self.uri)

    def start_node(self, package: str, script: str, name: str, ns: str = "/",
                   params: Optional[Dict[str, object]] = None,
                   remaps: Optional[Dict[str, str]] = None,
                   env: Optional[Dict[str, str]] = None) -> subprocess.Popen:
        """Run a node script with private params (``_key:=value``), remaps and extra
        environment variables."""
        args = [sys.executable, os.path.join(NODES[package], script), "__name:=" + name,
                "__ns:=" + ns]
        for k, v in (params or {}).items():
            args.append("_%s:=%s" % (k, _param(v)))
        for k, v in (remaps or {}).items():
            args.append("%s:=%s" % (k, v))
        log = open(os.path.join(self.log_dir, "%s%s.log" % (ns.strip("/").replace("/", "_"),
                                                           name)), "w")
        proc = subprocess.Popen(args, env=dict(self.env, **(env or {})), stdout=log,
                                stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.nodes.append(proc)
        return proc

    def stop_node(self, proc: subprocess.Popen, timeout: float = 10.0) -> int:
        stop_process_group(proc, timeout)
        return proc.returncode

    def shutdown(self) -> None:
        for p in self.nodes:
            self.stop_node(p)
        stop_process_group(self.proc, 10.0)


def _param(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def wait_for(cond: Callable[[], bool], timeout: float, what: str = "condition",
             period: float = 0.02) -> None:
    """Poll ``cond`` until it holds; AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(period)
    raise AssertionError("timed out after %.1f s waiting for %s" % (timeout, what))


class Recorder:
    """Subscribe to a topic and keep (receive time, message) pairs."""

    def __init__(self, topic: str, msg_type):
        import rospy
        self.msgs: List = []
        self.sub = rospy.Subscriber(topic, msg_type, self._cb, queue_size=100)

    def _cb(self, msg) -> None:
        self.msgs.append((time.monotonic(), msg))

    @property
    def last(self):
        return self.msgs[-1][1] if self.msgs else None

    def since(self, t: float):
        return [m for (rt, m) in self.msgs if rt >= t]


def set_private_params(node_path: str, params: Dict[str, object]) -> None:
    """Put a config dict (e.g. a parsed config/*.yaml) into a node's private namespace, as
    the launch files' <rosparam load> does."""
    import rospy
    for key, value in params.items():
        rospy.set_param("%s/%s" % (node_path, key), value)
