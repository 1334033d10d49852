"""One simulated transport mission through the whole ROS graph (``make demo``, the sim test).

Starts a roscore on a free port, ``roslaunch cqtd_ros1 sim.launch`` on a task file (two mock
CHAMP robots, bridges, EKFs, trackers, muxes, planner, monitor, trial logger), sends the task's
goal through the ``/team/transport`` action, watches safety and the true mount distance, prints
the figures, draws plan and driven path, and shuts everything down. ``run_mission`` returns the
figures; the caller decides the exit code.
"""

import math
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from cqtd.planning.worker import DEFAULT_START_TIMEOUT_S


#: s to wait for the transport action server: the planner node offers it once its worker's
#: planner is built, which may take up to the worker's start timeout (the model loads there).
SERVER_START_S = DEFAULT_START_TIMEOUT_S + 30.0


@dataclass
class MissionReport:
    success: bool = False
    message: str = ""
    duration_s: float = float("nan")
    path_length_m: float = float("nan")
    max_mount_error_fused_m: float = float("nan")
    max_mount_error_true_m: float = float("nan")
    safety_events: int = 0
    safety_reasons: List[str] = field(default_factory=list)
    replans: int = 0
    driven_xy: Optional[np.ndarray] = None     # [N, 2, 2] true robot positions over time
    bag: str = ""


def free_port() -> int:
    """A free TCP port on the loopback interface (for a private roscore)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def stop_process_group(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """SIGINT a process started with start_new_session (so its shutdown hooks run), SIGKILL
    after ``timeout`` s."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def run_mission(task_file: str, task_index: int, out_dir: str, timeout_s: float = 300.0,
                trial_id: str = "demo_trial", launch_args: Optional[List[str]] = None,
                verbose: bool = True, time_budget_s: float = 0.0) -> MissionReport:
    """Run the task's transport in sim; everything it starts is stopped before it returns.
    ``time_budget_s``: the goal's planning budget (s; <= 0 = the planner node's default)."""
    from cqtd.io.task_file import load_tasks

    task = load_tasks(task_file).tasks[task_index]
    os.makedirs(out_dir, exist_ok=True)
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:%d" % port, ROS_IP="127.0.0.1")
    env.setdefault("ROS_HOME", os.path.join(out_dir, "ros_home"))
    env.setdefault("ROS_LOG_DIR", os.path.join(out_dir, "ros_log"))
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME",
                                           "ROS_LOG_DIR")})
    log = open(os.path.join(out_dir, "launch.log"), "w")
    core = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    launch = None
    report = MissionReport(bag=os.path.join(os.path.abspath(out_dir), trial_id + ".bag"))
    try:
        import rosgraph
        deadline = time.monotonic() + 30
        while not rosgraph.is_master_online(env["ROS_MASTER_URI"]):
            if time.monotonic() > deadline:
                raise RuntimeError("roscore did not come up")
            time.sleep(0.1)
        args = ["roslaunch", "cqtd_ros1", "sim.launch", "task_file:=" + os.path.abspath(task_file),
                "task_index:=%d" % task_index, "log_dir:=" + os.path.abspath(out_dir),
                "trial_id:=" + trial_id] + list(launch_args or [])
        launch = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT,
                                  start_new_session=True)
        _drive(task, report, timeout_s, verbose, time_budget_s)
    finally:
        if launch is not None:
            stop_process_group(launch, 30.0)
        stop_process_group(core)
        log.close()
    return report


def _drive(task, report: MissionReport, timeout_s: float, verbose: bool,
           time_budget_s: float = 0.0) -> None:
    import actionlib
    import rospy
    from geometry_msgs.msg import Pose2D
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64

    from cqtd_ros1.conversions import pose2d_of_odometry
    from cqtd_ros1.msg import SafetyStatus, TransportAction, TransportGoal

    from cqtd.calibration import default_geometry

    D = default_geometry().mount_distance
    rospy.init_node("mission", anonymous=True, disable_signals=True)
    truth = [None, None]
    driven: List[np.ndarray] = []
    errors: List[float] = []
    state = {"level": None, "events": 0, "reasons": []}

    def on_truth(msg, i):
        truth[i] = pose2d_of_odometry(msg)[:2]
        if truth[0] is not None and truth[1] is not None:
            driven.append(np.array([truth[0], truth[1]]))

    def on_safety(msg):
        if msg.level != state["level"] and msg.level != SafetyStatus.OK \
                and state["level"] is not None:
            state["events"] += 1
            state["reasons"].extend(msg.reasons)
        state["level"] = msg.level

    subs = [rospy.Subscriber("/go1_%s/ground_truth" % r, Odometry, on_truth, i, queue_size=20)
            for i, r in enumerate("ab")]
    subs.append(rospy.Subscriber("/team/safety", SafetyStatus, on_safety, queue_size=20))
    subs.append(rospy.Subscriber("/sim/mount_distance", Float64,
                                 lambda m: errors.append(abs(m.data - D)), queue_size=50))
    client = actionlib.SimpleActionClient("/team/transport", TransportAction)
    if not client.wait_for_server(rospy.Duration(SERVER_START_S)):
        report.message = "the transport action server did not come up (see launch.log)"
        return
    goal = TransportGoal(payload_goal=Pose2D(task.goal[0], task.goal[1],
                                             0.0 if math.isnan(task.goal[2]) else task.goal[2]),
                         any_yaw=math.isnan(task.goal[2]), time_budget=time_budget_s)
    if verbose:
        print("mission: goal (%.2f, %.2f) sent through /team/transport" % task.goal[:2],
              flush=True)
    client.send_goal(goal)
    outcome = wait_for_outcome(client, "/team/transport", timeout_s)
    res = outcome.result
    report.message = outcome.message
    if res is not None:
        report.success = bool(res.success) and outcome.state == "SUCCEEDED"
        report.duration_s = res.duration
        report.path_length_m = res.path_length
        report.max_mount_error_fused_m = res.max_mount_distance_error
        report.replans = res.replans
    report.safety_events = state["events"]
    report.safety_reasons = sorted(set(state["reasons"]))
    report.max_mount_error_true_m = max(errors) if errors else float("nan")
    report.driven_xy = np.array(driven) if driven else None
    for s in subs:
        s.unregister()


