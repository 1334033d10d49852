"""Analyse a logged trial bag: control-loop timing and the team's reaction to STOPs.

    python -m cqtd_ros1.trial_analysis TRIAL.bag [--out results/loop_timing.md]

* Loop timing: for each command topic (``<ns>/cmd_vel/auto`` from the trackers, ``cmd_vel/mux``,
  ``cmd_vel`` to CHAMP) the rate and the period's median, p99 and max, from the bag's receive
  times (what the recorder saw, i.e. including transport).
* Stop reaction: for each transition of ``/team/safety`` into STOP, how long until BOTH robots'
  ``cmd_vel/mux`` were zero (the coupled stop of the rigid payload).
* Worst stretch: when the payload's mount distance was furthest from D (the simulator's true
  ``/sim/mount_distance`` where recorded, else the fused ``/team/state``) and what the graph
  was doing then: the progress clock, the safety level, each robot's mux source, command,
  tracking error and the longest gap in its command and pose streams around that moment.
"""

import argparse
import os
import sys
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

COMMAND_TOPICS = ("cmd_vel/auto", "cmd_vel/mux", "cmd_vel")


@dataclass
class TopicTiming:
    topic: str
    messages: int
    rate_hz: float
    period_median_ms: float
    period_p99_ms: float
    period_max_ms: float


def _times(bag, topic: str, start: Optional[float] = None, end: Optional[float] = None):
    return [t.to_sec() for _, _, t in bag.read_messages(topics=[topic])
            if (start is None or t.to_sec() >= start) and (end is None or t.to_sec() <= end)]


def loop_timing(bag_path: str, robots=("go1_a", "go1_b"),
                active_only: bool = True) -> List[TopicTiming]:
    """Timing of the command topics; ``active_only`` restricts to the span in which a plan was
    being executed (``/team/progress`` active)."""
    import rosbag

    out = []
    with rosbag.Bag(bag_path) as bag:
        span = (None, None)
        if active_only:
            act = [t.to_sec() for _, m, t in bag.read_messages(topics=["/team/progress"])
                   if m.active]
            if act:
                span = (act[0], act[-1])
        for r in robots:
            for name in COMMAND_TOPICS:
                topic = "/%s/%s" % (r, name)
                t = np.array(_times(bag, topic, *span))
                if len(t) < 3:
                    continue
                dt = np.diff(t)
                out.append(TopicTiming(topic, len(t), (len(t) - 1) / (t[-1] - t[0]),
                                       1e3 * float(np.median(dt)),
                                       1e3 * float(np.percentile(dt, 99)),
                                       1e3 * float(dt.max())))
    return out


def stop_reactions(bag_path: str, robots=("go1_a", "go1_b"), eps: float = 1e-6
                   ) -> List[Dict[str, float]]:
    """For each OK/SLOW -> STOP transition: seconds until both robots' mux output was zero
    (inf if it never was before the bag ended)."""
    import rosbag

    with rosbag.Bag(bag_path) as bag:
        safety = [(t.to_sec(), m.level, list(m.reasons))
                  for _, m, t in bag.read_messages(topics=["/team/safety"])]
        cmds = {r: [(t.to_sec(), max(abs(m.linear.x), abs(m.linear.y), abs(m.angular.z)))
                    for _, m, t in bag.read_messages(topics=["/%s/cmd_vel/mux" % r])]
                for r in robots}
    out = []
    prev = None
    for t, level, reasons in safety:
        if level == 2 and prev is not None and prev != 2:
            zero_at = []
            for r in robots:
                after = [tc for tc, mag in cmds[r] if tc >= t and mag <= eps]
                zero_at.append(after[0] - t if after else float("inf"))
            out.append({"t": t, "both_zero_after_s": max(zero_at),
                        "reason": reasons[0] if reasons else ""})
        prev = level
    return out


def _last_before(items, t: float):
    """The value of the last (stamp, value) at or before t in a time-ordered list, or None."""
    found = None
    for stamp, value in items:
        if stamp > t:
            break
        found = value
    return found


def _largest_gap(stamps: List[float], t: float, window: float) -> float:
    """The longest interval (s) between messages within +-window of t (inf: none there)."""
    near = [s for s in stamps if abs(s - t) <= window]
    if len(near) < 2:
        return float("inf")
    return float(np.max(np.diff(near)))


