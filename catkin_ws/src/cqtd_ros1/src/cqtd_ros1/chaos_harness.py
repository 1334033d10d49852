"""The chaos suite's harness (``cqtd_ros1.chaos``): one graph per case and what it measures.

``Trial`` launches a private roscore and ``roslaunch cqtd_ros1 sim.launch`` (in their own
sessions) on a flat task whose start pose puts the robots side by side or in line, joins it as a
node with live recorders (every message stamped on receipt with wall time, the graph's clock),
sends the transport goal, waits until the team truly moves, injects faults (a node's pid from its
own XML-RPC API, checked against roslaunch's list) and tears everything down with SIGINT, as an
operator would. The measurement functions above it are plain Python on those recordings:

* ``first_stop``: the first ``/team/safety`` STOP decided (header stamp) after the fault and its
  reasons; ``names_node`` whether one names the faulty node;
* ``zero_time``: when BOTH robots' CHAMP inputs (``<ns>/cmd_vel``: the last message from any
  publisher) fell below a speed and stayed there;
* ``true_mount_error``: the largest true mount-distance error, from ``/sim/mount_distance`` and
  the ground truths (a robot whose ground truth stopped is held at its last pose);
* ``scan_launch_log``: nodes started, died (exit codes), restarted, escalated at shutdown, and
  Python tracebacks in roslaunch's output (the nodes' stderr);
* ``bag_reading``: t_zero and the first STOP again, from the trial bag.

At the end, the report's helpers (strict JSON, the machine, the revision).
"""

import json
import math
import os
import platform
import re
import signal
import subprocess
import threading
import time
import xmlrpc.client
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cqtd_ros1.mission import SERVER_START_S, free_port, stop_process_group

INF = float("inf")


@dataclass(frozen=True)
class Targets:
    """Pass criteria (SPEC 6 and 9, and the chaos issue's rows). s, m, m/s."""

    stop_s: float = 0.3          # fault -> coupled STOP decided (SPEC 9)
    hung_stop_s: float = 0.4     # a hung (not dead) node -> STOP: its output's age limit
                                 # (pose_age_stop_s 0.3) + a monitor period and its own
    recovered_rate_hz: float = 40.0  # a let-go EKF's output rate 2-6 s after (50 Hz nominal)
    zero_s: float = 0.8          # fault -> both CHAMP inputs below zero_speed for good (SPEC 9)
    zero_speed: float = 0.05     # linear speed that counts as stopped (SPEC 9)
    mount_error: float = 0.05    # true | |m_a - m_b| - D | (SPEC 6 execution limit)
    goal_grace_s: float = 3.0    # the goal has ended this long after the team stopped
    moving_speed: float = 0.15   # both robots' true speed above this: the team moves
    moving_hold_s: float = 1.0   # ... for this long before a fault is injected
    reason_window_s: float = 0.3  # reasons of STOPs this long after the first one count
    progress_gap_s: float = 0.15  # longest pause of /team/progress while a map decodes / plans
    budget_slack_s: float = 1.25  # planning may overrun its time budget by this (~1 s + delivery)
    sensor_gap_s: float = 0.25   # longest pause of sensors/odom, odometry/filtered
    moving_fraction: float = 0.8  # "the team keeps moving": share of true speeds ...
    keep_moving_speed: float = 0.1  # ... above this
    handback_s: float = 5.0      # teleop released -> the team moves on (one replan included)


TARGETS = Targets()


@dataclass(frozen=True)
class Geometry:
    """One task: the payload's start (x, y, psi: m, m, rad), both robots' headings (rad) and
    the robot whose nodes the per-robot cases fault."""

    name: str
    start: Tuple[float, float, float]
    headings: Tuple[float, float]
    robot: str
    description: str