@dataclass
class GoalOutcome:
    """How a transport goal ended, as its client saw it.

    Attributes:
        state: the terminal actionlib state's name (SUCCEEDED, ABORTED, PREEMPTED, LOST, ...),
            or "SERVER_LOST" / "TIMEOUT" when the client gave up waiting.
        message: the server's result text, or why the client gave up.
        result: the TransportResult, None without one.
    """

    state: str
    message: str
    result: object = None


def wait_for_outcome(client, action_ns: str, timeout_s: float,
                     server_timeout_s: float = 2.0) -> GoalOutcome:
    """Wait for the goal sent through ``client`` (a SimpleActionClient on ``action_ns``) to end.

    Every way a goal can end reaches the caller: a result, a goal the (respawned) server no
    longer knows (LOST), a server that died (its status connection closed, or its status stopped
    for ``server_timeout_s``: the goal is cancelled and reported SERVER_LOST), or no end within
    ``timeout_s`` (cancelled, TIMEOUT).
    """
    import rospy
    from actionlib_msgs.msg import GoalStatus, GoalStatusArray

    names = {v: k for k, v in vars(GoalStatus).items() if k.isupper() and isinstance(v, int)}
    heard = {"t": time.monotonic()}
    sub = rospy.Subscriber(action_ns + "/status", GoalStatusArray,
                           lambda _m: heard.update(t=time.monotonic()), queue_size=5)
    deadline = time.monotonic() + timeout_s
    connected = False
    try:
        while True:
            if client.wait_for_result(rospy.Duration(0.05)):
                state = client.get_state()
                res = client.get_result()
                text = getattr(res, "message", "") or client.get_goal_status_text()
                if state == GoalStatus.LOST:
                    text = "goal lost: the transport server no longer knows it (restarted?)"
                return GoalOutcome(names.get(state, str(state)), text, res)
            now = time.monotonic()
            up = sub.get_num_connections() > 0
            if connected and not up:
                client.cancel_goal()
                return GoalOutcome("SERVER_LOST", "the transport server died (its status "
                                   "connection closed): the goal is gone with it")
            connected = connected or up
            if now - heard["t"] > server_timeout_s:
                client.cancel_goal()
                return GoalOutcome("SERVER_LOST", "the transport server went silent for %.1f s "
                                   "(team_planner died?)" % (now - heard["t"]))
            if now > deadline:
                client.cancel_goal()
                return GoalOutcome("TIMEOUT", "no result within %.0f s" % timeout_s)
    finally:
        sub.unregister()


def main(argv: Optional[List[str]] = None) -> int:
    """``python -m cqtd_ros1.mission TASK_FILE --out DIR [--json REPORT]``: one mission in its
    own process (tests run it so, since rospy joins one master per process)."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description="run one simulated transport mission")
    ap.add_argument("task_file")
    ap.add_argument("--task-index", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--json", default="", help="write the report here")
    ap.add_argument("--launch-arg", action="append", default=[], dest="launch_args",
                    help="extra sim.launch arg name:=value (repeatable)")
    args = ap.parse_args(argv)
    report = run_mission(args.task_file, args.task_index, args.out, args.timeout,
                         launch_args=args.launch_args, verbose=False)
    doc = {k: v for k, v in report.__dict__.items() if k != "driven_xy"}
    doc["driven_points"] = 0 if report.driven_xy is None else int(len(report.driven_xy))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1, default=float)
    print(json.dumps(doc, default=float))
    return 0 if report.success else 1


if __name__ == "__main__":
    import sys
    sys.exit(main())
