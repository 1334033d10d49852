"""Preflight: is this graph ready for a field trial? A pass/fail list and an exit code.

    python -m cqtd_ros1.preflight [--robots go1_a go1_b] [--window 3] [--no-estop] [--json F]
    cqtd preflight ...                    (the same)
    roslaunch cqtd_ros1 preflight.launch robots:=go1_a    (on one robot's laptop)

Run with the graph up and the team standing (before a goal): it listens for ``--window`` s and
checks

* **rates**: every expected topic alive at its rate (config/preflight.yaml: per robot CHAMP's
  ``odom/raw`` and ``imu/data``, the EKF's ``odometry/filtered``, the bridge's ``cmd_vel``,
  ``champ_ok``; the team's ``safety``, ``progress``, ``state``);
* **clocks**: each robot's and the team's stamped topics stamped within ``clock_tolerance_s``
  of this machine's receive time (laptops' clocks compared through their messages: an offset
  shows as a lead or lag of every stamp; run it on each laptop);
* **calibration and model**: the calibration folder loads and names these robots; the shipped
  model loads; the planner node reports the planner it was asked for (not ``astar`` in place
  of a model that did not load);
* **TF**: ``map -> <robot>/base_footprint`` for each robot, and each sensor message's frame
  (the IMU's ``frame_id``, the odometry's ``child_frame_id``) to the base;
* **map**: the planner's map known and clear under both robots and the payload where they
  stand (the terrain rules of ``describe_start``; unknown terrain is named as such; the
  mount distance of the fused poses is the payload monitor's to judge);
* **e-stop**: ``/team/stop`` latches a STOP naming the operator and both robots' muxes go to
  ``stop`` with CHAMP's input at zero, then ``/team/clear_stop`` releases it (skipped with
  ``--no-estop``; refused while a transport is under way).
"""

import argparse
import json
import math
import os
import sys
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import yaml

CONFIG = os.path.join(os.path.dirname(__file__), "..", "..", "config", "preflight.yaml")


@dataclass
class Result:
    check: str
    ok: bool
    detail: str
    warn: bool = False       # passed, with something a person should know


def load_config(path: str = CONFIG) -> dict:
    with open(path) as f:
        cfg = yaml.safe_load(f) or {}
    for key in ("robot_topics", "team_topics", "clock_tolerance_s", "stamped_robot_topics",
                "stamped_team_topics", "stop_within_s", "zero_speed"):
        if key not in cfg:
            raise ValueError("%s: missing key %r" % (path, key))
    return cfg