GEOMETRIES = {
    "side_by_side": Geometry("side_by_side", (2.0, 4.0, -0.5 * math.pi), (0.0, 0.0), "go1_a",
                             "payload axis across the travel direction"),
    "in_line": Geometry("in_line", (2.0, 4.0, 0.0), (0.0, 0.0), "go1_b",
                        "payload axis along the travel direction"),
}
GOAL = (9.0, 4.0)                                  # payload goal (any yaw), m
MAP_SHAPE, MAP_RES, MAP_ORIGIN = (80, 120), 0.1, (0.05, 0.05)   # flat 12 m x 8 m
ROBOTS = ("go1_a", "go1_b")


class CaseError(RuntimeError):
    """The case could not reach its fault (the graph did not come up, the team did not move)."""


@dataclass
class Check:
    """One pass criterion of a case: what was measured against which target."""

    name: str
    ok: bool
    measured: str
    target: str = ""


# ---------------------------------------------------------------- measurements (pure)
def zero_time(cmds: Sequence[Sequence[Tuple[float, float]]], t_fault: float, t_end: float,
              threshold: float) -> Tuple[float, List[float]]:
    """s after ``t_fault`` from which every robot's last command (``(receive time, speed)``
    lists) stays below ``threshold`` up to ``t_end``; inf when one never does. Also per robot."""
    per = []
    for series in cmds:
        s = [(t, v) for t, v in series if t <= t_end]
        above = [i for i, (_, v) in enumerate(s) if v >= threshold]
        if not above:
            per.append(0.0 if s else INF)
        elif above[-1] == len(s) - 1:
            per.append(INF)
        else:
            per.append(max(0.0, s[above[-1] + 1][0] - t_fault))
    return max(per), per


def first_stop(safety: Sequence[tuple], t_fault: float, window: float
               ) -> Optional[Dict[str, object]]:
    """The first STOP (level 2) decided at or after ``t_fault`` in ``(receive, stamp, level,
    latched, reasons)`` tuples: decided/received s after the fault and the reasons of every
    STOP within ``window`` s of it (None: no STOP)."""
    stops = [m for m in safety if m[2] == 2 and m[1] >= t_fault]
    if not stops:
        return None
    first = stops[0]
    reasons = []  # type: List[str]
    for m in stops:
        if m[1] <= first[1] + window:
            reasons += [r for r in m[4] if r not in reasons]
    return {"decided_s": first[1] - t_fault, "received_s": first[0] - t_fault,
            "reasons": reasons}


def both_above_since(a: Sequence[Tuple[float, float]], b: Sequence[Tuple[float, float]],
                     threshold: float, hold: float) -> Optional[float]:
    """The first time both series' latest values had been above ``threshold`` for ``hold`` s
    (``(time, value)`` lists; None: never)."""
    last = [None, None]  # type: List[Optional[float]]
    since = None
    for t, i, v in sorted([(t, 0, v) for t, v in a] + [(t, 1, v) for t, v in b]):
        last[i] = v
        if last[0] is not None and last[1] is not None and min(last) > threshold:
            since = t if since is None else since
            if t - since >= hold:
                return t
        else:
            since = None
    return None


def names_node(reasons: Sequence[str], tokens: Sequence[str]) -> bool:
    """Does one reason contain every token (case-insensitive)?"""
    return any(all(tok.lower() in r.lower() for tok in tokens) for r in reasons)


def max_gap(times: Sequence[float], t0: float, t1: float) -> float:
    """Longest interval (s) without a time in [t0, t1], the window's ends included."""
    inside = sorted(t for t in times if t0 <= t <= t1)
    return float(np.max(np.diff([t0] + inside + [t1])))


