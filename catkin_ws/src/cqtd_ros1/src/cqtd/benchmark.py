"""The planner benchmark (SPEC section 6): the same generated tasks for every planner, one
budget, planners interleaved task by task, every plan judged by the independent checker.

A task counts as *feasible* when some planner in the run, or a feasibility re-run of
``astar`` with a much larger budget, produced a plan the checker accepts. A task that the
re-run searched exhaustively without a path is *infeasible on the lattice* (no path exists at
the lattice's resolution -- not a proof for the continuous problem); one whose re-run ran out
of time stays *unknown*. Success rates are reported over all tasks and over feasible ones.
"""

import csv
import json
import os
import platform
import statistics
from dataclasses import dataclass, field
from typing import Dict, List, Optional

from cqtd.calibration import TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.io.task_file import Task
from cqtd.planning.base import Planner
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.terrain.generator import TerrainConfig, generate_tasks

#: Terrain seeds from here up are the held-out test split: benchmarks draw from them, dataset
#: generation refuses them.
TEST_FIRST_SEED = 1_000_000


@dataclass
class Row:
    """One planner on one task."""

    map_seed: int
    task: int
    scenario: str
    planner: str
    success: bool            # the checker accepts the plan
    planner_claimed: bool    # the planner said it succeeded
    planning_time_s: float
    path_length_m: float
    duration_s: float
    message: str = ""
    feasible: str = ""       # "yes", "no (lattice exhausted)", "unknown"


@dataclass
class BenchmarkResult:
    rows: List[Row] = field(default_factory=list)
    machine: str = ""


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return "%s, %d cores, Python %s" % (cpu, os.cpu_count() or 0, platform.python_version())


def run_benchmark(planners: List[Planner], geom: TeamGeometry, first_seed: int, n_maps: int,
                  tasks_per_map: int, time_budget_s: float, feasibility_budget_s: float,
                  reference: Optional[Planner] = None, config: Optional[TerrainConfig] = None,
                  progress=None) -> BenchmarkResult:
    """Generate ``n_maps`` x ``tasks_per_map`` tasks from ``first_seed`` and run every planner
    on each, interleaved. ``reference`` (an ``astar``) settles the feasibility of tasks no
    planner solved, with ``feasibility_budget_s``."""
    result = BenchmarkResult(machine=machine_description())
    for seed in range(first_seed, first_seed + n_maps):
        emap, tasks = generate_tasks(seed, config, tasks_per_map, geometry=geom)
        for task in tasks:
            rows = [_run_one(p, emap, geom, task, time_budget_s, seed) for p in planners]
            if any(r.success for r in rows):
                verdict = "yes"
            elif reference is None:
                verdict = "unknown"
            else:
                verdict = _feasibility(reference, emap, geom, task, feasibility_budget_s)
            for r in rows:
                r.feasible = verdict
            result.rows.extend(rows)
            if progress is not None:
                progress.update(1)
    return result


def _run_one(planner: Planner, emap: ElevationMap, geom: TeamGeometry, task: Task,
             budget: float, seed: int) -> Row:
    # A fresh map object per task: planners that precompute per map (astar's C-space) pay
    # for it in every task's planning time, as when a task arrives with a new map.
    emap = ElevationMap(emap.elevation, emap.resolution, emap.origin)
    res = planner.plan(emap, task, budget)
    check = check_plan(emap, geom, task, res.plan) if res.plan is not None else None
    ok = bool(res.success and check is not None and check.valid)
    msg = res.message or ("" if check is None or check.valid else "; ".join(check.reasons))
    return Row(seed, task.index, task.scenario, planner.name, ok, res.success,
               res.planning_time_s, check.path_length_m if check else float("nan"),
               check.duration_s if check else float("nan"), msg)


def _feasibility(reference: Planner, emap, geom, task, budget: float) -> str:
    res = reference.plan(ElevationMap(emap.elevation, emap.resolution, emap.origin), task,
                         budget)
    if res.success and res.plan is not None and check_plan(emap, geom, task, res.plan).valid:
        return "yes"
    if res.info.get("exhausted"):
        return "no (lattice exhausted)"
    return "unknown"


