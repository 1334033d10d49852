"""Chaos suite: faults injected into the running sim graph, each response measured (SPEC 9).

    python -m cqtd_ros1.chaos --out results/chaos.md [--cases NAME ...] [--repeat N]

Each case is a small function (inject a fault, state what must follow) over one shared harness,
``Trial``: a private roscore and ``roslaunch cqtd_ros1 sim.launch`` on a flat task whose start
pose puts the robots side by side (payload axis across the travel direction) or in line (along
it); a transport goal through ``/team/transport``; the fault once the team truly moves (both
robots' ground-truth speed above ``Targets.moving_speed``). Every case runs in its own process on
a fresh graph, so no case depends on another's recovery. Measured from live subscriptions,
stamped on receipt with wall time (the graph runs on wall time):

* t_stop: the first ``/team/safety`` STOP decided after the fault (its header stamp) and its
  reasons (does one name the faulty node?);
* t_zero: when BOTH robots' CHAMP inputs (``<ns>/cmd_vel``, the last message from any publisher)
  fell below ``Targets.zero_speed`` and stayed there until the case ended;
* the largest true mount-distance error (``/sim/mount_distance`` and the ground truths, a dead
  robot held at its last pose);
* the transport goal's state and text as its client sees them;
* crashes: roslaunch's "process has died" for any node but the one killed, Python tracebacks
  in the nodes' output while the case ran (shutdown ones are reported apart).

The trial bag (``<workdir>/<case>/trial.bag``) gives a second reading of t_zero and t_stop
(``bag`` in the JSON). The report is a Markdown table plus the JSON beside it. The harness and
the measurement functions are ``cqtd_ros1.chaos_harness``; here are the checks, the cases, the
runner and the report.
"""

import argparse
import datetime
import json
import math
import os
import signal
import subprocess
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from cqtd_ros1.chaos_harness import (GEOMETRIES, GOAL, INF, MAP_RES, MAP_SHAPE, ROBOTS,
                                     TARGETS, CaseError, Check, Targets, Trial, bag_reading,
                                     jsonable, kill_leftovers, machine, max_gap, names_node,
                                     revision, say)



# ------------------------------------------------------------------- checks
def fmt_s(v: Optional[float]) -> str:
    return "never" if v is None or not math.isfinite(v) else "%+.2f s" % v


def stop_checks(m: Dict[str, object], tokens: Sequence[str], tg: Targets = TARGETS
                ) -> List[Check]:
    stop = m["stop"]
    if stop is None:
        return [Check("stop", False, "no STOP on /team/safety", "<= %.1f s" % tg.stop_s),
                Check("names", False, "no STOP reason", " + ".join(tokens))]
    reasons = "; ".join(r[:110] for r in stop["reasons"][:2]) + (
        "; (+%d more)" % (len(stop["reasons"]) - 2) if len(stop["reasons"]) > 2 else "")
    return [Check("stop", stop["decided_s"] <= tg.stop_s,
                  "STOP decided %s (received %s)" % (fmt_s(stop["decided_s"]),
                                                    fmt_s(stop["received_s"])),
                  "<= %.1f s" % tg.stop_s),
            Check("names", names_node(stop["reasons"], tokens), "reasons: %s" % reasons,
                  "a reason names " + " + ".join(tokens))]


def zero_check(m: Dict[str, object], tg: Targets = TARGETS) -> Check:
    return Check("zero", m["zero_s"] <= tg.zero_s,
                 "both CHAMP inputs < %.2f m/s from %s (per robot %s; true speeds from %s)"
                 % (tg.zero_speed, fmt_s(m["zero_s"]),
                    ", ".join(fmt_s(v) for v in m["zero_per_robot_s"]), fmt_s(m["true_still_s"])),
                 "<= %.1f s" % tg.zero_s)


def error_check(m: Dict[str, object], tg: Targets = TARGETS) -> Check:
    return Check("mount error", m["max_error_m"] <= tg.mount_error,
                 "max true mount-distance error %.3f m after the fault (%s), %.3f m before"
                 % (m["error_after_fault_m"], m["error_source"], m["error_before_fault_m"]),
                 "<= %.2f m" % tg.mount_error)


def goal_text(g: Dict[str, object]) -> str:
    when = "" if g.get("done") is None else " at %s" % fmt_s(g["done"])
    return "goal %s%s %r" % (g.get("state"), when, str(g.get("text", ""))[:160])


def goal_ended_check(m: Dict[str, object], lost_ok: bool = False, tg: Targets = TARGETS
                     ) -> Check:
    """The goal ended, with a reason, within goal_grace_s of the team stopping."""
    g = m["goal"]
    stopped = m["zero_s"] if math.isfinite(m["zero_s"]) else (
        m["stop"]["decided_s"] if m["stop"] else None)
    reason = bool(str(g.get("text", "")).strip()) or (lost_ok and g.get("state") == "LOST")
    ok = (stopped is not None and g.get("done") is not None
          and g["done"] <= stopped + tg.goal_grace_s and reason)
    never = "" if stopped is not None else "; team never stopped"
    return Check("goal", ok, goal_text(g) + never,
                 "ended with a reason <= %.0f s after the team stopped%s"
                 % (tg.goal_grace_s, " (LOST counts)" if lost_ok else ""))


def goal_continues_check(m: Dict[str, object]) -> Check:
    g = m["goal"]
    return Check("goal", g.get("state") in ("ACTIVE", "SUCCEEDED"), goal_text(g),
                 "still ACTIVE (or SUCCEEDED)")


def crash_check(m: Dict[str, object]) -> Check:
    log = m["log"]
    bad = ["%s died (exit code %d)" % (n, c) for n, _, c in log["died"]] + log["tracebacks"]
    return Check("crash", not bad, "; ".join(bad)[:300] or "none", "no crash, no traceback")


def no_stop_check(m: Dict[str, object]) -> Check:
    stop = m["stop"]
    return Check("no stop", stop is None, "none" if stop is None else
                 "STOP at %s: %s" % (fmt_s(stop["decided_s"]), "; ".join(stop["reasons"])[:200]),
                 "no STOP")


def moving_check(t: Trial, t0: float, t1: float) -> Check:
    """Both robots above keep_moving_speed in at least moving_fraction of the samples in
    [t0, t1]."""
    v0 = t.targets.keep_moving_speed
    frac = [float(np.mean([v > v0 for _, v in s])) if s else 0.0 for s in t.speeds(t0, t1)]
    return Check("moving", min(frac) >= t.targets.moving_fraction,
                 "moving in %s of the samples" % "/".join("%.0f %%" % (100 * f) for f in frac),
                 ">= %.0f %% for both" % (100 * t.targets.moving_fraction))