def true_mount_error(truth: Sequence[Sequence[tuple]], sim: Sequence[Tuple[float, float]],
                     distance: float, heights: Sequence[float], t0: float, t1: float
                     ) -> Tuple[float, str]:
    """Largest | |m_a - m_b| - D | in [t0, t1] (m) from ``/sim/mount_distance`` and from the
    ground truths ``(receive, x, y, z, speed)`` (a robot whose truth stopped held at its last
    pose); and which source gave it."""
    from cqtd.sim.go1 import mount_distance

    best, source = 0.0, "none"
    for t, d in sim:
        if t0 <= t <= t1 and abs(d - distance) > best:
            best, source = abs(d - distance), "/sim/mount_distance"
    events = sorted([(m[0], i, m[1:4]) for i in range(2) for m in truth[i]])
    last = [None, None]  # type: List[Optional[tuple]]
    for t, i, xyz in events:
        last[i] = xyz
        if t0 <= t <= t1 and last[0] is not None and last[1] is not None:
            err = abs(mount_distance(last[0], last[1], heights) - distance)
            if err > best:
                best, source = err, "ground_truth"
    return best, source


ANSI = re.compile(r"\x1b\[[0-9;]*m")
STARTED = re.compile(r"process\[([^\]]+)\]: started with pid \[(\d+)\]")
DIED = re.compile(r"\[([^\]]+)\] process has died \[pid (\d+), exit code (-?\d+)")
RESTARTED = re.compile(r"\[([^\]]+)\] restarting process")
TRACEBACK = "Traceback (most recent call last)"
FILE_LINE = re.compile(r'\s+File "([^"]+)"')
EXCEPTION_LINE = re.compile(r"[A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt)\b")
ESCALATED = re.compile(r"\[([^\]]+)\] escalating to (SIGTERM|SIGKILL)")


def node_of(process: str) -> str:
    """roslaunch's process name (``go1_a/champ_bridge-5``) -> node (``/go1_a/champ_bridge``)."""
    return "/" + re.sub(r"-\d+$", "", process)


def scan_launch_log(text: str) -> Dict[str, list]:
    """What roslaunch's output says: nodes started (node, pid), died (node, pid, exit code),
    restarted, escalated (node, signal) and Python tracebacks ("script: exception")."""
    text = ANSI.sub("", text)
    out = {"started": [(node_of(n), int(p)) for n, p in STARTED.findall(text)],
           "died": [(node_of(n), int(p), int(c)) for n, p, c in DIED.findall(text)],
           "restarted": [node_of(n) for n in RESTARTED.findall(text)],
           "escalated": [(node_of(n), s) for n, s in ESCALATED.findall(text)],
           "tracebacks": []}  # type: Dict[str, list]
    lines = text.splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith(TRACEBACK)] + [len(lines)]
    for i, nxt in zip(starts, starts[1:]):
        files, exc, stray = [], "?", 0
        for ln in lines[i + 1:nxt]:          # other threads' and roslaunch's lines interleave
            m = FILE_LINE.match(ln)
            if m:
                files.append(m.group(1))
            elif EXCEPTION_LINE.match(ln):
                exc = ln.strip()
                break
            elif ln[:1] not in (" ", "\t"):
                stray += 1
                if stray > 5:
                    break
        ours = [f for f in files if "/nodes/" in f] or files[-1:] or ["?"]
        out["tracebacks"].append("%s: %s" % (os.path.basename(ours[0]), exc[:200]))
    return out


# ------------------------------------------------------------------------ harness
def say(msg: str) -> None:
    print("[chaos %s] %s" % (time.strftime("%H:%M:%S"), msg), flush=True)