class Listener:
    """Counts messages per topic and keeps (receive - stamp) of stamped ones."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.times: Dict[str, List[float]] = {}
        self.offsets: Dict[str, List[float]] = {}
        self.last: Dict[str, object] = {}
        self.status: Dict[str, object] = {}   # the last diagnostic status, by name
        self.subs = []

    def listen(self, topic: str, timeout: float = 2.0) -> bool:
        import rospy
        import rostopic

        cls, real, _ = rostopic.get_topic_class(topic, blocking=False)
        if cls is None:
            return False
        self.times.setdefault(topic, [])

        def cb(msg, topic=topic):
            now = time.time()
            with self.lock:
                self.times[topic].append(now)
                self.last[topic] = msg
                for st in getattr(msg, "status", ()) if topic == "/diagnostics" else ():
                    self.status[st.name] = st
                header = getattr(msg, "header", None)
                if header is not None and header.stamp.to_sec() > 0:
                    self.offsets.setdefault(topic, []).append(now - header.stamp.to_sec())
        self.subs.append(rospy.Subscriber(real, cls, cb, queue_size=50))
        return True

    def rate(self, topic: str, t0: float, t1: float) -> float:
        with self.lock:
            n = sum(1 for t in self.times.get(topic, []) if t0 <= t <= t1)
        return n / max(t1 - t0, 1e-6)

    def close(self) -> None:
        for s in self.subs:
            s.unregister()


def check_rates(lis: Listener, topics: Dict[str, float], t0: float, t1: float) -> List[Result]:
    out = []
    for topic, least in topics.items():
        if topic not in lis.times:
            out.append(Result("rate %s" % topic, False, "not published (no publisher known to "
                                                        "the master)"))
            continue
        r = lis.rate(topic, t0, t1)
        out.append(Result("rate %s" % topic, r >= least, "%.1f Hz (needs >= %.1f)" % (r, least)))
    return out


def check_clocks(lis: Listener, topics: Sequence[str], tol: float) -> List[Result]:
    out = []
    for topic in topics:
        offs = lis.offsets.get(topic, [])
        if not offs:
            out.append(Result("clock %s" % topic, False, "no stamped message received"))
            continue
        med = sorted(offs)[len(offs) // 2]
        out.append(Result("clock %s" % topic, abs(med) <= tol,
                          "stamps %+.3f s behind this machine's clock (median of %d; "
                          "tolerance %.3f s)" % (med, len(offs), tol)))
    return out


def check_calibration_and_model(robots: Sequence[str], cal_dir: str,
                                lis: Listener) -> Tuple[List[Result], object]:
    from cqtd.calibration import TeamGeometry

    out, geom = [], None
    try:
        geom = TeamGeometry.load(cal_dir)
        names = list(geom.robot_names)
        ok = all(r.strip("/") in names for r in robots)
        out.append(Result("calibration", ok, "%s: robots %s%s" % (
            cal_dir, names, "" if ok else "; these robots are not in it: %s" % [
                r for r in robots if r.strip("/") not in names])))
    except Exception as err:  # the check reports it
        out.append(Result("calibration", False, "%s does not load: %s" % (cal_dir, err)))
    import rospy

    asked = rospy.get_param("/team/team_planner/planner", None)
    try:
        from cqtd.learning.checkpoint import load_checkpoint
        from cqtd.planning.diffusion import default_model_dir

        d = default_model_dir()
        ck = load_checkpoint(d)
        out.append(Result("model", True, "%s loads (horizon %d, channels %d)" % (
            d, ck.config.model.horizon, ck.config.model.channels)))
    except Exception as err:  # the check reports it
        out.append(Result("model", asked != "cqtd", "the model does not load: %s" % err))
    with lis.lock:
        st = lis.status.get("team_planner")
    running = None if st is None else {v.key: v.value for v in st.values}.get("planner")
    if asked is None:
        out.append(Result("planner", False, "no /team/team_planner/planner parameter: is the "
                                            "team launch running?"))
    elif running is None:
        out.append(Result("planner", False, "no team_planner diagnostics heard"))
    else:
        out.append(Result("planner", running == asked, "asked for %s, running %s" % (
            asked, running)))
    return out, geom


def check_tf(robots: Sequence[str], lis: Listener, window: float) -> List[Result]:
    import rospy
    import tf2_ros

    buf = tf2_ros.Buffer()
    tf2_ros.TransformListener(buf)
    deadline = time.time() + window
    out = []
    for r in robots:
        base = "%s/base_footprint" % r.strip("/")
        ok = False
        while not ok and time.time() < deadline:
            ok = buf.can_transform("map", base, rospy.Time(0), rospy.Duration(0.2))
        out.append(Result("tf map -> %s" % base, ok, "available" if ok else
                          "not in TF after %.1f s (the EKF publishes map -> odom -> base)"
                          % window))
        with lis.lock:
            imu = lis.last.get("/%s/imu/data" % r.strip("/"))
            odom = lis.last.get("/%s/odom/raw" % r.strip("/"))
        for what, frame in (("imu frame", imu.header.frame_id if imu else None),
                            ("odometry child frame", odom.child_frame_id if odom else None)):
            if not frame:
                continue      # empty: the base itself
            f = frame.strip("/")
            ok = f == base or buf.can_transform(base, f, rospy.Time(0), rospy.Duration(0.5))
            out.append(Result("tf %s %s" % (r, what), ok, "%s -> %s %s" % (
                f, base, "available" if ok else "missing: its messages cannot be fused")))
    return out


def check_map_under_start(robots: Sequence[str], geom, lis: Listener) -> List[Result]:
    import numpy as np
    import rospy

    from cqtd.team.constraints import describe_start, evaluate_states

    if geom is None:
        return [Result("map under the team", False, "no calibration to judge it with")]
    emap = None
    map_file = rospy.get_param("/team/team_planner/map_file", "")
    try:
        if map_file:
            from cqtd.io.task_file import load_tasks

            emap = load_tasks(map_file).map
        else:
            from cqtd_ros1.gridmap import GridMapDecoder

            topic = rospy.get_param("/team/team_planner/map_topic", "/elevation_map")
            with lis.lock:
                raw = lis.last.get(topic)
            if raw is not None:
                emap = GridMapDecoder(rospy.get_param("/team/team_planner/map_layer",
                                                      "elevation")).decode(raw)
    except Exception as err:  # the check reports it
        return [Result("map under the team", False, "the planner's map does not load: %s" % err)]
    if emap is None:
        return [Result("map under the team", False, "no map (map_file empty and nothing on the "
                                                    "map topic)")]
    with lis.lock:
        state = lis.last.get("/team/state")
    if state is None:
        return [Result("map under the team", False, "no /team/state (fused poses) heard")]
    xy = np.array([[[p.x, p.y] for p in state.robots]])
    yaw = np.array([[p.theta for p in state.robots]])
    # the terrain's rules only: the fused poses' mount distance (a few cm of estimate noise
    # against a 0.03 m tolerance) is the payload monitor's to judge, not the map's
    from cqtd.team.constraints import Violation

    terrain = (1 << Violation.ROBOT_1_TERRAIN) | (1 << Violation.ROBOT_2_TERRAIN) | \
        (1 << Violation.PAYLOAD_TERRAIN)
    mask = int(evaluate_states(emap, geom, xy, yaw).violations[0]) & terrain
    known = float(np.isfinite(emap.elevation).mean())
    if mask:
        return [Result("map under the team", False, "where the team stands it is %s (map %.0f %% "
                                                    "known)" % (describe_start(
                                                        emap, geom, xy[0], yaw[0], mask),
                                                        100 * known))]
    return [Result("map under the team", True, "known and valid under both robots (map %.0f %% "
                                               "known)" % (100 * known), warn=known < 0.5)]


def check_estop(robots: Sequence[str], lis: Listener, cfg: dict) -> List[Result]:
    import rospy
    from std_srvs.srv import Trigger

    with lis.lock:
        progress = lis.last.get("/team/progress")
    if progress is not None and progress.active:
        return [Result("e-stop", False, "a transport is under way: preflight exercises the "
                                        "e-stop only on a standing team (--no-estop to skip)")]
    try:
        rospy.wait_for_service("/team/stop", 5.0)
        rospy.wait_for_service("/team/clear_stop", 5.0)
    except rospy.ROSException as err:
        return [Result("e-stop", False, "the monitor's services are missing: %s" % err)]
    t0 = time.time()
    rospy.ServiceProxy("/team/stop", Trigger)()
    within = float(cfg["stop_within_s"])
    zero = float(cfg["zero_speed"])

    def stopped() -> Tuple[bool, str]:
        with lis.lock:
            safety = lis.last.get("/team/safety")
            muxes = [lis.last.get("/%s/mux/active" % r.strip("/")) for r in robots]
            cmds = [lis.last.get("/%s/cmd_vel" % r.strip("/")) for r in robots]
        named = safety is not None and safety.level == 2 and any(
            "operator" in x for x in safety.reasons)
        modes = [m.data if m is not None else None for m in muxes]
        speeds = [math.hypot(c.linear.x, c.linear.y) if c is not None else None for c in cmds]
        ok = named and all(m == "stop" for m in modes) and all(
            s is not None and s < zero for s in speeds)
        return ok, "safety %s, muxes %s, CHAMP inputs %s m/s" % (
            "STOP naming the operator" if named else "not STOP", modes,
            ["-" if s is None else "%.3f" % s for s in speeds])

    ok, what = stopped()
    while not ok and time.time() - t0 < within:
        time.sleep(0.02)
        ok, what = stopped()
    took = time.time() - t0
    out = [Result("e-stop", ok, "%s after %.2f s (needs <= %.2f s)" % (what, took, within))]
    res = None
    deadline = time.time() + 5.0
    while time.time() < deadline:
        res = rospy.ServiceProxy("/team/clear_stop", Trigger)()
        if res.success:
            break
        time.sleep(0.3)
    out.append(Result("e-stop cleared", bool(res and res.success),
                      "clear_stop: %s" % (res.message if res else "no answer")))
    return out


def run(robots: Sequence[str], window: float, estop: bool, cal_dir: str,
        cfg: dict, say: Callable[[str], None] = print) -> List[Result]:
    import rospy

    rospy.init_node("preflight", anonymous=True, disable_signals=True)
    lis = Listener()
    robot_topics = {"/%s/%s" % (r.strip("/"), t): float(hz)
                    for r in robots for t, hz in cfg["robot_topics"].items()}
    team_topics = {t: float(hz) for t, hz in cfg["team_topics"].items()}
    extra = ["/%s/mux/active" % r.strip("/") for r in robots] + ["/diagnostics"]
    map_topic = rospy.get_param("/team/team_planner/map_topic", "")
    if map_topic and not rospy.get_param("/team/team_planner/map_file", ""):
        extra.append(map_topic)
    for topic in list(robot_topics) + list(team_topics) + extra:
        lis.listen(topic)
    say("preflight: listening %.1f s to %d topics ..." % (window, len(lis.times)))
    time.sleep(0.5)                      # subscriptions connect
    t0 = time.time()
    time.sleep(window)
    t1 = time.time()
    results = check_rates(lis, dict(robot_topics, **team_topics), t0, t1)
    results += check_clocks(lis, ["/%s/%s" % (r.strip("/"), t) for r in robots
                                  for t in cfg["stamped_robot_topics"]]
                            + list(cfg["stamped_team_topics"]), float(cfg["clock_tolerance_s"]))
    cal_results, geom = check_calibration_and_model(robots, cal_dir, lis)
    results += cal_results
    results += check_tf(robots, lis, window)
    results += check_map_under_start(robots, geom, lis)
    if estop:
        results += check_estop(robots, lis, cfg)
    lis.close()
    return results


def main(argv: Optional[List[str]] = None) -> int:
    from cqtd.calibration import DEFAULT_CALIBRATION_DIR

    ap = argparse.ArgumentParser(prog="cqtd preflight", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=["go1_a", "go1_b"])
    ap.add_argument("--window", type=float, default=3.0, help="s of listening")
    ap.add_argument("--no-estop", action="store_true", help="do not exercise the e-stop")
    ap.add_argument("--calibration-dir", default="", help="default: the team launch's, else "
                                                           "the repository's")
    ap.add_argument("--config", default=CONFIG, help="expected rates and tolerances")
    ap.add_argument("--json", default="", help="also write the results here")
    args = ap.parse_args(argv)
    import rosgraph
    import rospy

    if not rosgraph.is_master_online():
        print("FAIL master: no ROS master at %s" % os.environ.get("ROS_MASTER_URI", "(unset)"))
        return 1
    cfg = load_config(args.config)
    cal_dir = args.calibration_dir or rospy.get_param("/team/team_planner/calibration_dir",
                                                      "") or DEFAULT_CALIBRATION_DIR
    results = run(args.robots, args.window, not args.no_estop, cal_dir, cfg)
    width = max(len(r.check) for r in results)
    for r in results:
        tag = "PASS" if r.ok and not r.warn else "WARN" if r.ok else "FAIL"
        print("%s  %-*s  %s" % (tag, width, r.check, r.detail))
    failed = [r for r in results if not r.ok]
    print("preflight: %d checks, %d failed" % (len(results), len(failed)))
    if args.json:
        with open(args.json, "w") as f:
            json.dump([asdict(r) for r in results], f, indent=1)
    rospy.signal_shutdown("preflight done")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
