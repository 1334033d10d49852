"""Soak: N simulated missions through the whole graph, one after another, measured.

    python -m cqtd_ros1.soak --missions 4 [--planner cqtd] [--out results/soak.md]
    make soak                                           (SOAK_MISSIONS=N)

Each mission is a fresh ``sim.launch`` on a generated terrain (seeds from ``FIRST_SEED``, the
scenarios in turn) run by ``cqtd_ros1.mission.run_mission`` in its own process (rospy joins one
master per process), with the planning budget of ``make demo``. This process watches every
process the mission starts (its descendants, from ``/proc``) for their peak resident memory,
and after the mission checks that none of them is left running (any that is, is named and
killed). From the trial bag: the planner's plans (planner, planning time, note), the safety
events while the goal ran, and the control loop's timing (``cqtd_ros1.trial_analysis``: each
robot's tracker output ``cmd_vel/auto``, mux output and CHAMP input, rate and p99 period while
a plan executed). The report is a Markdown table and the JSON beside it.
"""

import argparse
import datetime
import json
import os
import signal
import subprocess
import sys
import time
from typing import Dict, List, Optional, Set

from cqtd_ros1.procfs import alive, descendants, process_name, rss_mb

#: The soak's own seed range (training < 900,000; validation 900,000+; Table I 1,000,000+).
FIRST_SEED = 3000000
SCENARIOS = ("alley", "straddle", "straddle+alley", "open")


# ------------------------------------------------------------------ one mission
def child_main(workdir: str, planner: str, budget: float, timeout: float) -> int:
    from cqtd_ros1.mission import run_mission

    t0 = time.time()
    r = run_mission(os.path.join(workdir, "task.npz"), 0, workdir, timeout_s=timeout,
                    trial_id="trial", launch_args=["planner:=" + planner], verbose=False,
                    time_budget_s=budget)
    out = {k: v for k, v in vars(r).items() if k != "driven_xy"}
    out["wall_s"] = time.time() - t0
    with open(os.path.join(workdir, "mission.json"), "w") as f:
        json.dump(out, f, indent=1, default=str)
    return 0


def run_one(k: int, seed: int, scenario: str, workdir: str, planner: str, budget: float,
            timeout: float) -> dict:
    from cqtd.calibration import default_geometry
    from cqtd.io.task_file import save_tasks
    from cqtd.terrain.generator import generate_tasks

    os.makedirs(workdir, exist_ok=True)
    emap, tasks = generate_tasks(seed, n_tasks=1, scenario=scenario, geometry=default_geometry())
    save_tasks(os.path.join(workdir, "task.npz"), emap, tasks)
    env = dict(os.environ)
    env.pop("ROS_MASTER_URI", None)
    proc = subprocess.Popen([sys.executable, "-m", "cqtd_ros1.soak", "--child", workdir,
                             "--planner", planner, "--budget", str(budget),
                             "--timeout", str(timeout)], env=env,
                            stdout=open(os.path.join(workdir, "soak_child.log"), "w"),
                            stderr=subprocess.STDOUT, start_new_session=True)
    seen: Set[int] = set()
    names: Dict[int, str] = {}
    peak: Dict[str, float] = {}
    deadline = time.time() + timeout + 120.0
    while proc.poll() is None and time.time() < deadline:
        for pid in descendants([proc.pid]):
            seen.add(pid)
            name = names.get(pid) or process_name(pid)
            names[pid] = name
            mb = rss_mb(pid)
            if name and mb is not None:
                peak[name] = max(peak.get(name, 0.0), mb)
        time.sleep(0.5)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    time.sleep(3.0)                     # the graph's own shutdown has returned; give stragglers
    left = [pid for pid in seen if alive(pid)]
    left_names = sorted({names.get(p, str(p)) for p in left})
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    path = os.path.join(workdir, "mission.json")
    mission = json.load(open(path)) if os.path.exists(path) else {
        "success": False, "message": "the mission process ended without a result (rc %s)"
        % proc.returncode}
    row = {"mission": k, "seed": seed, "scenario": scenario, "mission_result": mission,
           "peak_rss_mb": dict(sorted(peak.items())), "left_running": left_names,
           "processes": len(seen)}
    row.update(_from_bag(os.path.join(workdir, "trial.bag")))
    return row


def _from_bag(bag: str) -> dict:
    """Plans, safety events and loop timing from the trial bag."""
    if not os.path.exists(bag):
        return {"bag_error": "no bag"}
    out: dict = {}
    try:
        from cqtd.trial_report import load_trial, summarize

        s = summarize(load_trial(bag))
        out["plans"] = [{k: p[k] for k in ("planner", "planning_time_s", "note")}
                        for p in s["plans"]]
        out["stops_during_goal"] = s["stops_during_goal"]
        out["safety_events"] = [(round(e["at_s"], 2), e["level"], e["reasons"][:1])
                                for e in s["safety_events"]]
        out["max_mount_error"] = s["mount_error"]
    except Exception as err:  # the row says so; the soak goes on
        out["bag_error"] = "report: %s" % err
    try:
        from cqtd_ros1.trial_analysis import loop_timing

        out["loop"] = [{"topic": t.topic, "rate_hz": t.rate_hz, "p99_ms": t.period_p99_ms,
                        "max_ms": t.period_max_ms} for t in loop_timing(bag)]
    except Exception as err:  # the row says so
        out["loop_error"] = str(err)
    return out