class Trial:
    """One graph, one case: launch, transport, recorders, fault injection, measurements."""

    def __init__(self, workdir: str, geometry: Geometry, planner: str,
                 targets: Targets = TARGETS):
        self.workdir = os.path.abspath(workdir)
        self.geometry, self.planner, self.targets = geometry, planner, targets
        os.makedirs(self.workdir, exist_ok=True)
        self.uri = "http://127.0.0.1:%d" % free_port()
        self.env = dict(os.environ, ROS_MASTER_URI=self.uri, ROS_IP="127.0.0.1",
                        ROS_HOME=os.path.join(self.workdir, "ros_home"),
                        ROS_LOG_DIR=os.path.join(self.workdir, "ros_log"))
        os.environ.update({k: self.env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME",
                                                    "ROS_LOG_DIR")})
        self.launch_log = os.path.join(self.workdir, "roslaunch.log")
        self.task_file = os.path.join(self.workdir, "task.npz")
        self.procs = {}  # type: Dict[str, subprocess.Popen]
        self.series = {}  # type: Dict[str, list]
        self.events = []  # type: List[Tuple[float, str]]
        self.goal = None  # type: Optional[Dict[str, object]]
        self.startup = {}  # type: Dict[str, object]
        self.killed = []  # type: List[str]
        self.t_launch = self.t_transport = None  # type: Optional[float]
        self.map_pub = None
        self.require_clean_shutdown = False
        self.launch_args = []  # type: List[str]   # more roslaunch args (name:=value) for the case

    def event(self, text: str) -> float:
        t = time.time()
        self.events.append((round(t - (self.t_launch or t), 3), text))
        say(text)
        return t

    # ------------------------------------------------------------------ graph
    def core(self) -> None:
        """roscore, and this process as a ROS node with its recorders."""
        import rosgraph
        import rospy

        log = open(os.path.join(self.workdir, "roscore.log"), "w")
        self.procs["roscore"] = subprocess.Popen(["roscore", "-p", self.uri.rsplit(":", 1)[1]],
                                                 env=self.env, stdout=log,
                                                 stderr=subprocess.STDOUT,
                                                 start_new_session=True)
        self._write_pids()
        if not self.wait(lambda: rosgraph.is_master_online(self.uri), 30.0):
            raise CaseError("roscore did not come up")
        rospy.init_node("chaos", anonymous=True, disable_signals=True)
        self._recorders()

    def launch(self, map_from_topic: bool = False, publish_map: bool = True) -> None:
        """``sim.launch`` on this case's task; returns once the team is OK (start-up measured)."""
        import actionlib
        import rospy
        from cqtd_ros1.msg import TransportAction

        from cqtd.io.task_file import Task, save_tasks
        from cqtd.terrain.elevation_map import ElevationMap

        g = self.geometry
        save_tasks(self.task_file, ElevationMap(np.zeros(MAP_SHAPE, np.float32), MAP_RES,
                                                MAP_ORIGIN),
                   [Task(g.start, (GOAL[0], GOAL[1], float("nan")), g.headings)])
        if map_from_topic and publish_map:
            self.publish_map(self.map_message())
        args = ["roslaunch", "cqtd_ros1", "sim.launch", "task_file:=" + self.task_file,
                "log_dir:=" + self.workdir, "trial_id:=trial", "planner:=" + self.planner,
                "map_from_topic:=%s" % str(map_from_topic).lower()] + list(self.launch_args)
        self.t_launch = time.time()
        self.procs["roslaunch"] = subprocess.Popen(
            args, env=self.env, stdout=open(self.launch_log, "w"), stderr=subprocess.STDOUT,
            start_new_session=True)
        self._write_pids()
        self.event("launched sim.launch (%s, planner %s%s)" % (
            g.name, self.planner, ", map from the topic" if map_from_topic else ""))
        self.client = actionlib.SimpleActionClient("/team/transport", TransportAction)
        if not self.client.wait_for_server(rospy.Duration(SERVER_START_S)):
            raise CaseError("the transport action server did not come up")
        ok = self.wait(lambda: any(m[2] == 0 for m in self.series["/team/safety"]), 60.0)
        t_ok = next((m[0] for m in self.series["/team/safety"] if m[2] == 0), None)
        if ok:
            time.sleep(1.0)      # not a synchronisation: one more second of start-up observed
        before = [m for m in self.series["/team/safety"]
                  if t_ok is None or m[0] <= t_ok + 1.0]
        log = scan_launch_log(self.log_text())
        self.startup = {"ok_after_s": None if t_ok is None else t_ok - self.t_launch,
                        "latched_stop": any(m[3] for m in before),
                        "latched_reasons": next((list(m[4]) for m in before if m[3]), []),
                        "stop_reasons": sorted({r for m in before if m[2] == 2 for r in m[4]}),
                        "died": log["died"], "tracebacks": log["tracebacks"]}
        if not ok:
            raise CaseError("the team never reached OK (reasons: %s)"
                            % "; ".join(self.startup["stop_reasons"])[:300])
        self.event("team OK %.1f s after launch" % self.startup["ok_after_s"])

    def start(self, **kw) -> None:
        self.core()
        self.launch(**kw)

    def log_text(self) -> str:
        with open(self.launch_log, errors="replace") as f:
            return f.read()

    def _write_pids(self) -> None:
        with open(os.path.join(self.workdir, "pids.json"), "w") as f:
            json.dump({k: p.pid for k, p in self.procs.items()}, f)

    def teardown(self) -> Dict[str, object]:
        """Stop everything (SIGINT, as an operator would); what the shutdown showed."""
        import rospy

        run_end = os.path.getsize(self.launch_log) if os.path.exists(self.launch_log) else 0
        out = {"roslaunch_sigkilled": False, "leftovers_killed": []}  # type: Dict[str, object]
        t0 = time.time()
        for name in [n for n in self.procs if n not in ("roslaunch", "roscore")]:
            stop_process_group(self.procs[name], 5.0)
        launch = self.procs.get("roslaunch")
        if launch is not None and launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
            try:
                launch.wait(60.0)
            except subprocess.TimeoutExpired:
                out["roslaunch_sigkilled"] = True
                os.killpg(launch.pid, signal.SIGKILL)
                launch.wait()
        out["shutdown_s"] = round(time.time() - t0, 1)
        if launch is not None:
            out["leftovers_killed"] = kill_leftovers(self.log_text(), self.workdir)
        rospy.signal_shutdown("chaos case done")
        if "roscore" in self.procs:
            stop_process_group(self.procs["roscore"], 10.0)
        if launch is not None:
            after = scan_launch_log(self.log_text()[run_end:])
            out["escalated"] = after["escalated"]
            out["tracebacks"] = after["tracebacks"]
        return out

    # -------------------------------------------------------------- recording
    def record(self, topic: str, cls, value: Callable) -> None:
        """Keep ``(receive time, *value(msg))`` of every message on ``topic``."""
        import rospy

        store = self.series.setdefault(topic, [])
        rospy.Subscriber(topic, cls, lambda m: store.append((time.time(),) + tuple(value(m))),
                         queue_size=200)

    def _recorders(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from std_msgs.msg import Float64, String

        from cqtd_ros1.msg import SafetyStatus, TeamPlan, TeamProgress, TeamState

        self.record("/team/safety", SafetyStatus, lambda m: (
            m.header.stamp.to_sec(), m.level, m.latched, tuple(m.reasons)))
        self.record("/team/progress", TeamProgress, lambda m: (m.header.stamp.to_sec(),))
        self.record("/team/state", TeamState, lambda m: (m.robot_z[0],))
        self.record("/team/plan", TeamPlan, lambda m: (m.plan_id, m.message))
        self.record("/sim/mount_distance", Float64, lambda m: (m.data,))
        for r in ROBOTS:
            self.record("/%s/cmd_vel" % r, Twist, lambda m: (
                math.hypot(m.linear.x, m.linear.y), m.linear.x, m.linear.y, m.angular.z))
            self.record("/%s/ground_truth" % r, Odometry, lambda m: (
                m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z,
                math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)))
            self.record("/%s/mux/active" % r, String, lambda m: (m.data,))
        self.record("/diagnostics", DiagnosticArray, lambda m: tuple(
            (s.name, s.level, s.message) for s in m.status))

    def samples(self, topic: str, t0: float = -INF, t1: float = INF) -> list:
        return [m for m in self.series.get(topic, []) if t0 <= m[0] <= t1]

    def speeds(self, t0: float = -INF, t1: float = INF) -> List[List[Tuple[float, float]]]:
        return [[(m[0], m[4]) for m in self.samples("/%s/ground_truth" % r, t0, t1)]
                for r in ROBOTS]

    def diagnostics(self, name: str, t0: float) -> List[Tuple[float, int, str]]:
        """The diagnostics whose status name contains ``name`` received after t0: (receive,
        level, message)."""
        return [(m[0], s[1], s[2]) for m in self.samples("/diagnostics", t0) for s in m[1:]
                if name in s[0]]

    def planner_status(self, t0: float) -> List[Tuple[float, int, str]]:
        """team_planner's diagnostics received after t0: (receive, level, message)."""
        return self.diagnostics("team_planner", t0)

    # ---------------------------------------------------------------- driving
    @staticmethod
    def wait(cond: Callable[[], bool], timeout: float, period: float = 0.02) -> bool:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if cond():
                return True
            time.sleep(period)
        return bool(cond())

    def send_goal(self, xy: Tuple[float, float], budget: float = 0.0) -> Dict[str, object]:
        """A transport goal (any yaw); its record fills in from the client's callbacks."""
        from geometry_msgs.msg import Pose2D

        from cqtd_ros1.msg import TransportGoal

        rec = {"sent": time.time(), "active": None, "done": None, "state": "PENDING",
               "text": ""}  # type: Dict[str, object]

        def done(state, result):
            if rec["done"] is not None:     # it ended already: the server died (SERVER_LOST)
                return
            rec["done"] = time.time()
            rec["state"] = goal_state_name(state)
            # LOST: no server sent it a status; the client's text is the last one it had
            rec["text"] = "" if rec["state"] == "LOST" else (
                (getattr(result, "message", "") or "") or self.client.get_goal_status_text())

        def active():
            rec["active"] = time.time()
            rec["state"] = "ACTIVE"

        self.client.send_goal(TransportGoal(payload_goal=Pose2D(xy[0], xy[1], 0.0), any_yaw=True,
                                            time_budget=budget), done_cb=done, active_cb=active)
        self.goal = rec
        threading.Thread(target=self._watch_server, args=(rec,), daemon=True).start()
        self.event("goal (%.1f, %.1f) sent%s" % (xy[0], xy[1],
                                                 " (budget %.1f s)" % budget if budget else ""))
        return rec

    def _watch_server(self, rec: Dict[str, object]) -> None:
        """What a client of ours (cqtd_ros1.mission.wait_for_outcome) also does: a server whose
        status connection closes has died, and the goal ends with it (SERVER_LOST) at once,
        not when a respawned server's status no longer lists it (LOST)."""
        import rospy
        from actionlib_msgs.msg import GoalStatusArray

        sub = rospy.Subscriber("/team/transport/status", GoalStatusArray, lambda _m: None,
                               queue_size=1)
        connected = False
        try:
            while rec["done"] is None and not rospy.is_shutdown():
                up = sub.get_num_connections() > 0
                if connected and not up and rec["done"] is None:
                    rec["done"] = time.time()
                    rec["state"] = "SERVER_LOST"
                    rec["text"] = "the transport server died (its status connection closed)"
                    return
                connected = connected or up
                time.sleep(0.02)
        finally:
            sub.unregister()

    def goal_ended(self) -> bool:
        return self.goal is not None and self.goal["done"] is not None

    def goal_now(self) -> Dict[str, object]:
        """The goal's record, its state asked of the client while it has not ended (actionlib's
        SimpleActionClient drops a transition that arrives before send_goal returns, so
        active_cb may never run for a goal that is ACTIVE)."""
        rec = dict(self.goal or {})
        if rec and rec["done"] is None:
            rec["state"] = goal_state_name(self.client.get_state())
        return rec

    def moving_since(self, t0: float) -> Optional[float]:
        """When both robots first had moved above moving_speed for moving_hold_s after t0."""
        a, b = self.speeds(t0)
        return both_above_since(a, b, self.targets.moving_speed, self.targets.moving_hold_s)

    def transport(self, timeout: float = 45.0) -> None:
        """Send the task's goal and wait until the team truly moves."""
        self.t_transport = time.time()
        self.send_goal(GOAL)
        t0 = self.t_transport
        if not self.wait(lambda: self.moving_since(t0) is not None or self.goal_ended(),
                         timeout, 0.1) or self.goal_ended():
            raise CaseError("the team did not start moving (goal %s %r)"
                            % (self.goal_now()["state"], self.goal["text"]))
        self.event("team moving")

    def speed_now(self) -> List[float]:
        return [round(s[-1][1], 3) if s else 0.0 for s in self.speeds(time.time() - 0.5)]

    def node_pid(self, node: str) -> Optional[int]:
        """The node's pid from its own XML-RPC API (None: not registered / not answering)."""
        import rosgraph
        import rosnode

        try:
            uri = rosnode.get_api_uri(rosgraph.Master("/chaos"), node, skip_cache=True)
            code, _, pid = xmlrpc.client.ServerProxy(uri).getPid("/chaos") if uri else (0, "", 0)
        except (OSError, xmlrpc.client.Error, rosnode.ROSNodeIOException):
            return None
        return int(pid) if code == 1 else None

    def kill(self, node: str, sig: int = signal.SIGKILL) -> float:
        """Signal one node of this graph (pid checked against roslaunch's own list)."""
        pid = self.node_pid(node)
        started = [p for n, p in scan_launch_log(self.log_text())["started"] if n == node]
        if pid is None or pid not in started:
            raise CaseError("no pid of %s started by this roslaunch (got %s)" % (node, pid))
        speed = self.speed_now()
        t = time.time()
        os.kill(pid, sig)
        self.killed.append(node)
        self.event("%s sent to %s (pid %d) at true speeds %s m/s"
                   % (signal.Signals(sig).name, node, pid, speed))
        return t

    def observe(self, t0: float, min_s: float, max_s: float,
                until: Optional[Callable[[], bool]] = None) -> float:
        """Watch from t0 for at least min_s and at most max_s (until ``until`` holds)."""
        self.wait(lambda: time.time() >= t0 + min_s and (until is None or until()),
                  t0 + max_s - time.time(), 0.05)
        return time.time()

    def map_message(self, elevation: Optional[np.ndarray] = None, res: float = MAP_RES,
                    origin: Tuple[float, float] = MAP_ORIGIN):
        """A GridMap of ``elevation`` (default: the task's flat terrain)."""
        from cqtd.terrain.elevation_map import ElevationMap
        from cqtd_ros1.gridmap import elevation_map_to_grid_map

        h = np.zeros(MAP_SHAPE, np.float32) if elevation is None else elevation
        return elevation_map_to_grid_map(ElevationMap(h, res, origin))

    def publish_map(self, msg, topic: str = "/elevation_map") -> float:
        """Publish a GridMap (latched); the time it was handed to the publisher."""
        import rospy

        if self.map_pub is None:
            self.map_pub = rospy.Publisher(topic, type(msg), queue_size=1, latch=True)
        t = time.time()
        self.map_pub.publish(msg)
        return t

    def publisher(self, topic: str, cls, least: int = 1, timeout: float = 5.0):
        """A publisher once ``least`` subscribers are connected (up to timeout s)."""
        import rospy

        pub = rospy.Publisher(topic, cls, queue_size=10)
        self.wait(lambda: pub.get_num_connections() >= least, timeout, 0.05)
        return pub

    # ------------------------------------------------------------ measurement
    def measure(self, t_fault: float, t_end: Optional[float] = None) -> Dict[str, object]:
        """The standard readings of a case (times in s after the fault)."""
        from cqtd.calibration import default_geometry

        tg, geom = self.targets, default_geometry()
        t_end = time.time() if t_end is None else t_end
        cmds = [[(m[0], m[1]) for m in self.samples("/%s/cmd_vel" % r)] for r in ROBOTS]
        t_zero, per = zero_time(cmds, t_fault, t_end, tg.zero_speed)
        # a robot whose ground truth stopped (its simulator died) stands where it was last seen
        speeds = [s + [(s[-1][0] + 0.02, 0.0)] if s and s[-1][0] < t_end - 0.5 else s
                  for s in self.speeds()]
        still, _ = zero_time(speeds, t_fault, t_end, tg.zero_speed)
        truth = [self.samples("/%s/ground_truth" % r) for r in ROBOTS]
        sim = self.samples("/sim/mount_distance")
        args = (geom.mount_distance, [float(h) for h in geom.mount_height])
        err, source = true_mount_error(truth, sim, *args, t_fault, t_end)
        before, _ = true_mount_error(truth, sim, *args, self.t_transport or t_fault, t_fault)
        g = self.goal_now()
        for k in ("sent", "active", "done"):
            g[k] = None if g.get(k) is None else g[k] - t_fault
        safety = self.samples("/team/safety", t_fault, t_end)
        return {"t_fault": t_fault, "window_s": t_end - t_fault,
                "stop": first_stop(self.series["/team/safety"], t_fault, tg.reason_window_s),
                "stops": sum(1 for m in safety if m[2] == 2),
                "latched": any(m[3] for m in safety),
                "zero_s": t_zero, "zero_per_robot_s": per, "true_still_s": still,
                "max_error_m": max(err, before), "error_after_fault_m": err,
                "error_before_fault_m": before, "error_source": source, "goal": g,
                "log": self.crashes()}

    def crashes(self) -> Dict[str, list]:
        """Nodes that died (other than those killed on purpose) and tracebacks, so far."""
        log = scan_launch_log(self.log_text())
        return {"died": [d for d in log["died"] if d[0] not in self.killed],
                "killed_died": [d for d in log["died"] if d[0] in self.killed],
                "restarted": log["restarted"], "tracebacks": log["tracebacks"]}


