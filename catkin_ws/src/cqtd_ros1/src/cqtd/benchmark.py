"""The planner benchmark (SPEC section 6): the same generated tasks for every planner, one
budget, planners interleaved task by task, every plan judged by the independent checker and,
when valid, executed closed-loop on the simulated team (``cqtd.execution``).

A task counts as *feasible* when some planner in the run, or a feasibility re-run of
``astar`` with a much larger budget, produced a plan the checker accepts. A task that the
re-run searched exhaustively without a path is *infeasible on the lattice* (no path exists at
the lattice's resolution -- not a proof for the continuous problem); one whose re-run ran out
of time stays *unknown*. Success rates are reported over all tasks and over feasible ones;
path length and planning time ratios against ``astar`` over the tasks both solved.

With ``workers`` > 1 the maps are shared out to a pool of processes; each builds its own
planners (from names or factories), runs its maps' tasks with the planners interleaved, and
the rows are put back in (map seed, task, planner) order, so the output is the same as with
one worker apart from the measured times.

With ``families`` (``cqtd benchmark --families``) the maps are those of the families test split
(``cqtd.terrain.families``: family i's seeds from ``FAMILIES_FIRST_SEED + i *
FAMILY_SEED_BLOCK``), ``n_maps`` per family, each task labelled with its family, and the
tables give the success per family.
"""

import csv
import importlib.util
import json
import math
import os
import platform
import statistics
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

from cqtd.calibration import TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.io.task_file import Task
from cqtd.planning.base import Planner, plan_source
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.terrain.generator import TerrainConfig, TerrainGenerationError, generate_tasks

if TYPE_CHECKING:  # the execution stack (estimation, filterpy) loads only when it runs
    from cqtd.execution import ExecutionConfig

#: Terrain seeds from here up are the held-out test split: benchmarks draw from them, dataset
#: generation refuses them.
TEST_FIRST_SEED = 1_000_000

#: A planner as run_benchmark takes it: a registry name, a factory(geometry) -> Planner (a
#: planner class will do; ``registry.ConfiguredPlanner`` for a named planner with settings),
#: or a built planner (one worker only).
PlannerSpec = Union[str, Callable[[TeamGeometry], Planner], Planner]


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
    executed: Optional[bool] = None   # the valid plan's closed-loop run succeeded (None: not run)
    execution_message: str = ""       # why the run failed ("" on success or when not run)
    info: str = "{}"         # the PlanResult's info, compact JSON


@dataclass
class BenchmarkResult:
    rows: List[Row] = field(default_factory=list)
    machine: str = ""
    workers: int = 1
    executed: bool = False   # the valid plans were run closed-loop
    execute_planners: Optional[List[str]] = None  # ... of these planners only (None: all)
    settings: Dict[str, Dict[str, Any]] = field(default_factory=dict)  # planner -> settings
    families: Optional[List[str]] = None   # the terrain families run (None: the plain maps)
    skipped_maps: List[int] = field(default_factory=list)  # family maps without enough tasks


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


def execution_seed(map_seed: int, task_index: int) -> int:
    """The closed-loop run's seed for a task (the same for every planner: common noise)."""
    return int(map_seed) * 1009 + int(task_index)


def _build(spec: PlannerSpec, geom: TeamGeometry) -> Planner:
    if isinstance(spec, str):
        from cqtd.planning.registry import make_planner   # lazy: planners may import us

        return make_planner(spec, geom)
    if isinstance(spec, type) or not isinstance(spec, Planner):
        return spec(geom)  # type: ignore[operator,call-arg]
    return spec


@dataclass
class _Setup:
    """What a worker needs to run maps (picklable)."""

    planners: Sequence[PlannerSpec]
    reference: Optional[PlannerSpec]
    geom: TeamGeometry
    tasks_per_map: int
    time_budget_s: float
    feasibility_budget_s: float
    config: Optional[TerrainConfig]
    execute: bool
    execution: Optional["ExecutionConfig"]
    execute_planners: Optional[Sequence[str]] = None
    families: bool = False   # the seeds are the families split's (the family from the seed)