# -------------------------------------------------------------------- cases
def kill_case(node: str, tokens: Sequence[str], sig: int = signal.SIGKILL,
              lost_ok: bool = False) -> Callable[[Trial], Tuple[List[Check], dict]]:
    """Kill ``node`` ("{robot}" = the geometry's robot) mid-transport: coupled STOP naming it,
    both CHAMP inputs zeroed, the payload kept, the goal ended, nothing else crashed."""
    def run(t: Trial):
        robot = t.geometry.robot
        t.start()
        t.transport()
        t_fault = t.kill(node.format(robot=robot), sig)
        t.observe(t_fault, 5.0, 8.0, until=t.goal_ended)
        m = t.measure(t_fault)
        checks = stop_checks(m, [k.format(robot=robot) for k in tokens])
        checks += [zero_check(m), error_check(m), goal_ended_check(m, lost_ok), crash_check(m)]
        return checks, m
    return run


def clear_stop(t: Trial, for_s: float = 10.0) -> Tuple[str, Optional[int]]:
    """Call /team/clear_stop until it succeeds (up to ``for_s``): (its last answer, the team's
    level 0.2 s after it succeeded, or None)."""
    import rospy
    from std_srvs.srv import Trigger

    answer, level = "not answered", None
    try:
        rospy.wait_for_service("/team/clear_stop", 10.0)
        call = rospy.ServiceProxy("/team/clear_stop", Trigger)
        deadline = time.time() + for_s
        while time.time() < deadline:
            res = call()
            answer = "%s %r" % (res.success, res.message)
            if res.success:
                t_clear = time.time()
                t.wait(lambda: bool(t.samples("/team/safety", t_clear + 0.2)), 3.0)
                after = t.samples("/team/safety", t_clear + 0.2)
                level = after[0][2] if after else None
                break
            time.sleep(0.5)
    except (rospy.ROSException, rospy.ServiceException) as err:
        answer = "failed: %s" % err
    return answer, level


def run_kill_monitor(t: Trial):
    t.start()
    t.transport()
    node = "/team/payload_monitor"
    old = t.node_pid(node)
    t_fault = t.kill(node)
    t.observe(t_fault, 4.0, 8.0, until=t.goal_ended)
    m = t.measure(t_fault)
    checks = [zero_check(m), error_check(m), goal_ended_check(m)]
    new = None
    if t.wait(lambda: t.node_pid(node) not in (None, old), 20.0, 0.2):
        new = t.node_pid(node)
        t.event("payload_monitor respawned (pid %s)" % new)
    checks.append(Check("respawn", new is not None, "new pid %s" % new if new else "none in 20 s",
                        "respawned"))
    answer, level = clear_stop(t) if new is not None else ("not tried", None)
    checks.append(Check("clear_stop", level in (0, 1),
                        "clear_stop answered %s; level after: %s" % (answer, level),
                        "succeeds after the respawn, team not STOP after"))
    m["log"] = t.crashes()
    checks.append(crash_check(m))
    return checks, m


def run_stall_pose_ekf(t: Trial, stall_s: float = 3.0):
    """go1_a's EKF frozen (SIGSTOP) for ``stall_s`` mid-transport, then let go (SIGCONT): the
    team stops on the stale pose; the EKF comes back at its rate (it does not work through the
    backlog of the stall); clear_stop then releases the team."""
    from nav_msgs.msg import Odometry

    robot, node = t.geometry.robot, "/%s/pose_ekf" % t.geometry.robot
    t.start()
    t.record("/%s/odometry/filtered" % robot, Odometry, lambda m: (m.header.stamp.to_sec(),))
    t.transport()
    pid = t.node_pid(node)          # asked now: a stopped node answers no XML-RPC call
    t_fault = t.kill(node, signal.SIGSTOP)
    time.sleep(stall_s)
    os.kill(pid, signal.SIGCONT)
    t_cont = t.event("SIGCONT sent to %s (pid %d)" % (node, pid))
    t_end = t.observe(t_cont, 6.0, 6.0)
    m = t.measure(t_fault, t_end)
    w0, w1 = t_cont + 2.0, t_cont + 6.0
    stamps = [s[1] for s in t.samples("/%s/odometry/filtered" % robot) if w0 <= s[1] < w1]
    rate = len(stamps) / (w1 - w0)
    m["recovered_rate_hz"] = rate
    answer, level = clear_stop(t)
    stop = m["stop"]
    checks = [Check("stop", stop is not None and stop["decided_s"] <= t.targets.hung_stop_s,
                    "STOP decided %s" % (fmt_s(stop["decided_s"]) if stop else "never"),
                    "<= %.1f s (a hung node is seen by its output's age)"
                    % t.targets.hung_stop_s),
              Check("names", stop is not None and names_node(stop["reasons"], [robot, "pose"]),
                    "reasons: %s" % ("; ".join(stop["reasons"])[:200] if stop else "none"),
                    "a reason names %s + pose" % robot),
              zero_check(m), error_check(m), goal_ended_check(m),
              Check("recovers", rate >= t.targets.recovered_rate_hz,
                    "%s/odometry/filtered %.1f Hz, 2-6 s after SIGCONT (stamps)" % (robot, rate),
                    ">= %.0f Hz" % t.targets.recovered_rate_hz),
              Check("clear_stop", level in (0, 1),
                    "clear_stop answered %s; level after: %s" % (answer, level),
                    "succeeds, team not STOP after"),
              crash_check(m)]
    return checks, m


def run_teleop_takeover(t: Trial):
    from geometry_msgs.msg import Twist
    from std_msgs.msg import Bool

    t.start()
    enable = t.publisher("/team/teleop/enable", Bool)
    cmd = t.publisher("/team/teleop/cmd_vel", Twist)
    t.transport()
    # Off the plan: sideways (left of the travel direction) at 0.15 m/s, 0.6 m in 4 s, more
    # than the monitor's tracking_error_stop and the planner's replan_deviation.
    psi = t.geometry.start[2]    # payload frame: v_n along psi + pi/2, v_a along psi
    d = np.array(GOAL) - np.array(t.geometry.start[:2])
    d = 0.15 * np.array([-d[1], d[0]]) / np.linalg.norm(d)
    twist = Twist()
    twist.linear.x = float(d @ [-math.sin(psi), math.cos(psi)])
    twist.linear.y = float(d @ [math.cos(psi), math.sin(psi)])
    t_fault = t.event("teleop: operator drives the payload sideways off the plan at 0.15 m/s, 4 s")
    while time.time() < t_fault + 4.0:
        enable.publish(Bool(True))
        cmd.publish(twist)
        time.sleep(0.05)
    t_release = t.event("teleop: operator lets go")
    t.observe(t_release, 2.0, 12.0, until=lambda: t.moving_since(t_release) is not None)
    m = t.measure(t_fault)
    took = [any(v[1] == "teleop" for v in t.samples("/%s/mux/active" % r, t_fault,
                                                     t_release + 0.5)) for r in ROBOTS]
    safety = t.samples("/team/safety", t_fault)
    back, tg = t.moving_since(t_release), t.targets
    notes = sorted({p[2][:80] for p in t.samples("/team/plan", t_release)})
    plans = "%d plans after it: %s" % (len(t.samples("/team/plan", t_release)),
                                        ", ".join(repr(n) for n in notes) or "none")
    checks = [Check("takeover", all(took), "muxes in teleop: %s" % took, "both muxes: teleop"),
              Check("no latched stop", not any(s[3] for s in safety),
                    "%d STOP messages%s, latched: %s" % (
                        m["stops"], "".join(" (%s)" % r[:120] for r in sorted(
                            {r for s in safety if s[2] == 2 for r in s[4]
                             if r.startswith("STOP")})[:2]), m["latched"]),
                    "no STOP latched"),
              Check("hand-back", back is not None and back - t_release <= tg.handback_s,
                    "moving again %s after the release (%s)" % (
                        fmt_s(None if back is None else back - t_release), plans),
                    "moves on <= %.0f s after it, without clear_stop" % tg.handback_s),
              goal_continues_check(m), error_check(m), crash_check(m)]
    return checks, m