def worst_stretch(bag_path: str, robots=("go1_a", "go1_b"),
                  mount_distance: Optional[float] = None, window: float = 1.0
                  ) -> Optional[Dict[str, object]]:
    """The moment the mount distance was furthest from ``mount_distance`` (m; None: the
    shipped calibration's D) and the graph's state then (None when the bag holds neither
    distance topic).

    Keys: ``t`` (s after the bag's first message), ``error`` (m, signed), ``source`` ("true" or
    "fused"); ``progress`` (t_ref, rate, active), ``safety`` (level, reasons) and, per robot,
    ``mux`` (the active source), ``cmd`` (the mux output's vx, vy, wz), ``tracking_error``
    (m) and ``gaps`` (the longest gap, s, in its ``cmd_vel/mux``, ``odometry/filtered`` and
    ``ground_truth`` within +-``window`` s: a stalled loop shows here).
    """
    import rosbag

    if mount_distance is None:
        from cqtd.calibration import default_geometry

        mount_distance = default_geometry().mount_distance
    with rosbag.Bag(bag_path) as bag:
        t0 = bag.get_start_time()

        def read(topic, value):
            return [(t.to_sec(), value(m)) for _, m, t in bag.read_messages(topics=[topic])]

        series = read("/sim/mount_distance", lambda m: m.data - mount_distance)
        source = "true"
        if not series:
            series = read("/team/state", lambda m: m.mount_distance_error)
            source = "fused"
        series = [(t, e) for t, e in series if np.isfinite(e)]
        if not series:
            return None
        t_worst, err = max(series, key=lambda te: abs(te[1]))
        progress = read("/team/progress", lambda m: (round(m.t_ref, 3), round(m.rate, 3),
                                                     m.active))
        safety = read("/team/safety", lambda m: (int(m.level), list(m.reasons)))
        out = {"t": t_worst - t0, "error": err, "source": source,
               "progress": _last_before(progress, t_worst),
               "safety": _last_before(safety, t_worst)}  # type: Dict[str, object]
        for r in robots:
            ns = "/" + r
            cmds = read(ns + "/cmd_vel/mux", lambda m: (round(m.linear.x, 3),
                                                        round(m.linear.y, 3),
                                                        round(m.angular.z, 3)))
            out[r] = {
                "mux": _last_before(read(ns + "/mux/active", lambda m: m.data), t_worst),
                "cmd": _last_before(cmds, t_worst),
                "tracking_error": _last_before(read(ns + "/tracker/error", lambda m: m.data),
                                               t_worst),
                "gaps": {name: round(_largest_gap(_times(bag, ns + "/" + name), t_worst,
                                                  window), 3)
                         for name in ("cmd_vel/mux", "odometry/filtered", "ground_truth")}}
    return out


def write_markdown(path: str, bag_path: str, timings: List[TopicTiming]) -> None:
    lines = ["# Control-loop timing (sim)", "",
             "From `%s`, while a plan was executing; receive times in the trial bag." %
             os.path.basename(bag_path), "",
             "| topic | messages | rate (Hz) | period median (ms) | period p99 (ms) | period max (ms) |",
             "|---|---|---|---|---|---|"]
    for t in timings:
        lines.append("| %s | %d | %.1f | %.1f | %.1f | %.1f |" % (
            t.topic, t.messages, t.rate_hz, t.period_median_ms, t.period_p99_ms,
            t.period_max_ms))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("bag")
    ap.add_argument("--out", default="", help="write the timing table here (Markdown)")
    args = ap.parse_args(argv)
    timings = loop_timing(args.bag)
    for t in timings:
        print("%-24s %5d msgs  %6.1f Hz  median %6.1f ms  p99 %6.1f ms  max %6.1f ms"
              % (t.topic, t.messages, t.rate_hz, t.period_median_ms, t.period_p99_ms,
                 t.period_max_ms))
    for s in stop_reactions(args.bag):
        print("STOP at %.2f (%s): both robots at zero after %.3f s"
              % (s["t"], s["reason"], s["both_zero_after_s"]))
    worst = worst_stretch(args.bag)
    if worst is not None:
        print("worst stretch (%s): %+.3f m at %.2f s; %s"
              % (worst["source"], worst["error"], worst["t"],
                 {k: v for k, v in worst.items() if k not in ("source", "error", "t")}))
    if args.out:
        write_markdown(args.out, args.bag, timings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