class _Runner:
    """Built planners plus the setup: runs one map's tasks."""

    def __init__(self, setup: _Setup):
        self.setup = setup
        self.planners = [_build(p, setup.geom) for p in setup.planners]
        self.reference = (None if setup.reference is None
                          else _build(setup.reference, setup.geom))

    def run_map(self, seed: int, progress=None) -> List[Row]:
        """The rows of one map's tasks; none for a family map whose tasks could not be
        generated (the generator's start/goal filter found too few)."""
        s = self.setup
        if s.families:
            from cqtd.terrain.families import family_of_test_seed, generate_family_tasks

            try:
                emap, tasks, _ = generate_family_tasks(family_of_test_seed(seed), seed,
                                                       s.tasks_per_map, s.config, s.geom)
            except TerrainGenerationError:
                return []
        else:
            emap, tasks = generate_tasks(seed, s.config, s.tasks_per_map, geometry=s.geom)
        out: List[Row] = []
        for task in tasks:
            rows = [_run_one(p, emap, s.geom, task, s.time_budget_s, seed,
                             s.execution if s.execute and (s.execute_planners is None
                                                           or p.name in s.execute_planners)
                             else None) for p in self.planners]
            if any(r.success for r in rows):
                verdict = "yes"
            elif self.reference is None:
                verdict = "unknown"
            else:
                verdict = _feasibility(self.reference, emap, s.geom, task,
                                       s.feasibility_budget_s)
            for r in rows:
                r.feasible = verdict
            out.extend(rows)
            if progress is not None:
                progress.update(1)
        return out


#: The pool worker's runner (one per worker process, built by ``_init_worker``).
_WORKER: Dict[str, _Runner] = {}


def _init_worker(setup: _Setup) -> None:
    if importlib.util.find_spec("torch") is not None:
        import torch

        torch.set_num_threads(1)
    _WORKER["runner"] = _Runner(setup)


def _map_job(seed: int) -> Tuple[int, List[Row]]:
    return seed, _WORKER["runner"].run_map(seed)