def summarise(result: BenchmarkResult, time_budget_s: float) -> Dict[str, Dict[str, float]]:
    """Per planner: tasks, feasible, successes, success rates, planning time median/mean
    and path length mean over successes."""
    out: Dict[str, Dict[str, float]] = {}
    for name in sorted({r.planner for r in result.rows}):
        rows = [r for r in result.rows if r.planner == name]
        ok = [r for r in rows if r.success]
        feasible = [r for r in rows if r.feasible == "yes"]
        times = [r.planning_time_s for r in ok]
        out[name] = {
            "tasks": len(rows), "feasible": len(feasible), "solved": len(ok),
            "success_rate": len(ok) / len(rows) if rows else float("nan"),
            "success_rate_feasible": (len([r for r in feasible if r.success]) / len(feasible)
                                      if feasible else float("nan")),
            "infeasible_on_lattice": len([r for r in rows if r.feasible.startswith("no")]),
            "unknown": len([r for r in rows if r.feasible == "unknown"]),
            "time_median_s": statistics.median(times) if times else float("nan"),
            "time_mean_s": statistics.mean(times) if times else float("nan"),
            "time_p90_s": (sorted(times)[int(0.9 * (len(times) - 1))] if times
                           else float("nan")),
            "path_length_mean_m": (statistics.mean(r.path_length_m for r in ok) if ok
                                   else float("nan")),
            "budget_s": time_budget_s,
        }
    return out


def write_results(out_dir: str, result: BenchmarkResult, summary: Dict[str, Dict[str, float]],
                  command: str) -> None:
    """``per_task.csv``, ``summary.json``, ``table.md`` and ``planning_time.png``."""
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "per_task.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["map_seed", "task", "scenario", "planner", "success", "planner_claimed",
                    "planning_time_s", "path_length_m", "duration_s", "feasible", "message"])
        for r in result.rows:
            w.writerow([r.map_seed, r.task, r.scenario, r.planner, int(r.success),
                        int(r.planner_claimed), "%.4f" % r.planning_time_s,
                        "%.3f" % r.path_length_m, "%.2f" % r.duration_s, r.feasible, r.message])
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump({"machine": result.machine, "command": command, "planners": summary}, f,
                  indent=2)
    lines = ["# Planner benchmark", "", "Command: `%s`  " % command,
             "Machine: %s" % result.machine, "",
             "| planner | tasks | feasible | success | success (feasible) | time median (s) "
             "| time mean (s) | time p90 (s) | path length mean (m) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append("| %s | %d | %d | %.1f%% | %.1f%% | %.3f | %.3f | %.3f | %.2f |" % (
            name, s["tasks"], s["feasible"], 100 * s["success_rate"],
            100 * s["success_rate_feasible"], s["time_median_s"], s["time_mean_s"],
            s["time_p90_s"], s["path_length_mean_m"]))
    scen = sorted({r.scenario for r in result.rows})
    lines += ["", "Success by scenario (solved / tasks):", "",
              "| planner | " + " | ".join(scen) + " |", "|---|" + "---|" * len(scen)]
    for name in summary:
        cells = []
        for sc in scen:
            rs = [r for r in result.rows if r.planner == name and r.scenario == sc]
            cells.append("%d / %d" % (sum(r.success for r in rs), len(rs)))
        lines.append("| %s | %s |" % (name, " | ".join(cells)))
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    _plot_times(os.path.join(out_dir, "planning_time.png"), result)


def _plot_times(path: str, result: BenchmarkResult) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name in sorted({r.planner for r in result.rows}):
        t = sorted(r.planning_time_s for r in result.rows if r.planner == name and r.success)
        if t:
            ax.step(t, [(i + 1) / len(t) for i in range(len(t))], where="post", label=name)
    ax.set_xlabel("planning time (s), solved tasks")
    ax.set_ylabel("fraction of solved tasks")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