def goal_state_name(state: int) -> str:
    from actionlib_msgs.msg import GoalStatus

    names = {v: k for k, v in vars(GoalStatus).items() if k.isupper() and isinstance(v, int)}
    return names.get(state, str(state))


def kill_leftovers(launch_log: str, workdir: str) -> List[int]:
    """SIGKILL nodes this roslaunch started that outlived it: the pids it logged whose command
    line is still a node's logging into ``workdir`` (so a reused pid is left alone)."""
    killed = []
    for _, pid in scan_launch_log(launch_log)["started"]:
        try:
            with open("/proc/%d/cmdline" % pid, "rb") as f:
                cmdline = f.read()
            ours = b"__name:=" in cmdline and os.path.abspath(workdir).encode() in cmdline
            if ours:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
        except OSError:
            pass
    return killed


def bag_reading(bag_path: str, t_fault: float, t_end: float, tg: Targets = TARGETS) -> dict:
    """t_zero and the first STOP again, from the trial bag's receive times."""
    import rosbag

    with rosbag.Bag(bag_path) as bag:
        cmds = [[(t.to_sec(), math.hypot(m.linear.x, m.linear.y)) for _, m, t in
                 bag.read_messages(topics=["/%s/cmd_vel" % r])] for r in ROBOTS]
        stops = [t.to_sec() - t_fault for _, m, t in bag.read_messages(topics=["/team/safety"])
                 if m.level == 2 and t_fault <= m.header.stamp.to_sec() <= t_end]
    return {"zero_s": zero_time(cmds, t_fault, t_end, tg.zero_speed)[0],
            "stop_received_s": stops[0] if stops else None}


# ------------------------------------------------------------------- report
def jsonable(v):
    """Non-finite floats -> None, tuples -> lists (strict JSON)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return jsonable(v.item())
    return v if isinstance(v, (int, str, bool)) or v is None else str(v)


def machine() -> str:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")),
                       cpu)
    except OSError:
        pass
    return "%s, %s (%d cores), %s, Python %s" % (platform.node(), cpu, os.cpu_count() or 0,
                                                platform.platform(), platform.python_version())


def revision() -> str:
    """The checkout's ``git describe`` (cqtd_ros1.node.revision; rospy imported only here)."""
    from cqtd_ros1.node import revision as node_revision

    return node_revision()