def run_benchmark(planners: Sequence[PlannerSpec], geom: TeamGeometry, first_seed: int,
                  n_maps: int, tasks_per_map: int, time_budget_s: float,
                  feasibility_budget_s: float, reference: Optional[PlannerSpec] = None,
                  config: Optional[TerrainConfig] = None, progress=None, execute: bool = True,
                  execution: Optional["ExecutionConfig"] = None, workers: int = 1,
                  execute_planners: Optional[Sequence[str]] = None,
                  seed_step: int = 1, families: Optional[Sequence[str]] = None
                  ) -> BenchmarkResult:
    """Generate ``n_maps`` x ``tasks_per_map`` tasks on the map seeds ``first_seed``,
    ``first_seed + seed_step``, ... and run every planner on each, interleaved. ``reference``
    (an ``astar``) settles the feasibility of tasks no planner solved, with
    ``feasibility_budget_s``. ``execute``: run every valid plan
    closed-loop (``execution`` settings; the seed from ``execution_seed``), or only those of
    the planners named in ``execute_planners`` when given. ``workers`` > 1:
    a pool of processes, one map at a time each; planners must then be names or picklable
    factories. ``progress`` (a tqdm-like ``update(n)``) counts tasks. ``families``: run
    ``n_maps`` maps of each of these terrain families from the families test split instead
    (``first_seed`` and ``seed_step`` unused).

    Raises:
        UnknownPlannerError: a planner name the registry does not know.
        ValueError: ``workers`` < 1, ``seed_step`` < 1, or built planners with ``workers`` > 1.
    """
    if workers < 1:
        raise ValueError("workers must be >= 1, got %d" % workers)
    if seed_step < 1:
        raise ValueError("seed_step must be >= 1, got %d" % seed_step)
    from cqtd.planning.registry import ConfiguredPlanner, check_settings

    specs = list(planners) + ([reference] if reference is not None else [])
    for spec in specs:  # unknown names and bad settings fail here, before any worker starts
        if isinstance(spec, str):
            check_settings(spec)
        elif isinstance(spec, ConfiguredPlanner):
            check_settings(spec.name, spec.settings)
    if execute and execution is None:
        from cqtd.execution import ExecutionConfig

        execution = ExecutionConfig()
    setup = _Setup(list(planners), reference, geom, tasks_per_map, time_budget_s,
                   feasibility_budget_s, config, execute, execution,
                   None if execute_planners is None else list(execute_planners),
                   families=bool(families))
    if families:
        from cqtd.terrain.families import family_test_seeds

        seeds = [s for f in families for s in family_test_seeds(f, n_maps)]
    else:
        seeds = [first_seed + i * seed_step for i in range(n_maps)]
    result = BenchmarkResult(machine=machine_description(),
                             workers=min(workers, max(len(seeds), 1)),
                             executed=execute,
                             execute_planners=setup.execute_planners if execute else None,
                             settings={p.name: dict(p.settings) for p in planners
                                       if isinstance(p, ConfiguredPlanner) and p.settings},
                             families=list(families) if families else None)
    if result.workers <= 1:
        runner = _Runner(setup)
        for seed in seeds:
            rows = runner.run_map(seed, progress)
            result.rows.extend(rows)
            if not rows:
                result.skipped_maps.append(seed)
        return result
    for spec in specs:
        if not isinstance(spec, (str, type)) and isinstance(spec, Planner):
            raise ValueError("workers > 1 needs planner names or factories, not the built "
                             "planner %r" % getattr(spec, "name", spec))
    import multiprocessing

    by_seed: Dict[int, List[Row]] = {}
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(processes=result.workers, initializer=_init_worker,
                  initargs=(setup,)) as pool:
        for seed, rows in pool.imap_unordered(_map_job, seeds, chunksize=1):
            by_seed[seed] = rows
            if progress is not None:
                progress.update(len(rows) // max(len(setup.planners), 1))
    for seed in seeds:
        result.rows.extend(by_seed[seed])
        if not by_seed[seed]:
            result.skipped_maps.append(seed)
    return result


def _run_one(planner: Planner, emap: ElevationMap, geom: TeamGeometry, task: Task,
             budget: float, seed: int, execution: Optional["ExecutionConfig"]) -> Row:
    # A fresh map object per task: planners that precompute per map (astar's C-space) pay
    # for it in every task's planning time, as when a task arrives with a new map.
    emap = ElevationMap(emap.elevation, emap.resolution, emap.origin)
    res = planner.plan(emap, task, budget)
    check = check_plan(emap, geom, task, res.plan) if res.plan is not None else None
    ok = bool(res.success and check is not None and check.valid)
    msg = res.message or ("" if check is None or check.valid else "; ".join(check.reasons))
    executed, exec_msg = None, ""
    if ok and execution is not None:
        from cqtd.execution import execute_plan

        run = execute_plan(emap, geom, task, res.plan, execution_seed(seed, task.index),
                           execution, replanner=planner, time_budget=budget)
        executed, exec_msg = run.success, run.message
    return Row(map_seed=seed, task=task.index, scenario=task.scenario, planner=planner.name,
               success=ok, planner_claimed=res.success, planning_time_s=res.planning_time_s,
               path_length_m=check.path_length_m if check else float("nan"),
               duration_s=check.duration_s if check else float("nan"), message=msg,
               executed=executed, execution_message=exec_msg,
               info=json.dumps(res.info, sort_keys=True, separators=(",", ":"), default=str))


def _feasibility(reference: Planner, emap, geom, task, budget: float) -> str:
    res = reference.plan(ElevationMap(emap.elevation, emap.resolution, emap.origin), task,
                         budget)
    if res.success and res.plan is not None and check_plan(emap, geom, task, res.plan).valid:
        return "yes"
    if res.info.get("exhausted"):
        return "no (lattice exhausted)"
    return "unknown"


def _info(row: Row) -> Dict[str, Any]:
    """The row's planner ``info`` ({} when it is not a JSON object)."""
    try:
        info = json.loads(row.info)
    except ValueError:
        return {}
    return info if isinstance(info, dict) else {}


def _fallback(row: Row) -> bool:
    return bool(_info(row).get("fallback"))


def _ratios(rows: List[Row], astar: Dict[Tuple[int, int], Row]) -> Dict[str, float]:
    """Path and time ratios of ``rows`` (one planner) against astar on the tasks both solved."""
    both = [(r, astar[(r.map_seed, r.task)]) for r in rows
            if r.success and (r.map_seed, r.task) in astar]
    both = [(r, a) for r, a in both if a.success and a.path_length_m > 0]
    nan = float("nan")
    if not both:
        return {"both_solved_with_astar": 0, "path_ratio_vs_astar": nan,
                "path_ratio_of_means_vs_astar": nan, "time_ratio_vs_astar": nan}
    a_times = statistics.median(a.planning_time_s for _, a in both)
    return {
        "both_solved_with_astar": len(both),
        "path_ratio_vs_astar": statistics.mean(r.path_length_m / a.path_length_m
                                               for r, a in both),
        "path_ratio_of_means_vs_astar": (statistics.mean(r.path_length_m for r, _ in both)
                                         / statistics.mean(a.path_length_m for _, a in both)),
        "time_ratio_vs_astar": (statistics.median(r.planning_time_s for r, _ in both) / a_times
                                if a_times > 0 else nan),
    }


def summarise(result: BenchmarkResult, time_budget_s: float) -> Dict[str, Dict[str, float]]:
    """Per planner: tasks, feasible, successes, success rates, planning time median/mean
    and path length mean over successes, execution success rates (over solved and over all
    tasks; NaN when the run did not execute plans), fallbacks used, and -- when ``astar`` is
    in the run -- path and time ratios against it on the tasks both solved (NaN otherwise)."""
    out: Dict[str, Dict[str, float]] = {}
    astar = {(r.map_seed, r.task): r for r in result.rows if r.planner == "astar"}
    for name in sorted({r.planner for r in result.rows}):
        rows = [r for r in result.rows if r.planner == name]
        ok = [r for r in rows if r.success]
        feasible = [r for r in rows if r.feasible == "yes"]
        times = [r.planning_time_s for r in ok]
        executed = len([r for r in ok if r.executed])
        run_here = result.executed and (result.execute_planners is None
                                        or name in result.execute_planners)
        nan = float("nan")
        s: Dict[str, Any] = {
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
            "executed": executed,
            "execution_success_rate": executed / len(ok) if run_here and ok else nan,
            "execution_success_rate_all": executed / len(rows) if run_here and rows else nan,
            "fallback_count": len([r for r in ok if _fallback(r)]),
            "budget_s": time_budget_s,
        }
        s.update(_ratios(rows, astar) if astar else _ratios([], {}))
        out[name] = s
    return out


def _source(row: Row) -> str:
    """What produced a valid plan (``plan_source`` of its ``info``)."""
    return plan_source(_info(row))


def by_source(result: BenchmarkResult) -> Dict[str, Dict[str, Dict[str, float]]]:
    """Per planner that names its plans' source (``_source``), per source: valid plans, their
    median planning time, and how many were executed closed-loop and succeeded."""
    out: Dict[str, Dict[str, Dict[str, float]]] = {}
    for r in result.rows:
        label = _source(r) if r.success else ""
        if not label:
            continue
        cell = out.setdefault(r.planner, {}).setdefault(
            label, {"plans": 0, "times": [], "executed": 0, "execution_success": 0})
        cell["plans"] += 1
        cell["times"].append(r.planning_time_s)
        if r.executed is not None:
            cell["executed"] += 1
            cell["execution_success"] += int(r.executed)
    for per in out.values():
        for cell in per.values():
            cell["time_median_s"] = statistics.median(cell.pop("times"))
    return {name: dict(sorted(per.items())) for name, per in sorted(out.items())}


def read_results(out_dir: str) -> Tuple[BenchmarkResult, float, str]:
    """A written run back from ``per_task.csv`` and ``summary.json``: the result, its time
    budget (s) and its command, to summarise and write again (``cqtd benchmark --report``).

    Raises:
        FileNotFoundError / ValueError: a file is missing or not a benchmark's.
    """
    with open(os.path.join(out_dir, "summary.json")) as f:
        meta = json.load(f)
    budgets = {s.get("budget_s") for s in meta.get("planners", {}).values()}
    if len(budgets) != 1 or None in budgets:
        raise ValueError("%s/summary.json: no single time budget" % out_dir)
    result = BenchmarkResult(machine=meta.get("machine", ""), workers=meta.get("workers", 1),
                             executed=bool(meta.get("executed")),
                             execute_planners=meta.get("execute_planners"),
                             settings=meta.get("settings") or {},
                             families=meta.get("families"),
                             skipped_maps=list(meta.get("skipped_maps") or []))
    with open(os.path.join(out_dir, "per_task.csv"), newline="") as f:
        for c in csv.DictReader(f):
            result.rows.append(Row(
                map_seed=int(c["map_seed"]), task=int(c["task"]), scenario=c["scenario"],
                planner=c["planner"], success=c["success"] == "1",
                planner_claimed=c["planner_claimed"] == "1",
                planning_time_s=float(c["planning_time_s"]),
                path_length_m=float(c["path_length_m"]), duration_s=float(c["duration_s"]),
                message=c["message"], feasible=c["feasible"],
                executed=None if c["executed"] == "" else c["executed"] == "1",
                execution_message=c["execution_message"], info=c["info"]))
    return result, float(budgets.pop()), meta.get("command", "")


def _num(v: float, fmt: str) -> str:
    return fmt % v if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def write_results(out_dir: str, result: BenchmarkResult, summary: Dict[str, Dict[str, float]],
                  command: str) -> None:
    """``per_task.csv``, ``summary.json``, ``table.md``, ``planning_time.png`` and
    ``success_by_scenario.png``."""
    os.makedirs(out_dir, exist_ok=True)
    sources = by_source(result)
    with open(os.path.join(out_dir, "per_task.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["map_seed", "task", "scenario", "planner", "success", "planner_claimed",
                    "planning_time_s", "path_length_m", "duration_s", "feasible", "executed",
                    "message", "execution_message", "info"])
        for r in result.rows:
            w.writerow([r.map_seed, r.task, r.scenario, r.planner, int(r.success),
                        int(r.planner_claimed), "%.4f" % r.planning_time_s,
                        "%.3f" % r.path_length_m, "%.2f" % r.duration_s, r.feasible,
                        "" if r.executed is None else int(r.executed), r.message,
                        r.execution_message, r.info])
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump({"machine": result.machine, "workers": result.workers,
                   "executed": result.executed, "execute_planners": result.execute_planners,
                   "command": command, "settings": result.settings, "planners": summary,
                   "by_source": sources, "families": result.families,
                   "skipped_maps": result.skipped_maps}, f, indent=2)
    workers = ("" if result.workers <= 1 else
               "  \nWorkers: %d processes (planning times measured with that many running)"
               % result.workers)
    lines = ["# Planner benchmark", "", "Command: `%s`  " % command,
             "Machine: %s%s" % (result.machine, workers)]
    for name, values in sorted(result.settings.items()):
        lines[-1] += "  "
        lines.append("Settings of %s: `%s`" % (name, json.dumps(values, sort_keys=True)))
    lines += ["",
              "| planner | success rate | planning time (s) median / mean | path length (m) "
              "| path ratio vs astar | time ratio vs astar | execution success |",
              "|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append("| %s | %s (%d / %d) | %s / %s | %s | %s | %s | %s |" % (
            name, _num(100 * s["success_rate"], "%.1f%%"), s["solved"], s["tasks"],
            _num(s["time_median_s"], "%.3f"), _num(s["time_mean_s"], "%.3f"),
            _num(s["path_length_mean_m"], "%.2f"), _num(s["path_ratio_vs_astar"], "%.3f"),
            _num(s["time_ratio_vs_astar"], "%.2f"),
            _num(100 * s["execution_success_rate"], "%.1f%%")))
    lines += ["", "Success: the plan is valid by SPEC 5 (the checker). Time and path length: "
              "over successes. Ratios: against astar on the tasks both solved (path: mean of "
              "the per-task ratios; time: median over median). Execution success: the valid "
              "plans run closed-loop on the simulated team (SPEC 6), over the solved tasks.",
              "", "Detail:", "",
              "| planner | tasks | feasible | success (feasible) | time p90 (s) "
              "| path ratio of means | both solved with astar | execution success (all tasks) "
              "| fallbacks |", "|---|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append("| %s | %d | %d | %s | %s | %s | %d | %s | %d |" % (
            name, s["tasks"], s["feasible"], _num(100 * s["success_rate_feasible"], "%.1f%%"),
            _num(s["time_p90_s"], "%.3f"), _num(s["path_ratio_of_means_vs_astar"], "%.3f"),
            s["both_solved_with_astar"], _num(100 * s["execution_success_rate_all"], "%.1f%%"),
            s["fallback_count"]))
    if result.families:
        lines += _family_table(result, summary)
    else:
        scen = sorted({r.scenario for r in result.rows})
        lines += ["", "Success by scenario (solved / tasks):", "",
                  "| planner | " + " | ".join(scen) + " |", "|---|" + "---|" * len(scen)]
        for name in summary:
            cells = []
            for sc in scen:
                rs = [r for r in result.rows if r.planner == name and r.scenario == sc]
                cells.append("%d / %d" % (sum(r.success for r in rs), len(rs)))
            lines.append("| %s | %s |" % (name, " | ".join(cells)))
    if sources:
        lines += ["", "Valid plans by what produced them (the planner's `info.source`):", "",
                  "| planner | source | plans | planning time median (s) "
                  "| execution success |", "|---|---|---|---|---|"]
        for name, per in sources.items():
            for label, c in per.items():
                lines.append("| %s | %s | %d | %.3f | %s |" % (
                    name, label, c["plans"], c["time_median_s"],
                    "%d / %d" % (c["execution_success"], c["executed"]) if c["executed"]
                    else "-"))
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    _plot_times(os.path.join(out_dir, "planning_time.png"), result)
    _plot_scenarios(os.path.join(out_dir, "success_by_scenario.png"), result)