# ------------------------------------------------------------------ report
def write_report(path: str, rows: List[dict], meta: dict) -> None:
    ok = sum(1 for r in rows if r["mission_result"].get("success"))
    clean = sum(1 for r in rows if not r["left_running"])
    lines = ["# Soak: %d simulated missions through the whole graph" % len(rows), "",
             "Command: `%s`  " % meta["command"], "Machine: %s; %s; revision %s; %.0f min" % (
                 meta["machine"], meta["date"], meta["revision"], meta["duration_s"] / 60.0), "",
             "**%d of %d missions reached the goal; %d of %d left nothing running.**" % (
                 ok, len(rows), clean, len(rows)), "",
             "| # | seed | scenario | result | duration (s) | true mount error max (m) | STOPs "
             "during the goal | plans: planner, planning time (s) | tracker cmd_vel/auto rate, "
             "p99 period (Hz, ms) | CHAMP cmd_vel p99 (ms) | peak RSS, largest node (MB) | "
             "left running |", "|" + "---|" * 12]
    for r in rows:
        m = r["mission_result"]
        loop = {d["topic"]: d for d in r.get("loop", [])}
        auto = [loop.get("/go1_%s/cmd_vel/auto" % x) for x in "ab"]
        champ = [loop.get("/go1_%s/cmd_vel" % x) for x in "ab"]
        peak = r["peak_rss_mb"]
        big = max(peak.items(), key=lambda kv: kv[1]) if peak else ("-", 0.0)
        lines.append("| %d | %d | %s | %s | %s | %s | %s | %s | %s | %s | %s (%.0f) | %s |" % (
            r["mission"], r["seed"], r["scenario"],
            "reached" if m.get("success") else "FAIL: %s" % str(m.get("message", ""))[:120],
            "%.1f" % m["duration_s"] if isinstance(m.get("duration_s"), float) else "-",
            "%.3f" % m["max_mount_error_true_m"]
            if isinstance(m.get("max_mount_error_true_m"), float) else "-",
            r.get("stops_during_goal", "-"),
            "; ".join("%s %.2f" % (p["planner"], p["planning_time_s"]) for p in r.get("plans", []))
            or "-",
            ", ".join("%.1f / %.1f" % (a["rate_hz"], a["p99_ms"]) if a else "-" for a in auto),
            ", ".join("%.1f" % c["p99_ms"] if c else "-" for c in champ),
            big[0], big[1], ", ".join(r["left_running"]) or "nothing"))
    nodes = sorted({n for r in rows for n in r["peak_rss_mb"]})
    lines += ["", "Peak resident memory per process over all missions (MB):", "",
              "| process | peak RSS (MB) |", "|---|---|"]
    for n in nodes:
        lines.append("| %s | %.0f |" % (n, max(r["peak_rss_mb"].get(n, 0.0) for r in rows)))
    lines += ["", "Each mission: a fresh roscore and `sim.launch` (two mock Go1s, their bridges, "
              "watchdogs, EKFs, trackers and muxes, the planner, the payload monitor, teleop, the "
              "trial logger) on one machine, the goal with a %.0f s planning budget. Loop timing "
              "from the trial bag's receive times while a plan executed. \"Left running\": "
              "processes the mission started that were still alive 3 s after its shutdown "
              "returned (then killed)." % meta["budget"], ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))
    with open(os.path.splitext(path)[0] + ".json", "w") as f:
        json.dump({"meta": meta, "missions": rows}, f, indent=1, default=str)


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--missions", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=FIRST_SEED)
    ap.add_argument("--planner", default="cqtd")
    ap.add_argument("--budget", type=float, default=60.0, help="s, each goal's planning budget")
    ap.add_argument("--timeout", type=float, default=400.0, help="s, each mission at most")
    ap.add_argument("--out", default="results/soak.md")
    ap.add_argument("--workdir", default="out/soak")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child_main(args.child, args.planner, args.budget, args.timeout)
    from cqtd_ros1.chaos_harness import machine, revision

    t0 = time.time()
    rows = []
    for k in range(args.missions):
        scenario = SCENARIOS[k % len(SCENARIOS)]
        seed = args.first_seed + k
        print("[soak] mission %d/%d: seed %d, %s" % (k + 1, args.missions, seed, scenario),
              flush=True)
        row = run_one(k + 1, seed, scenario, os.path.join(args.workdir, "m%02d" % (k + 1)),
                      args.planner, args.budget, args.timeout)
        m = row["mission_result"]
        print("[soak]   %s (%s); left running: %s" % (
            "reached" if m.get("success") else "FAILED", m.get("message"),
            ", ".join(row["left_running"]) or "nothing"), flush=True)
        rows.append(row)
    meta = {"command": "python -m cqtd_ros1.soak " + " ".join(argv if argv is not None
                                                               else sys.argv[1:]),
            "machine": machine(), "revision": revision(),
            "date": datetime.datetime.utcnow().strftime("%Y-%m-%d %H:%M UTC"),
            "duration_s": time.time() - t0, "budget": args.budget}
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    write_report(args.out, rows, meta)
    print("[soak] %s" % args.out)
    return 0 if all(r["mission_result"].get("success") and not r["left_running"]
                    for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
