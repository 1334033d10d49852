"""The simulated graph's CPU load and message latency, measured: ``python -m cqtd_ros1.graph_load``.

Launches ``sim.launch`` the way the chaos suite does (``chaos_harness.Trial``: its flat task,
the team in line or side by side, the trial recorder on), then samples every process of the
graph from ``/proc`` (user + system time) while the team stands after start-up, and again while
it carries the payload towards the goal; beside that it measures how old sensor messages are
when a subscriber gets them (receive time minus the header stamp), one hop from the mock
(``odom/raw``) and two (``sensors/odom``, relayed by the bridge). Writes a Markdown table and
its JSON (``--out``). On a 2-core machine the whole graph runs at the edge of the CPU: this is
the measurement to repeat when the graph's load changes (docs/nodes.md names each node).

The measuring process itself (its recorders) is reported on its own line, not in the graph's
total.
"""

import argparse
import datetime
import json
import os
import sys
import time
from typing import Dict, List, Optional, Sequence

import numpy as np

from cqtd_ros1.procfs import TICK_HZ, cpu_ticks, descendants, process_names


# ------------------------------------------------------------------ CPU
def cpu_shares(before: Dict[int, int], after: Dict[int, int], seconds: float) -> Dict[int, float]:
    """Per pid, % of one core over ``seconds`` (pids in both samples)."""
    return {pid: 100.0 * (after[pid] - before[pid]) / TICK_HZ / seconds
            for pid in after if pid in before}


def sample_cpu(roots: Sequence[int], seconds: float) -> Dict[str, float]:
    """% of one core per process name (summed over same-named processes) over ``seconds``."""
    pids = descendants(roots, include_roots=True)
    names = process_names(pids)
    t0 = time.monotonic()
    before = {p: t for p in pids for t in [cpu_ticks(p)] if t is not None}
    time.sleep(seconds)
    after = {p: t for p in pids for t in [cpu_ticks(p)] if t is not None}
    shares = cpu_shares(before, after, time.monotonic() - t0)
    out = {}   # type: Dict[str, float]
    for pid, share in shares.items():
        name = names.get(pid, str(pid))
        out[name] = out.get(name, 0.0) + share
    return out


def reference_ms(runs: int = 5) -> float:
    """ms of a fixed pure-Python loop (the fastest of ``runs``): this machine's speed at the
    time, to compare runs by (the same graph measured 118-145 % of a core on this VM an hour
    apart, with the reference 200-215 ms)."""
    best = float("inf")
    for _ in range(runs):
        t, s = time.perf_counter(), 0
        for i in range(2000000):
            s += i * i
        best = min(best, time.perf_counter() - t)
    return 1000.0 * best


# ------------------------------------------------------------------ latency
class Ages:
    """Receive time minus header stamp of every message on a few Odometry topics."""

    def __init__(self, topics: Sequence[str]) -> None:
        import rospy
        from nav_msgs.msg import Odometry

        self.ages = {t: [] for t in topics}   # type: Dict[str, List[float]]
        self.on = False
        self.subs = [rospy.Subscriber(t, Odometry, self._cb, t, queue_size=100,
                                      tcp_nodelay=True) for t in topics]

    def _cb(self, msg, topic: str) -> None:
        import rospy
        if self.on:
            self.ages[topic].append(rospy.get_time() - msg.header.stamp.to_sec())

    def take(self) -> Dict[str, Dict[str, float]]:
        out = {}
        for t, v in self.ages.items():
            a = np.array(v) * 1000.0
            out[t] = ({"n": int(a.size), "median_ms": float(np.median(a)),
                       "p90_ms": float(np.percentile(a, 90)), "p99_ms": float(np.percentile(a, 99)),
                       "max_ms": float(a.max())} if a.size else {"n": 0})
            v.clear()
        return out