def _family_table(result: BenchmarkResult, summary: Dict[str, Dict[str, float]]
                  ) -> List[str]:
    """Per terrain family (a row each): maps, tasks, feasible tasks, and each planner's solved
    tasks (and share)."""
    names = list(summary)
    lines = ["", "Success by terrain family (the families test split; solved / tasks):", "",
             "| family | maps | tasks | feasible | " + " | ".join(names) + " |",
             "|---|---|---|---|" + "---|" * len(names)]
    for fam in result.families or []:
        rows = [r for r in result.rows if r.scenario == fam]
        first = [r for r in rows if r.planner == names[0]] if names else []
        maps = len({r.map_seed for r in first})
        cells = []
        for name in names:
            rs = [r for r in rows if r.planner == name]
            ok = sum(r.success for r in rs)
            cells.append("%d / %d (%s)" % (ok, len(rs), _num(100.0 * ok / len(rs), "%.0f%%")
                                           if rs else "-"))
        lines.append("| %s | %d | %d | %d | %s |" % (
            fam, maps, len(first), sum(r.feasible == "yes" for r in first), " | ".join(cells)))
    if result.skipped_maps:
        lines += ["", "Family maps skipped (too few valid start/goal pairs generated): %s"
                  % ", ".join(str(s) for s in result.skipped_maps)]
    return lines


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_times(path: str, result: BenchmarkResult) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in sorted({r.planner for r in result.rows}):
        t = sorted(r.planning_time_s for r in result.rows if r.planner == name and r.success)
        if t:
            ax.step(t, [(i + 1) / len(t) for i in range(len(t))], where="post", label=name)
    ax.set_xlabel("planning time (s), solved tasks")
    ax.set_ylabel("fraction of solved tasks")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_scenarios(path: str, result: BenchmarkResult) -> None:
    """Grouped bars: per scenario, each planner's success rate."""
    plt = _pyplot()
    names = sorted({r.planner for r in result.rows})
    scen = sorted({r.scenario for r in result.rows})
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(scen) * max(len(names), 1) / 2), 4))
    width = 0.8 / max(len(names), 1)
    for k, name in enumerate(names):
        rates = []
        for sc in scen:
            rs = [r for r in result.rows if r.planner == name and r.scenario == sc]
            rates.append(sum(r.success for r in rs) / len(rs) if rs else 0.0)
        ax.bar([i - 0.4 + (k + 0.5) * width for i in range(len(scen))], rates, width,
               label=name)
    ax.set_xticks(list(range(len(scen))))
    ax.set_xticklabels([sc or "(none)" for sc in scen])
    ax.set_ylim(0.0, 1.05)
    ax.set_ylabel("success rate")
    ax.grid(alpha=0.3, axis="y")
    if names:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