def run_teleop_no_deadman(t: Trial):
    from geometry_msgs.msg import Twist

    robot = t.geometry.robot
    t.start()
    pub = t.publisher("/%s/cmd_vel/teleop" % robot, Twist)
    t.transport()
    bad = Twist()
    bad.linear.y = 0.25
    t_fault = t.event("teleop without deadman: %s/cmd_vel/teleop vy 0.25 m/s, 3 s" % robot)
    while time.time() < t_fault + 3.0:
        pub.publish(bad)
        time.sleep(0.05)
    t_end = t.observe(t_fault, 4.0, 4.0)
    m = t.measure(t_fault, t_end)
    modes = sorted({v[1] for v in t.samples("/%s/mux/active" % robot, t_fault)})
    vy = max([abs(c[3]) for c in t.samples("/%s/cmd_vel" % robot, t_fault)] or [0.0])
    checks = [Check("ignored", "teleop" not in modes and vy < 0.2,
                    "mux modes %s; CHAMP |vy| max %.2f m/s" % (modes or ["unchanged"], vy),
                    "mux stays auto, vy not passed"),
              no_stop_check(m), moving_check(t, t_fault + 0.5, t_end), goal_continues_check(m),
              error_check(m), crash_check(m)]
    return checks, m


#: The calibration_folder case's robots' velocity limits (v_x_max, v_y_max, omega_max): below
#: the shipped ones (0.50, 0.25, 0.50), so that a folder not passed on shows at CHAMP's input.
FOLDER_LIMITS = (0.30, 0.15, 0.30)
FOLDER_REQUEST = 0.60       # m/s, the operator's payload speed along its normal: above both


def calibration_folder(workdir: str, limits: Sequence[float] = FOLDER_LIMITS) -> str:
    """A copy of the shipped calibration/ in ``workdir``, both robots' velocity limits set to
    ``limits``, loaded back (as every node loads it) to prove it is a valid folder."""
    import shutil

    import yaml

    from cqtd.calibration import DEFAULT_CALIBRATION_DIR, TeamGeometry

    folder = os.path.join(workdir, "calibration")
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(DEFAULT_CALIBRATION_DIR, folder)
    for r in ROBOTS:
        path = os.path.join(folder, r + ".yaml")
        with open(path) as f:
            cal = yaml.safe_load(f)
        cal["velocity_limits"] = dict(zip(("v_x_max", "v_y_max", "omega_max"),
                                          (float(v) for v in limits)))
        with open(path, "w") as f:
            yaml.safe_dump(cal, f, sort_keys=False)
    got = TeamGeometry.load(folder).velocity_limits
    if not np.allclose(got, [limits, limits]):
        raise CaseError("%s: loads with limits %s, not %s" % (folder, got.tolist(), limits))
    return folder


def run_calibration_folder(t: Trial):
    """The team launched with a calibration folder other than the repository's, the operator
    asks for more than its limits: CHAMP's inputs stay within the folder's limits, and reach
    them (the shipped limits would let 0.50 m/s through)."""
    from geometry_msgs.msg import Twist
    from std_msgs.msg import Bool

    folder = calibration_folder(t.workdir)
    t.launch_args = ["calibration_dir:=" + folder]
    t.start()
    enable = t.publisher("/team/teleop/enable", Bool)
    cmd = t.publisher("/team/teleop/cmd_vel", Twist)
    twist = Twist()
    twist.linear.x = FOLDER_REQUEST        # along the payload's normal: both robots forward
    t_fault = t.event("teleop: the operator asks %.2f m/s along the payload normal for 4 s, "
                      "launched with calibration_dir:=%s (limits %s)"
                      % (FOLDER_REQUEST, folder, FOLDER_LIMITS))
    while time.time() < t_fault + 4.0:
        enable.publish(Bool(True))
        cmd.publish(twist)
        time.sleep(0.05)
    t_release = t.event("teleop: operator lets go")
    t_end = t.observe(t_release, 2.0, 2.0)
    m = t.measure(t_fault, t_end)
    peaks = [np.max(np.abs([c[2:5] for c in t.samples("/%s/cmd_vel" % r, t_fault, t_release)]
                           or [[0.0] * 3]), axis=0) for r in ROBOTS]
    lim = np.asarray(FOLDER_LIMITS)
    within = all(np.all(p <= lim * 1.01 + 1e-3) for p in peaks)
    reached = all(p[0] >= 0.9 * lim[0] for p in peaks)
    shown = "; ".join("%s max |vx| %.3f, |vy| %.3f, |wz| %.3f" % ((r,) + tuple(p))
                      for r, p in zip(ROBOTS, peaks))
    checks = [Check("folder's limits", within, "CHAMP input " + shown,
                    "|vx| <= %.2f, |vy| <= %.2f, |wz| <= %.2f (the folder's; shipped 0.50, "
                    "0.25, 0.50)" % tuple(lim)),
              Check("driven at them", reached, "slower robot's max |vx| %.3f"
                    % min(p[0] for p in peaks),
                    "|vx| >= %.2f on both (the request, %.2f, clamped to the folder's limit)"
                    % (0.9 * lim[0], FOLDER_REQUEST)),
              no_stop_check(m), error_check(m), crash_check(m)]
    return checks, m


def run_operator_stop(t: Trial):
    """The operator's e-stop (/team/stop) mid-transport: the coupled STOP, both robots zeroed,
    the goal ended with the reason; clear_stop releases it."""
    import rospy
    from std_srvs.srv import Trigger

    t.start()
    rospy.wait_for_service("/team/stop", 10.0)
    stop = rospy.ServiceProxy("/team/stop", Trigger)
    t.transport()
    t_fault = t.event("/team/stop called")
    stop()
    t.observe(t_fault, 4.0, 8.0, until=t.goal_ended)
    m = t.measure(t_fault)
    checks = stop_checks(m, ["operator"])
    checks += [zero_check(m), error_check(m), goal_ended_check(m), crash_check(m)]
    res = rospy.ServiceProxy("/team/clear_stop", Trigger)()
    t_clear = time.time()
    t.wait(lambda: bool(t.samples("/team/safety", t_clear + 0.2)), 3.0)
    after = t.samples("/team/safety", t_clear + 0.2)
    level = after[0][2] if after else None
    checks.append(Check("clear_stop", res.success and level in (0, 1), "clear_stop answered %s "
                        "%r; level after: %s" % (res.success, res.message, level),
                        "releases it, team not STOP after"))
    return checks, m