# ------------------------------------------------------------------ the run
def measure(workdir: str, geometry: str, seconds: float) -> Dict[str, object]:
    from cqtd_ros1.chaos_harness import GEOMETRIES, Trial

    trial = Trial(workdir, GEOMETRIES[geometry], "astar")
    phases = {}   # type: Dict[str, object]
    try:
        trial.start()
        roots = [trial.procs["roslaunch"].pid, trial.procs["roscore"].pid]
        topics = ["/%s/%s" % (r, t) for r in ("go1_a", "go1_b")
                  for t in ("odom/raw", "sensors/odom")]
        ages = Ages(topics)
        time.sleep(2.0)
        for phase in ("standing", "moving"):
            if phase == "moving":
                trial.transport()
            ages.on = True
            me = cpu_ticks(os.getpid())
            t0 = time.monotonic()
            cpu = sample_cpu(roots, seconds)
            mine = 100.0 * ((cpu_ticks(os.getpid()) or 0) - (me or 0)) / TICK_HZ / (
                time.monotonic() - t0)
            ages.on = False
            phases[phase] = {"cpu": cpu, "total": sum(cpu.values()), "measuring_process": mine,
                             "ages": ages.take(), "goal_ended_early": trial.goal_ended()}
    finally:
        shutdown = trial.teardown()
    return {"startup": trial.startup, "phases": phases, "shutdown": shutdown}


def report(meta: Dict[str, object], res: Dict[str, object]) -> str:
    lines = ["# Graph load: CPU and message age in the simulated graph", "",
             "`%s` (%s, %s; the team %s). Machine: %s; before the launch: load average %.1f, "
             "reference loop %.0f ms (`graph_load.reference_ms`: compare runs by it). Each "
             "phase %.0f s. CPU is %% of one core (user + system time from /proc); a node's "
             "worker processes (the planner's) are shown apart, as `<node> (worker)`."
             % (meta["command"], meta["date"], meta["revision"], meta["geometry"],
                meta["machine"], meta["load_before"][0], meta["reference_ms"], meta["seconds"]),
             ""]
    phases = res["phases"]   # type: ignore[assignment]
    names = sorted({n for p in phases.values() for n in p["cpu"]},
                   key=lambda n: -max(p["cpu"].get(n, 0.0) for p in phases.values()))
    lines += ["| process | " + " | ".join(phases) + " |",
              "|---|" + "---|" * len(phases)]
    for n in names:
        lines.append("| %s | %s |" % (n, " | ".join("%.1f" % p["cpu"].get(n, 0.0)
                                                    for p in phases.values())))
    lines.append("| **graph total** | %s |" % " | ".join("**%.0f**" % p["total"]
                                                        for p in phases.values()))
    lines.append("| (this measuring process, not in the total) | %s |" % " | ".join(
        "%.1f" % p["measuring_process"] for p in phases.values()))
    lines += ["", "Message age at a subscriber (receive time - header stamp), ms:", "",
              "| phase | topic | n | median | p90 | p99 | max |", "|---|---|---|---|---|---|---|"]
    for ph, p in phases.items():
        for t, a in p["ages"].items():
            if a.get("n"):
                lines.append("| %s | %s | %d | %.1f | %.1f | %.1f | %.1f |" % (
                    ph, t, a["n"], a["median_ms"], a["p90_ms"], a["p99_ms"], a["max_ms"]))
    ended = [ph for ph, p in phases.items() if p["goal_ended_early"]]
    if ended:
        lines += ["", "The goal ended before the end of: %s (the rest of it stood)."
                  % ", ".join(ended)]
    st = res["startup"]   # type: ignore[assignment]
    lines += ["", "Start-up to the team's first OK: %s s." % (
        "%.1f" % st["ok_after_s"] if st.get("ok_after_s") is not None else "never")]
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None) -> int:
    from cqtd_ros1.chaos_harness import GEOMETRIES, machine, revision

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/graph_load.md", help="Markdown (JSON beside it)")
    ap.add_argument("--workdir", default="out/graph_load", help="logs and the trial bag")
    ap.add_argument("--geometry", default="in_line", choices=sorted(GEOMETRIES))
    ap.add_argument("--seconds", type=float, default=15.0, help="s sampled per phase")
    args = ap.parse_args(argv)
    meta = {"command": " ".join(["python -m cqtd_ros1.graph_load"] + list(
                sys.argv[1:] if argv is None else argv)),
            "date": datetime.datetime.utcnow().strftime("%Y-%m-%d %H:%M UTC"),
            "revision": revision(), "machine": machine(), "seconds": args.seconds,
            "geometry": args.geometry, "load_before": list(os.getloadavg()),
            "reference_ms": reference_ms()}
    res = measure(args.workdir, args.geometry, args.seconds)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        f.write(report(meta, res))
    with open(os.path.splitext(args.out)[0] + ".json", "w") as f:
        json.dump({"meta": meta, **res}, f, indent=1, default=str)
    print(open(args.out).read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