def run_preflight(t: Trial):
    """Preflight on the standing sim graph: every check passes and it exits 0 (the e-stop
    exercised and cleared); asked about a robot that is not there, it fails and exits 1."""
    t.start()
    env = dict(t.env)
    runs = {}
    for name, extra in (("team", []), ("missing robot", ["--robots", "go1_a", "go1_x",
                                                           "--no-estop"])):
        out = subprocess.run([sys.executable, "-m", "cqtd_ros1.preflight", "--json",
                              os.path.join(t.workdir, "preflight_%d.json" % len(runs))] + extra,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             universal_newlines=True, timeout=120)
        runs[name] = out
        t.event("preflight (%s): rc %d" % (name, out.returncode))
        with open(os.path.join(t.workdir, "preflight_%s.txt" % name.replace(" ", "_")),
                  "w") as f:
            f.write(out.stdout)
    launched = subprocess.run(["roslaunch", "cqtd_ros1", "preflight.launch", "robots:=go1_a"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              universal_newlines=True, timeout=120)
    with open(os.path.join(t.workdir, "preflight_launch.txt"), "w") as f:
        f.write(launched.stdout)
    summary = next((ln for ln in launched.stdout.splitlines() if "checks," in ln), "")
    t.event("preflight.launch robots:=go1_a: %s" % (summary or "no summary"))
    ok, bad = runs["team"], runs["missing robot"]
    failed = [ln for ln in ok.stdout.splitlines() if ln.startswith("FAIL")]
    m = {"preflight": ok.stdout.splitlines()[-40:], "log": t.crashes()}
    checks = [
        Check("all pass", ok.returncode == 0 and not failed and "e-stop cleared" in ok.stdout,
              "rc %d; %s" % (ok.returncode, "; ".join(failed)[:400] or "no FAIL line"),
              "exit 0, every check PASS, the e-stop exercised and cleared"),
        Check("missing robot", bad.returncode == 1 and "FAIL  rate /go1_x/odom/raw" in bad.stdout,
              "rc %d; %s" % (bad.returncode, next((ln for ln in bad.stdout.splitlines()
                                                   if "go1_x" in ln), "no go1_x line")),
              "exit 1, its topics FAIL"),
        Check("launch", "preflight: " in summary and "PASS  rate /go1_a/odom/raw" in
              launched.stdout, summary or launched.stdout[-300:],
              "preflight.launch runs it for one robot"),
        crash_check(m)]
    return checks, m


def run_kill_trial_logger(t: Trial):
    """SIGKILL the trial logger mid-transport: logging lost is a WARN, not a STOP; its recorder
    stops with it (the bag closed and readable); the respawned logger records split 2 and the
    gap in the trial's metadata."""
    from cqtd_ros1 import trial_log

    t.start()
    t.transport()
    bag = os.path.join(t.workdir, "trial.bag")
    recorders = trial_log.processes_with(bag)
    old = t.node_pid("/team/trial_logger")
    t_fault = t.kill("/team/trial_logger")
    left = trial_log.wait_gone(recorders, 15.0)
    t_gone = time.time()

    def warnings() -> list:
        return [d for d in t.diagnostics("trial logging", t_fault) if d[1] == 1]

    t.wait(lambda: bool(warnings()), 5.0, 0.1)
    warn = warnings()
    split2 = os.path.join(t.workdir, "trial.split2.bag")
    new = None
    if t.wait(lambda: t.node_pid("/team/trial_logger") not in (None, old)
              and os.path.exists(split2 + ".active"), 20.0, 0.2):
        new = t.node_pid("/team/trial_logger")
        t.event("trial_logger respawned (pid %s), recording %s" % (new, split2))
    t_end = t.observe(t_fault, 6.0, 6.0)
    m = t.measure(t_fault, t_end)
    readable, gaps = "not read", []
    try:
        span = trial_log.bag_span(bag)
        readable = "reads back, %.1f s of messages" % (span[1] - span[0]) if span else "empty"
    except Exception as err:  # the check reports it
        readable = "does not read back: %s" % err
    meta = trial_log.read_meta(trial_log.meta_path(t.workdir, "trial")) or {}
    gaps = meta.get("gaps", [])
    checks = [
        Check("recorder stopped", not left, "recorder pids %s gone %.2f s after the kill" % (
            recorders, t_gone - t_fault) if not left else "still running: %s" % left,
            "no recorder left running <= 15 s"),
        Check("bag", readable.startswith("reads back"), "trial.bag " + readable,
              "closed and readable"),
        Check("warn", bool(warn) and warn[0][0] - t_fault <= 2.0,
              "WARN +%.2f s: %s" % (warn[0][0] - t_fault, warn[0][2]) if warn else "none",
              "the monitor's 'trial logging' WARN <= 2 s"),
        Check("split 2", new is not None and len(gaps) == 1,
              "respawned pid %s; gaps %s" % (new, [(g["cause"], round(g["duration_s"] or 0, 2))
                                                   for g in gaps]),
              "respawned, recording split 2, the gap in the metadata"),
        no_stop_check(m), moving_check(t, t_fault + 0.5, t_end), goal_continues_check(m),
        error_check(m), crash_check(m)]
    m["recorder_gone_s"] = t_gone - t_fault
    m["gaps"] = gaps
    return checks, m


def run_odom_future_stamp(t: Trial):
    import copy

    import rospy
    from nav_msgs.msg import Odometry

    robot = "go1_a"
    t.start()
    t.record("/%s/odom/raw" % robot, Odometry, lambda m: (m,))
    t.record("/%s/sensors/odom" % robot, Odometry, lambda m: (m.header.stamp.to_sec(),))
    t.record("/%s/odometry/filtered" % robot, Odometry, lambda m: (m.header.stamp.to_sec(),))
    pub = t.publisher("/%s/odom/raw" % robot, Odometry, least=3)   # bridge, bag, us
    t.transport()
    msg = copy.deepcopy(t.series["/%s/odom/raw" % robot][-1][1])
    msg.header.stamp = rospy.Time.from_sec(time.time() + 10.0)
    t_fault = t.event("one %s/odom/raw stamped now + 10 s" % robot)
    pub.publish(msg)
    t_end = t.observe(t_fault, 5.0, 5.0)
    m = t.measure(t_fault, t_end)
    gaps = {}
    for name in ("sensors/odom", "odometry/filtered"):
        times = [s[0] for s in t.samples("/%s/%s" % (robot, name)) if s[1] < t_fault + 5.0]
        gaps[name] = max_gap(times, t_fault - 0.5, t_end)
    checks = [no_stop_check(m),
              Check("no outage", max(gaps.values()) <= t.targets.sensor_gap_s,
                    "longest pause: " + ", ".join("%s %.2f s" % kv for kv in gaps.items()),
                    "<= %.2f s" % t.targets.sensor_gap_s),
              moving_check(t, t_fault + 0.5, t_end), goal_continues_check(m), error_check(m),
              crash_check(m)]
    m["gaps_s"] = gaps
    return checks, m


def bad_map_case(mutate: Callable, what: str) -> Callable[[Trial], Tuple[List[Check], dict]]:
    """A malformed GridMap mid-transport: rejected with a reason, the old plan goes on."""
    def run(t: Trial):
        t.start(map_from_topic=True)
        pid = t.node_pid("/team/team_planner")
        msg = t.map_message()
        mutate(msg)
        t.transport()
        t_fault = t.publish_map(msg)
        t.event("GridMap with %s published" % what)
        t_end = t.observe(t_fault, 5.0, 5.0)
        m = t.measure(t_fault, t_end)
        diag = [d for d in t.planner_status(t_fault) if d[0] <= t_fault + 3.0]
        rejected = [d for d in diag if d[1] >= 1 and "map" in d[2].lower()]
        z = [s[1] for s in t.samples("/team/state", t_fault + 0.5)]
        checks = [Check("rejected", bool(rejected),
                        "planner diagnostics: %r" % (rejected or diag or [("", "", "none")])[0][2]
                        + ("; robot_z then %.3g" % z[-1] if z else ""),
                        "WARN/ERROR naming the map within 3 s"),
                  Check("planner survives", t.node_pid("/team/team_planner") == pid,
                        "pid %s -> %s" % (pid, t.node_pid("/team/team_planner")), "same process"),
                  no_stop_check(m), moving_check(t, t_fault + 0.5, t_end),
                  goal_continues_check(m), error_check(m), crash_check(m)]
        return checks, m
    return run


def _all_1e30(msg) -> None:
    msg.data[0].data = np.full(len(msg.data[0].data), 1e30, np.float32)


def _empty_layer(msg) -> None:
    msg.data[0].data = np.zeros(0, np.float32)


#: The GridMap definition of a publisher built against another grid_map: the layers as float64.
WRONG_DEFINITION_SWAPS = (("std_msgs/Float32MultiArray", "std_msgs/Float64MultiArray"),
                          ("float32[]         data", "float64[] data"))


def wrong_map_publisher_main(topic: str) -> int:
    """``--wrong-map-publisher TOPIC``: one latched grid_map_msgs/GridMap of a wrong definition
    (same type name, float64 layers), until SIGINT."""
    import genpy.dynamic
    import rospy

    from cqtd_ros1.gridmap import GRID_MAP_DEFINITION, GRID_MAP_TYPE

    definition = GRID_MAP_DEFINITION
    for a, b in WRONG_DEFINITION_SWAPS:
        definition = definition.replace(a, b)
    types = genpy.dynamic.generate_dynamic(GRID_MAP_TYPE, definition)
    rospy.init_node("wrong_map_publisher", anonymous=True)
    msg = types[GRID_MAP_TYPE]()
    rows, cols = MAP_SHAPE[1], MAP_SHAPE[0]
    msg.info.resolution = MAP_RES
    msg.info.length_x, msg.info.length_y = rows * MAP_RES, cols * MAP_RES
    msg.info.pose.orientation.w = 1.0
    msg.layers = ["elevation"]
    arr = types["std_msgs/Float64MultiArray"]()
    dim = types["std_msgs/MultiArrayDimension"]
    arr.layout.dim = [dim("column_index", cols, rows * cols), dim("row_index", rows, rows)]
    arr.data = [0.5] * (rows * cols)
    msg.data = [arr]
    pub = rospy.Publisher(topic, types[GRID_MAP_TYPE], queue_size=1, latch=True)
    pub.publish(msg)
    print("wrong map published", flush=True)
    seen = 0
    while not rospy.is_shutdown():
        if pub.get_num_connections() != seen:
            seen = pub.get_num_connections()
            print("subscribers %d" % seen, flush=True)
        time.sleep(0.05)
    return 0


def run_map_wrong_definition_first(t: Trial):
    t.core()
    log = open(os.path.join(t.workdir, "wrong_map_publisher.log"), "w")
    t.procs["wrong_map_publisher"] = subprocess.Popen(
        [sys.executable, "-m", "cqtd_ros1.chaos", "--wrong-map-publisher", "/elevation_map"],
        env=t.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def printed(text: str) -> Callable[[], bool]:
        def found() -> bool:
            with open(log.name) as f:
                return text in f.read()
        return found
    if not t.wait(printed("wrong map published"), 30.0, 0.1):
        raise CaseError("the wrong-definition publisher did not start")
    t.launch(map_from_topic=True, publish_map=False)
    connected = printed("subscribers 1")
    if not t.wait(connected, 10.0, 0.1):
        raise CaseError("the planner never connected to the wrong-definition publisher")
    t_conn = t.event("the planner connected to the wrong-definition publisher")
    t.wait(lambda: bool(t.planner_status(t_conn + 0.5)), 3.0, 0.1)   # its verdict on it
    seen = [d[2] for d in t.planner_status(t_conn)][-1:] or ["no diagnostics"]
    t_fault = t.publish_map(t.map_message())
    t.event("valid GridMap published after the wrong one (planner said %r)" % seen[0][:100])
    t.wait(lambda: bool(t.planner_status(t_fault + 1.5)), 5.0, 0.1)
    after = t.planner_status(t_fault + 1.5)
    t.t_transport = time.time()
    t.send_goal(GOAL)
    moving = t.wait(lambda: t.moving_since(t.t_transport) is not None or t.goal_ended(), 30.0, 0.1)
    moved = moving and not t.goal_ended()
    t_end = t.observe(t_fault, 0.0, 0.0)
    m = t.measure(t_fault, t_end)
    checks = [Check("accepted", bool(after) and after[-1][1] == 0,
                    "planner diagnostics after: %r" % (after[-1][2] if after else "none"),
                    "OK (a map)"),
              Check("plan", moved, "team moving: %s; %s" % (moved, goal_text(m["goal"])),
                    "the goal plans and the team moves"),
              crash_check(m)]
    return checks, m


def run_map_big_unreachable(t: Trial, budget: float = 4.0):
    t.require_clean_shutdown = True
    t.core()
    n, res = 2000, 0.05          # built before the launch: its CPU time must not load the graph
    h = np.full((n, n), 0.01, np.float32)        # flat, 1 cm up: its arrival shows in robot_z
    yy, xx = np.mgrid[0:n, 0:n] * res + 0.5 * res
    ring = np.hypot(xx - 20.0, yy - 20.0)
    h[(ring > 2.0) & (ring < 2.5)] = 1.0             # a 1 m wall around (20, 20)
    big = t.map_message(h, res, (0.5 * res, 0.5 * res))
    del h, yy, xx, ring
    t.launch(map_from_topic=True)
    t.transport()
    t_fault = t.publish_map(big)
    t.event("2000 x 2000 GridMap published (goal (20, 20) walled in)")
    got = t.wait(lambda: any(abs(s[1] - 0.01) < 1e-4 for s in t.samples("/team/state", t_fault)),
                 30.0, 0.1)
    t_map = next((s[0] for s in t.samples("/team/state", t_fault) if abs(s[1] - 0.01) < 1e-4),
                 None)
    g = t.send_goal((20.0, 20.0), budget)
    t.wait(lambda: g["done"] is not None, budget + 20.0, 0.1)
    t_end = t.observe(t_fault, 0.0, 0.0)
    m = t.measure(t_fault, t_end)
    start = g["active"] or g["sent"]
    took = (g["done"] - start) if g["done"] is not None else INF
    gap = max_gap([s[1] for s in t.samples("/team/progress")], t_fault,
                  g["done"] if g["done"] is not None else t_end)
    checks = [Check("map accepted", got, "in use %s after publishing" % fmt_s(
                  None if t_map is None else t_map - t_fault), "the planner plans on it"),
              Check("budget", took <= budget + t.targets.budget_slack_s,
                    "goal ended %s after it went active" % fmt_s(took).lstrip("+"),
                    "<= %.0f + %.2f s" % (budget, t.targets.budget_slack_s)),
              Check("aborted", g["state"] == "ABORTED" and bool(str(g["text"]).strip()),
                    goal_text(m["goal"]), "ABORTED with the reason"),
              Check("progress", gap <= t.targets.progress_gap_s,
                    "/team/progress longest pause %.2f s (stamps)" % gap,
                    "<= %.2f s" % t.targets.progress_gap_s),
              crash_check(m)]
    return checks, m


def run_startup(t: Trial):
    t.start()
    t_end = t.observe(time.time(), 3.0, 3.0)
    s = t.startup
    m = {"startup": s, "log": t.crashes(), "window_s": t_end - t.t_launch}
    checks = [Check("reaches OK", s["ok_after_s"] is not None,
                    "OK %.1f s after launch" % s["ok_after_s"], "team OK"),
              Check("no latched stop", not s["latched_stop"],
                    "latched: %s (%d distinct unlatched STOP reasons while starting)%s" % (
                        s["latched_stop"], len(s["stop_reasons"]),
                        "; latched on: " + "; ".join(s["latched_reasons"])[:300]
                        if s["latched_stop"] else ""), "no STOP latched"),
              crash_check(m)]
    return checks, m


@dataclass(frozen=True)
class Case:
    name: str
    geometry: str
    fault: str
    expected: str
    run: Callable[[Trial], Tuple[List[Check], dict]]
    repeat: bool = False        # the start-up case: launched --repeat times

    @property
    def id(self) -> str:
        return "%s.%s" % (self.name, self.geometry) if self.name.startswith("kill_") \
            else self.name


KILL_ROWS = (  # name, node, reason tokens, fault text, expected, lost_ok
    ("kill_champ_bridge", "/{robot}/champ_bridge", ("{robot}", "bridge"),
     "SIGKILL {robot}'s champ_bridge_node", "CHAMP input zeroed (watchdog); coupled STOP "
     "naming the bridge", False),
    ("kill_tracker", "/{robot}/tracker", ("{robot}", "tracker"), "SIGKILL {robot}'s tracker_node",
     "coupled STOP <= 0.3 s naming it", False),
    ("kill_cmd_mux", "/{robot}/cmd_mux", ("{robot}", "mux"), "SIGKILL {robot}'s cmd_mux_node",
     "coupled STOP <= 0.3 s naming it", False),
    ("kill_pose_ekf", "/{robot}/pose_ekf", ("{robot}", "pose_ekf"),
     "SIGKILL {robot}'s pose_ekf_node", "coupled STOP <= 0.3 s naming it", False),
    ("kill_team_planner", "/team/team_planner", ("planner",), "SIGKILL team_planner_node",
     "both stop; the goal ends (not ACTIVE; the client sees the server die, or LOST)", True),
    ("kill_mock_champ", "/{robot}/mock_champ", ("{robot}", "champ"),
     "SIGKILL {robot}'s mock_champ (CHAMP itself)", "both stop; the goal ends with a reason",
     False),
)
ALL_TARGETS = ("STOP <= 0.3 s naming it, both CHAMP inputs < 0.05 m/s <= 0.8 s, error <= 0.05 m, "
               "goal ended <= 3 s after the stop, no other crash")


def _cases() -> List[Case]:
    cases = []
    for geo in ("side_by_side", "in_line"):
        robot = GEOMETRIES[geo].robot
        for name, node, tokens, fault, expected, lost_ok in KILL_ROWS:
            cases.append(Case(name, geo, fault.format(robot=robot),
                              expected + "; " + ALL_TARGETS, kill_case(node, tokens,
                                                                        lost_ok=lost_ok)))
        cases.append(Case("kill_payload_monitor", geo, "SIGKILL payload_monitor_node",
                          "both stop via the muxes' safety timeout (<= 0.8 s), error <= 0.05 m, "
                          "goal ended; after the respawn /team/clear_stop works",
                          run_kill_monitor))
    cases += [
        Case("sigterm_champ_bridge", "side_by_side", "SIGTERM go1_a's champ_bridge_node "
             "(reference: it zeroes CHAMP on its way out)", "coupled STOP naming the bridge; "
             + ALL_TARGETS, kill_case("/{robot}/champ_bridge", ("{robot}", "bridge"),
                                      signal.SIGTERM)),
        Case("teleop_takeover", "side_by_side", "teleop takeover for 4 s (/team/teleop/enable + "
             "/team/teleop/cmd_vel), the payload driven 0.6 m sideways off the plan",
             "no STOP latched during teleop; hand-back moves on (replans) <= 5 s, without "
             "clear_stop",
             run_teleop_takeover),
        Case("calibration_folder", "side_by_side", "launched with calibration_dir:= a copy of "
             "calibration/ with both robots' limits at (0.30, 0.15, 0.30); the operator asks "
             "0.60 m/s for 4 s", "CHAMP's inputs within the folder's limits and at them; no "
             "STOP, no crash", run_calibration_folder),
        Case("teleop_no_deadman", "in_line", "go1_b/cmd_vel/teleop vy 0.25 m/s for 3 s without "
             "the deadman", "ignored: mux stays auto, no STOP, the team moves on",
             run_teleop_no_deadman),
        Case("map_all_1e30", "in_line", "GridMap with every height 1e30 on the map topic",
             "rejected with a reason, no crash, the old plan continues",
             bad_map_case(_all_1e30, "every height 1e30")),
        Case("map_empty_layer", "side_by_side", "GridMap layer with data=[]",
             "rejected with a clear reason, node survives, the old plan continues",
             bad_map_case(_empty_layer, "an empty elevation layer")),
        Case("map_wrong_definition_first", "side_by_side", "a publisher with a wrong GridMap "
             "definition (float64 layers) connects first, then a valid map",
             "the valid map is accepted, a plan succeeds", run_map_wrong_definition_first),
        Case("map_big_unreachable", "in_line", "valid 2000 x 2000 map, then a goal walled in "
             "(budget 4 s)", "planning ends <= budget + 1 s, ABORTED with the reason, "
             "/team/progress no pause > 0.15 s, no SIGKILL at shutdown", run_map_big_unreachable),
        Case("operator_stop", "in_line", "the operator's e-stop: /team/stop mid-transport",
             "coupled STOP naming the operator; " + ALL_TARGETS + "; clear_stop releases it",
             run_operator_stop),
        Case("preflight", "side_by_side", "cqtd preflight on the standing graph, then asked "
             "about a robot that is not there", "every check passes, exit 0 (e-stop exercised "
             "and cleared); the missing robot's topics FAIL, exit 1", run_preflight),
        Case("kill_trial_logger", "side_by_side", "SIGKILL trial_logger_node mid-transport",
             "no STOP, the team moves on; the recorder stops with it (bag readable); a WARN "
             "names the lost logging; respawned, it records split 2 and the gap",
             run_kill_trial_logger),
        Case("odom_future_stamp", "side_by_side", "one go1_a/odom/raw stamped now + 10 s",
             "no STOP, no outage (sensors/odom keeps flowing)", run_odom_future_stamp),
        Case("stall_pose_ekf", "side_by_side", "SIGSTOP go1_a's pose_ekf_node for 3 s "
             "mid-transport, then SIGCONT", "coupled STOP <= 0.4 s naming its pose; both CHAMP "
             "inputs zeroed, error <= 0.05 m, goal ended; the EKF back at >= 40 Hz 2 s after; "
             "clear_stop releases the team", run_stall_pose_ekf),
        Case("startup", "side_by_side", "start-up (launch, no goal)", "no exception in any node "
             "log, no STOP latched, the team reaches OK", run_startup, repeat=True),
    ]
    return cases


CASES = {c.id: c for c in _cases()}


# ------------------------------------------------------------------- runner
def run_child(case_id: str, workdir: str, planner: str) -> int:
    """One case on a fresh graph (this process), its result in <workdir>/result.json."""
    case = CASES[case_id]
    t = Trial(workdir, GEOMETRIES[case.geometry], planner)
    checks, m, error, before_fault = [], {}, "", ""
    t0 = time.time()
    try:
        checks, m = case.run(t)
    except CaseError as err:      # raised only before a case's fault
        error = before_fault = str(err)
    except Exception:  # the suite must report, whatever broke
        error = traceback.format_exc()[-1500:]
    finally:
        shutdown = t.teardown()
    if t.require_clean_shutdown:
        bad = [n for n, s in shutdown.get("escalated", []) if s == "SIGKILL"]
        checks.append(Check("clean shutdown", not bad and not shutdown["roslaunch_sigkilled"],
                            "SIGKILL needed for %s" % bad if bad else "no SIGKILL needed",
                            "no SIGKILL at shutdown"))
    bag = os.path.join(t.workdir, "trial.bag")
    if "t_fault" in m and os.path.isfile(bag):
        try:
            m["bag"] = bag_reading(bag, m["t_fault"], m["t_fault"] + m["window_s"])
        except Exception as err:  # a bag cut short: the live reading stands
            m["bag"] = {"error": str(err)}
    if error:
        checks.append(Check("ran", False, error.strip().splitlines()[-1][:300],
                            "reaches its fault"))
    result = {"id": case_id, "name": case.name, "geometry": case.geometry, "fault": case.fault,
              "expected": case.expected, "passed": bool(checks) and all(c.ok for c in checks),
              "checks": [asdict(c) for c in checks], "error": error, "measures": m,
              "startup": t.startup, "shutdown": shutdown, "events": t.events,
              "not_reached": before_fault,
              "duration_s": round(time.time() - t0, 1), "workdir": t.workdir}
    with open(os.path.join(t.workdir, "result.json"), "w") as f:
        json.dump(jsonable(result), f, indent=1)
    return 0


def run_case_process(case_id: str, workdir: str, planner: str, timeout: float) -> dict:
    """run_child in a fresh interpreter (rospy joins one master per process); its result."""
    os.makedirs(workdir, exist_ok=True)
    for stale in ("result.json", "pids.json"):
        if os.path.exists(os.path.join(workdir, stale)):
            os.remove(os.path.join(workdir, stale))
    env = dict(os.environ)
    env.pop("ROS_MASTER_URI", None)
    proc = subprocess.Popen([sys.executable, "-m", "cqtd_ros1.chaos", "--child", case_id,
                             "--workdir", workdir, "--planner", planner], env=env,
                            start_new_session=True)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pids_file = os.path.join(workdir, "pids.json")
        pids = json.load(open(pids_file)) if os.path.exists(pids_file) else {}
        for pid in pids.values():
            try:
                os.killpg(pid, signal.SIGKILL)
            except OSError:
                pass
        log = os.path.join(workdir, "roslaunch.log")
        if os.path.exists(log):
            kill_leftovers(open(log, errors="replace").read(), workdir)
    path = os.path.join(workdir, "result.json")
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    case = CASES[case_id]
    return {"id": case_id, "name": case.name, "geometry": case.geometry, "fault": case.fault,
            "expected": case.expected, "passed": False, "error": "the case process ended "
            "without a result (rc %s; timeout %.0f s)" % (proc.returncode, timeout),
            "checks": [], "measures": {}, "startup": {}, "shutdown": {}, "workdir": workdir}


def merge_repeats(results: List[dict]) -> dict:
    """The start-up case's N launches as one row."""
    first = dict(results[0])
    ok = [r for r in results if r["passed"]]
    times = [r["startup"].get("ok_after_s") for r in results if r.get("startup")]
    times = [v for v in times if v is not None]
    failed = ["#%d: %s" % (i + 1, "; ".join(c["name"] + " " + c["measured"] for c in r["checks"]
                                             if not c["ok"]) or r.get("error", "")[:200])
              for i, r in enumerate(results) if not r["passed"]]
    first["checks"] = [asdict(Check(
        "launches", len(ok) == len(results), "%d/%d clean%s%s" % (
            len(ok), len(results), "; OK %.1f-%.1f s after launch" % (min(times), max(times))
            if times else "", "; " + "; ".join(failed) if failed else ""),
        "every launch: OK, no latched STOP, no exception"))]
    first["passed"] = len(ok) == len(results)
    first["repeats"] = results
    return first


def write_report(path: str, rows: List[dict], meta: dict) -> None:
    """results/chaos.md (the table) and the JSON beside it (every measurement)."""
    def cell(s: str) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    passed = sum(1 for r in rows if r["passed"])
    lines = ["# Chaos suite: faults injected into the running sim graph (SPEC 9)", ""] + (
        [meta["note"], ""] if meta.get("note") else []) + [
             "Machine: %s. Date: %s. Commit: `%s`. Planner: %s. Run time %.0f s." % (
                 meta["machine"], meta["date"], meta["revision"], meta["planner"],
                 meta["duration_s"]),
             "", "Rerun: `make chaos` (every case, start-up x%d), or `source "
             "catkin_ws/devel/setup.bash && .venv/bin/python3 -m cqtd_ros1.chaos --out %s "
             "[--cases NAME ...] [--repeat N]` (`--list` names the cases). Each case is one "
             "fresh graph (`sim.launch`, two mock Go1s on a flat 12 m x 8 m map, goal 7 m ahead); "
             "faults are injected once both robots' true speed > %.2f m/s for %.0f s. Logs and "
             "trial bags: `%s/<case>/`; every measurement: `%s`." % (
                 meta["repeat"], meta["out"], TARGETS.moving_speed, TARGETS.moving_hold_s,
                 meta["workdir"], os.path.basename(meta["json"])),
             "", "Reading the table:", "",
             "- Times are s after the fault, wall clock (the graph's clock): receive times, "
             "except 'decided' (the STOP's header stamp, the monitor's decision).",
             "- zero: both robots' CHAMP input (`<ns>/cmd_vel`, the last message from any "
             "publisher) below %.2f m/s from then until the case ended; 'true speeds': the same "
             "for the ground-truth speeds." % TARGETS.zero_speed,
             "- Mount error: the largest true | |m_a - m_b| - D |, from `/sim/mount_distance` "
             "and the ground truths. A robot whose simulator was killed (kill_mock_champ) is "
             "held where it was last seen, so in line the error after the fault is the other "
             "robot's stopping distance.",
             "- goal: the transport goal's state and text as its `SimpleActionClient` sees "
             "them; LOST is what a client sees once a respawned server no longer knows it.",
             "- crash: roslaunch's 'process has died' for any node but the one killed, and "
             "Python tracebacks in the nodes' output while the case ran (shutdown ones are "
             "listed below the table).", "",
             "**%d of %d cases pass.**" % (passed, len(rows)), "",
             "| # | case | geometry | fault | expected | measured | result |",
             "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        measured = "; ".join(("**%s** " % c["name"] if not c["ok"] else "") + c["measured"]
                             for c in r["checks"]) or r.get("error", "")
        bag = r.get("measures", {}).get("bag") or {}
        if bag.get("zero_s") is not None or bag.get("stop_received_s") is not None:
            measured += " (bag: zero %s, STOP received %s)" % (fmt_s(bag.get("zero_s")),
                                                              fmt_s(bag.get("stop_received_s")))
        if r.get("retried_after"):
            measured += " (after %d graph(s) that did not reach the fault: %s)" % (
                len(r["retried_after"]), "; ".join(e[:160] for e in r["retried_after"]))
        bad = [c["name"] for c in r["checks"] if not c["ok"]]
        lines.append("| %d | %s | %s | %s | %s | %s | %s |" % (
            i, r["id"], r["geometry"], cell(r["fault"]), cell(r["expected"]), cell(measured),
            "PASS" if r["passed"] else "FAIL (%s)" % ", ".join(bad)))
    ups = [r for row in rows for r in row.get("repeats", [row]) if r.get("startup")]
    clean = [r for r in ups if r["startup"].get("ok_after_s") is not None
             and not r["startup"].get("latched_stop") and not r["startup"].get("tracebacks")]
    downs = [r for row in rows for r in row.get("repeats", [row]) if r.get("shutdown")]
    tb = sorted({s for r in downs for s in r["shutdown"].get("tracebacks", [])})
    lines += ["", "Start-up over every launch of this run: %d of %d clean (OK reached, no latched "
              "STOP, no traceback before OK)." % (len(clean), len(ups)),
              "Shutdown (SIGINT to roslaunch): %d of %d without escalation; tracebacks seen at "
              "shutdown: %s." % (sum(1 for r in downs if not r["shutdown"].get("escalated")),
                                 len(downs), "; ".join(tb)[:600] or "none")]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(meta["json"], "w") as f:
        json.dump(jsonable({"meta": meta, "targets": asdict(TARGETS), "cases": rows}), f, indent=1)


def select(names: Sequence[str]) -> List[str]:
    """Case ids for ``--cases`` entries (an id, or a name for all its geometries)."""
    if not names:
        return list(CASES)
    ids = []
    for n in names:
        found = [i for i, c in CASES.items() if n in (i, c.name)]
        if not found:
            raise SystemExit("unknown case %r; cases: %s" % (n, ", ".join(CASES)))
        ids += [i for i in found if i not in ids]
    return ids


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/chaos.md", help="Markdown report (JSON beside it)")
    ap.add_argument("--cases", nargs="*", default=[], help="case ids or names (default: all)")
    ap.add_argument("--repeat", type=int, default=5, help="launches of the start-up case")
    ap.add_argument("--workdir", default="out/chaos", help="per-case logs and bags")
    ap.add_argument("--planner", default="astar", help="sim.launch planner")
    ap.add_argument("--case-timeout", type=float, default=300.0, help="s per case process")
    ap.add_argument("--retries", type=int, default=1,
                    help="fresh graphs for a case that did not reach its fault (start-up or "
                         "transport failed; the earlier errors are reported)")
    ap.add_argument("--note", default="", help="a line for the report, under its title")
    ap.add_argument("--list", action="store_true", help="print the case ids and exit")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--wrong-map-publisher", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.wrong_map_publisher:
        return wrong_map_publisher_main(args.wrong_map_publisher)
    if args.child:
        return run_child(args.child, args.workdir, args.planner)
    if args.list:
        for i, c in CASES.items():
            print("%-34s %s" % (i, c.fault))
        return 0
    ids = select(args.cases)
    json_path = os.path.splitext(args.out)[0] + ".json"
    meta = {"machine": machine(), "revision": revision(), "planner": args.planner,
            "date": datetime.datetime.utcnow().strftime("%Y-%m-%d %H:%M UTC"), "out": args.out,
            "json": json_path, "workdir": args.workdir, "repeat": args.repeat, "duration_s": 0.0,
            "note": args.note}
    rows, t0 = [], time.time()
    for k, cid in enumerate(ids, 1):
        n = max(1, args.repeat) if CASES[cid].repeat else 1
        results = []
        for j in range(n):
            tag = cid if n == 1 else "%s_%d" % (cid, j + 1)
            say("case %d/%d: %s" % (k, len(ids), tag))
            r = run_case_process(cid, os.path.join(args.workdir, tag), args.planner,
                                 args.case_timeout)
            missed = []
            while r.get("not_reached") and len(missed) < args.retries:
                missed.append(r["not_reached"])
                say("%s did not reach its fault (%s): again on a fresh graph"
                    % (tag, r["not_reached"][:200]))
                r = run_case_process(cid, os.path.join(args.workdir, "%s_retry%d"
                                                       % (tag, len(missed))),
                                     args.planner, args.case_timeout)
            r["retried_after"] = missed
            say("%s: %s (%.0f s)%s" % (tag, "PASS" if r["passed"] else "FAIL",
                                       r.get("duration_s") or 0.0, "".join(
                                           "\n    x %s: %s" % (c["name"], c["measured"])
                                           for c in r["checks"] if not c["ok"])))
            results.append(r)
        rows.append(merge_repeats(results) if n > 1 else results[0])
        meta["duration_s"] = time.time() - t0
        write_report(args.out, rows, meta)
    say("%d of %d cases pass; report %s" % (sum(r["passed"] for r in rows), len(rows), args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
