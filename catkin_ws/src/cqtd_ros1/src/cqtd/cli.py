"""``cqtd``: the command line (terrain, plan, check, show, benchmark, dataset, train).

Bad input -- a missing or malformed file, NaN starts, a start in collision, an unknown
planner -- is one line on stderr ("cqtd: error: ...") and exit code 2, never a traceback.
``cqtd check`` exits 1 when a plan is invalid.

``train``, ``train-dqn``, ``calibrate`` and ``preflight`` hand everything after their name, as
given, to their own program's parser (``cqtd train --help`` is the trainer's help; a leading
``--`` is dropped). Nothing is written into the repository unless a path there is given: every
subcommand that writes takes its output path as a required argument (``cqtd report`` and
``cqtd calibrate`` write beside their input).
"""

import argparse
import json
import os
import sys
from typing import Any, Dict, List, Optional, Tuple

from cqtd.benchmark import TEST_FIRST_SEED
from cqtd.calibration import DEFAULT_CALIBRATION_DIR, CalibrationError, TeamGeometry


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


#: Subcommands whose arguments belong to another program's parser -> the attribute of the
#: parsed arguments that carries them.
PASS_THROUGH = {"train": "train_args", "train-dqn": "train_args",
                "calibrate": "calibrate_args", "preflight": "preflight_args"}
#: The top-level options that take a value (before the subcommand).
_VALUE_OPTIONS = ("--calibration",)


def _geometry(args) -> TeamGeometry:
    return TeamGeometry.load(args.calibration)


def cmd_terrain(args) -> int:
    from tqdm import tqdm

    from cqtd.terrain.generator import SCENARIOS, TerrainConfig, generate_tasks
    from cqtd.io.task_file import save_tasks

    from cqtd.terrain.families import FAMILIES, generate_family_tasks

    if args.scenario and args.scenario not in SCENARIOS:
        raise CliError("unknown scenario %r (one of %s)" % (args.scenario, ", ".join(SCENARIOS)))
    if args.family and args.family not in FAMILIES:
        raise CliError("unknown terrain family %r (one of %s)" % (args.family,
                                                                  ", ".join(FAMILIES)))
    if args.family and args.scenario:
        raise CliError("--family and --scenario exclude each other (a family sets its scenario)")
    cfg = TerrainConfig(size_m=args.size, resolution=args.resolution)
    geom = _geometry(args)
    seeds = range(args.seed, args.seed + args.maps)
    paths = []
    for seed in tqdm(seeds, desc="terrain", unit="map", disable=args.maps < 2):
        if args.maps == 1 and args.out.endswith(".npz"):
            path = args.out
        else:
            path = os.path.join(args.out, "map_%d.npz" % seed)
        if args.family:
            emap, tasks, _ = generate_family_tasks(args.family, seed, args.tasks, cfg, geom)
        else:
            emap, tasks = generate_tasks(seed, cfg, args.tasks, scenario=args.scenario or None,
                                         geometry=geom)
        save_tasks(path, emap, tasks)
        paths.append(path)
    for p in paths if len(paths) <= 5 else paths[:1] + ["... (%d files)" % len(paths)]:
        print(p)
    return 0


def cmd_plan(args) -> int:
    from tqdm import tqdm

    from cqtd.io.plan_file import write_plan_file
    from cqtd.io.task_file import load_tasks
    from cqtd.planning.registry import make_planner
    from cqtd.team.constraints import describe_start, evaluate_states
    from cqtd.team.kinematics import closed_chain_robots
    import numpy as np

    geom = _geometry(args)
    settings = _read_settings(args.planner, args.planner_settings,
                              "--planner-settings %s" % args.planner_settings) \
        if args.planner_settings else None
    planner = make_planner(args.planner, geom, settings)
    ts = load_tasks(args.tasks)
    if args.time_budget <= 0:
        raise CliError("--time-budget must be positive, got %g" % args.time_budget)
    for task in ts.tasks:
        xy = closed_chain_robots(ts.map, geom, np.array([task.start[:2]]),
                                 np.array([task.start[2]]))
        bad = int(evaluate_states(ts.map, geom, xy, np.array([task.start_headings])).violations[0])
        if bad:
            raise CliError("%s: task %d: the start is %s" % (
                args.tasks, task.index, describe_start(ts.map, geom, xy[0],
                                                       np.array(task.start_headings), bad)))
    results = []
    for task in tqdm(ts.tasks, desc="plan %s" % args.planner, unit="task",
                     disable=len(ts.tasks) < 2):
        results.append(planner.plan(ts.map, task, args.time_budget))
    write_plan_file(args.out, planner.name, ts.map, geom, results, [t.index for t in ts.tasks])
    ok = sum(r.success for r in results)
    print("%s: %d / %d tasks planned by %s -> %s" % (args.tasks, ok, len(results), planner.name,
                                                    args.out))
    return 0


def cmd_check(args) -> int:
    from cqtd.checking.checker import check_plan
    from cqtd.io.plan_file import read_plan_file
    from cqtd.io.task_file import load_tasks

    geom = _geometry(args)
    ts = load_tasks(args.tasks)
    entries = read_plan_file(args.plan)
    n_valid = 0
    for task in ts.tasks:
        e = entries.get(task.index)
        if e is None:
            print("task %3d  INVALID  no entry in the plan file" % task.index)
            continue
        if not e.success:
            print("task %3d  FAILED   planner: %s" % (task.index, e.message or "no plan"))
            continue
        c = check_plan(ts.map, geom, task, e.plan)
        n_valid += c.valid
        if c.valid:
            print("task %3d  valid    planning %.3f s  path %.2f m  duration %.1f s  "
                  "max mount-distance error %.3f m"
                  % (task.index, e.planning_time_s, c.path_length_m, c.duration_s,
                     c.max_distance_error_m))
        else:
            print("task %3d  INVALID  %s" % (task.index, "; ".join(c.reasons)))
    print("summary: %d / %d plans valid" % (n_valid, len(ts.tasks)))
    return 0 if n_valid == len(ts.tasks) else 1


def cmd_show(args) -> int:
    from cqtd.io.plan_file import read_plan_file
    from cqtd.io.task_file import load_tasks
    from cqtd.viz.show import draw_plan

    geom = _geometry(args)
    ts = load_tasks(args.tasks)
    entries = read_plan_file(args.plan) if args.plan else {}
    if not 0 <= args.task < len(ts.tasks):
        raise CliError("--task %d: the file has tasks 0..%d" % (args.task, len(ts.tasks) - 1))
    task = ts.tasks[args.task]
    entry = entries.get(task.index)
    title = "task %d (%s)" % (task.index, task.scenario or "task")
    draw_plan(args.out, ts.map, geom, task, entry.plan if entry else None, title)
    print(args.out)
    return 0


def _names(text: str) -> List[str]:
    """The names of a comma-separated list, stripped, empty ones dropped."""
    return [n.strip() for n in text.split(",") if n.strip()]


def _read_settings(name: str, path: str, flag: str) -> Dict[str, Any]:
    """The JSON object of planner settings in ``path``, checked against ``name``'s config (no
    model loaded); a problem is a ``CliError`` starting with ``flag``."""
    from cqtd.planning.registry import check_settings

    try:
        with open(path) as f:
            values = json.load(f)
    except (OSError, ValueError) as err:
        raise CliError("%s: cannot read %s (%s)" % (flag, path, err)) from None
    try:
        check_settings(name, values)
    except ValueError as err:
        raise CliError("%s: %s" % (flag, err)) from None
    return values


def _planner_settings(items: List[str], names: List[str]) -> Dict[str, Dict[str, Any]]:
    """``--planner-settings NAME=FILE.json`` items -> {name: settings}."""
    out = {}  # type: Dict[str, Dict[str, Any]]
    for item in items:
        name, sep, path = item.partition("=")
        name = name.strip()
        if not sep or not name or not path:
            raise CliError("--planner-settings %r: expected NAME=FILE.json" % item)
        if name not in names:
            raise CliError("--planner-settings %s: %s is not among --planners (%s)"
                           % (item, name, ", ".join(names)))
        if name in out:
            raise CliError("--planner-settings: %s given twice" % name)
        out[name] = _read_settings(name, path, "--planner-settings %s" % item)
    return out


def cmd_benchmark(args) -> int:
    from tqdm import tqdm

    from cqtd.benchmark import read_results, run_benchmark, summarise, write_results
    from cqtd.execution import ExecutionConfig
    from cqtd.planning.registry import ConfiguredPlanner

    if args.report:
        try:
            result, budget, command = read_results(args.report)
        except (OSError, ValueError, KeyError) as err:
            raise CliError("--report %s: not a benchmark's results (%s)" % (args.report, err)) \
                from None
        write_results(args.report, result, summarise(result, budget), command)
        with open(os.path.join(args.report, "table.md")) as f:
            print(f.read())
        return 0
    if not args.out:
        raise CliError("benchmark: --out DIR is required (the results folder; nothing is "
                       "written into the repository unless DIR is there)")
    geom = _geometry(args)
    if args.workers < 1:
        raise CliError("--workers must be at least 1, got %d" % args.workers)
    names = _names(args.planners)
    if not names:
        raise CliError("--planners: no planner named")
    if args.seed_step < 1:
        raise CliError("--seed-step must be at least 1, got %d" % args.seed_step)
    settings = _planner_settings(args.planner_settings, names)
    planners = [ConfiguredPlanner(n, settings[n]) if n in settings else n for n in names]
    execution = None if args.no_execute else ExecutionConfig(calibration_dir=args.calibration)
    families = _families(args.families)
    n_maps = args.maps * (len(families) if families else 1)
    with tqdm(total=n_maps * args.tasks_per_map, desc="benchmark", unit="task") as bar:
        result = run_benchmark(planners, geom, args.first_seed, args.maps, args.tasks_per_map,
                               args.time_budget, args.feasibility_budget,
                               "astar" if args.feasibility_budget > 0 else None,
                               progress=bar, execute=not args.no_execute, execution=execution,
                               workers=args.workers,
                               execute_planners=_names(args.execute_planners) or None,
                               seed_step=args.seed_step, families=families)
    summary = summarise(result, args.time_budget)
    command = "cqtd " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("cqtd") else \
        "cqtd benchmark ..."
    write_results(args.out, result, summary, command)
    with open(os.path.join(args.out, "table.md")) as f:
        print(f.read())
    return 0


def _families(text: str) -> Optional[List[str]]:
    """``--families``: "all" or comma-separated names -> the families (None: not given)."""
    from cqtd.terrain.families import FAMILIES

    if not text:
        return None
    names = list(FAMILIES) if text.strip() == "all" else _names(text)
    bad = [n for n in names if n not in FAMILIES]
    if bad or not names:
        raise CliError("--families: unknown terrain family %s (one of %s, or all)"
                       % (", ".join(bad) or "(none)", ", ".join(FAMILIES)))
    return names


def cmd_dataset(args) -> int:
    from pydantic import ValidationError

    from cqtd.learning.dataset import (DatasetConfig, DatasetError, build_dataset,
                                       describe_throughput)

    try:
        cfg = DatasetConfig(first_seed=args.first_seed, n_maps=args.maps,
                            tasks_per_map=args.tasks_per_map, horizon=args.horizon,
                            time_budget_s=args.time_budget, maps_per_shard=args.maps_per_shard,
                            expert_margin_m=args.expert_margin,
                            engine=args.engine, format=args.format,
                            families=_families(args.families) or [],
                            calibration_dir=(None if os.path.abspath(args.calibration)
                                             == os.path.abspath(DEFAULT_CALIBRATION_DIR)
                                             else os.path.abspath(args.calibration)))
    except ValidationError as err:
        first = err.errors()[0]
        raise CliError("dataset: %s: %s" % (".".join(str(p) for p in first["loc"]) or "config",
                                            first["msg"])) from None
    try:
        manifest = build_dataset(args.out, cfg, workers=args.workers, progress=True,
                                 ray_address=args.ray_address or None)
    except DatasetError as err:
        raise CliError(str(err)) from None
    print(describe_throughput(manifest))
    print(os.path.join(args.out, "manifest.json"))
    return 0


def cmd_train(args) -> int:
    from cqtd.learning.train import main as train_main

    return int(train_main(args.train_args) or 0)


def cmd_train_dqn(args) -> int:
    from cqtd.learning.dqn_train import main as dqn_main

    return int(dqn_main(args.train_args) or 0)


def cmd_report(args) -> int:
    from cqtd.trial_report import main as report_main

    return report_main([args.trial] + (["--out", args.out] if args.out else []))


def cmd_calibrate(args) -> int:
    from cqtd.calibration_fit import main as calibrate_main

    return calibrate_main(args.calibrate_args, calibration_dir=args.calibration)


def cmd_preflight(args) -> int:
    """The ROS side's preflight (cqtd_ros1.preflight), in its own interpreter: the core stays
    ROS-free."""
    import subprocess

    return subprocess.call([sys.executable, "-m", "cqtd_ros1.preflight"]
                           + list(args.preflight_args))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cqtd", description=__doc__.split("\n")[0])
    p.add_argument("--calibration", default=DEFAULT_CALIBRATION_DIR,
                   help="folder with team.yaml and the robots' calibration files "
                        "(default: the repository's calibration/)")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("terrain", help="generate terrains and tasks (SPEC 3 task files)")
    t.add_argument("--out", required=True, help="a .npz file (one map) or a folder")
    t.add_argument("--seed", type=int, default=0, help="first map's seed")
    t.add_argument("--maps", type=int, default=1, help="maps to write (seeds seed, seed+1, ...)")
    t.add_argument("--tasks", type=int, default=10, help="tasks per map")
    t.add_argument("--size", type=float, default=16.0, help="map side, m")
    t.add_argument("--resolution", type=float, default=0.1, help="m per cell")
    t.add_argument("--scenario", default="", help="force a scenario: straddle, alley, "
                                                   "straddle+alley, open")
    t.add_argument("--family", default="",
                   help="a terrain family (cqtd.terrain.families.FAMILIES: alleys, "
                        "blocks_along, blocks_across, tall_blocks, rough, ramps, unknown, "
                        "resolution, far_origin, goal_yaw, long_goal, combined); it draws its "
                        "own sizes and resolution over --size/--resolution")
    t.set_defaults(func=cmd_terrain)

    pl = sub.add_parser("plan", help="plan every task of a task file")
    pl.add_argument("--tasks", required=True, help="SPEC 3 task file")
    pl.add_argument("--planner", default="astar")
    pl.add_argument("--planner-settings", default="", metavar="FILE",
                    help="a JSON object of the planner's config fields")
    pl.add_argument("--time-budget", type=float, default=10.0, help="s per task")
    pl.add_argument("--out", required=True, help="SPEC 4 plan file to write")
    pl.set_defaults(func=cmd_plan)

    c = sub.add_parser("check", help="check plans against SPEC 5 (exit 1 if any is invalid)")
    c.add_argument("tasks")
    c.add_argument("plan")
    c.set_defaults(func=cmd_check)

    s = sub.add_parser("show", help="draw a task and its plan")
    s.add_argument("tasks")
    s.add_argument("plan", nargs="?", default="")
    s.add_argument("--task", type=int, default=0, help="task index")
    s.add_argument("--out", required=True, help="PNG to write")
    s.set_defaults(func=cmd_show)

    b = sub.add_parser("benchmark", help="SPEC 6 benchmark on generated tasks")
    b.add_argument("--planners", default="astar", help="comma-separated planner names")
    b.add_argument("--first-seed", type=int, default=TEST_FIRST_SEED,
                   help="first map seed (the held-out test split starts at %d)" % TEST_FIRST_SEED)
    b.add_argument("--maps", type=int, default=20)
    b.add_argument("--tasks-per-map", type=int, default=5)
    b.add_argument("--time-budget", type=float, default=10.0, help="s per task and planner")
    b.add_argument("--seed-step", type=int, default=1,
                   help="map seeds first, first + step, ... (10 with a first seed ending in "
                        "9: the validation split's maps)")
    b.add_argument("--planner-settings", action="append", default=[], metavar="NAME=FILE",
                   help="a JSON object of the planner's config fields (e.g. cqtd's model_dir, "
                        "fallback); repeatable, one per planner")
    b.add_argument("--feasibility-budget", type=float, default=120.0,
                   help="s for the astar re-run that settles unsolved tasks' feasibility "
                        "(0: no re-run; unsolved tasks stay unknown)")
    b.add_argument("--out", default="",
                   help="results folder to write (required unless --report; e.g. "
                        "results/table1 for the README's table)")
    b.add_argument("--workers", type=int, default=1,
                   help="processes, one map at a time each (default 1: in this process)")
    b.add_argument("--execute-planners", default="",
                   help="comma-separated planners whose valid plans run closed-loop "
                        "(default: all)")
    b.add_argument("--no-execute", action="store_true",
                   help="skip the closed-loop execution of the valid plans (SPEC 6)")
    b.add_argument("--families", default="", metavar="NAMES",
                   help="'all' or comma-separated terrain families: --maps maps of each from "
                        "the families test split (seeds from 2,000,000; --first-seed and "
                        "--seed-step unused), scored family by family in table.md")
    b.add_argument("--report", metavar="DIR", default="",
                   help="plan nothing: summarise the run in DIR again from its per_task.csv "
                        "and rewrite its table, summary and plots")
    b.set_defaults(func=cmd_benchmark)

    d = sub.add_parser("dataset", help="expert (astar) dataset for the diffusion planner")
    d.add_argument("--out", required=True, help="dataset folder to write (required: shards + "
                                                "manifest.json); rerun to resume")
    d.add_argument("--first-seed", type=int, default=0, help="first map seed (< 1,000,000)")
    d.add_argument("--maps", type=int, default=100)
    d.add_argument("--tasks-per-map", type=int, default=10)
    d.add_argument("--workers", type=int, default=None,
                   help="processes (local) or Ray CPUs (ray); default: all of this machine's, "
                        "or of the Ray cluster given by --ray-address")
    d.add_argument("--horizon", type=int, default=64, help="L, states per trajectory")
    d.add_argument("--time-budget", type=float, default=10.0, help="s per task for astar")
    d.add_argument("--maps-per-shard", type=int, default=10)
    d.add_argument("--expert-margin", type=float, default=0.0,
                   help="m: the expert plans for the team this much wider first (room from "
                        "obstacles; 0 = the true team only)")
    d.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: multiprocessing; ray: Ray tasks on a local Ray instance or, "
                        "with --ray-address, on that cluster")
    d.add_argument("--format", choices=("full", "compact"), default="full",
                   help="full: every array in the shards; compact: map seeds, generator "
                        "parameters and float16 trajectories, the rest regenerated on reading")
    d.add_argument("--families", default="", metavar="NAMES",
                   help="'all' or comma-separated terrain families: map seed s from family "
                        "number s %% (their count); default: the plain generator")
    d.add_argument("--ray-address", default="",
                   help="address of a running Ray cluster (e.g. 10.0.0.5:6379 or auto); empty:"
                        " start a local Ray instance for this run")
    d.set_defaults(func=cmd_dataset)
    tr = sub.add_parser("train", help="train the diffusion planner: --data DIR --out DIR "
                                      "(required; options: cqtd train --help)", add_help=False)
    tr.set_defaults(func=cmd_train)
    tq = sub.add_parser("train-dqn", help="train the dqn baseline: --out DIR (required; the "
                                          "training state goes to DIR/run; options: cqtd "
                                          "train-dqn --help)", add_help=False)
    tq.set_defaults(func=cmd_train_dqn)
    rp = sub.add_parser("report", help="a logged trial (or a folder of them) as an HTML page "
                                       "with plots and a JSON summary (no ROS needed)")
    rp.add_argument("trial", help="<id>.json, a trial bag (or a split), or a folder of trials")
    rp.add_argument("--out", default=None, help="folder for the report (default: beside it)")
    rp.set_defaults(func=cmd_report)
    ca = sub.add_parser("calibrate", help="fit a robot's lag, velocity scale and yaw-rate bias "
                                          "from a calibration run's bag, written beside it "
                                          "(cqtd calibrate --help)", add_help=False)
    ca.set_defaults(func=cmd_calibrate)
    pf = sub.add_parser("preflight", help="is the running graph ready for a field trial? "
                                          "(topics, clocks, calibration, model, TF, map, "
                                          "e-stop; cqtd preflight --help)", add_help=False)
    pf.set_defaults(func=cmd_preflight)
    return p


def split_pass_through(argv: List[str]) -> Tuple[List[str], Optional[List[str]]]:
    """``argv`` up to and including a ``PASS_THROUGH`` subcommand, and everything after it as
    given (a leading ``--`` dropped); ``(argv, None)`` when the subcommand is another one."""
    i = 0
    while i < len(argv) and argv[i].startswith("-") and argv[i] != "--":
        option = argv[i]
        if "=" not in option and len(option) > 2 and any(
                name.startswith(option) for name in _VALUE_OPTIONS):
            i += 1  # its value (argparse takes abbreviations too)
        i += 1
    if i >= len(argv) or argv[i] not in PASS_THROUGH:
        return argv, None
    rest = argv[i + 1:]
    return argv[:i + 1], rest[1:] if rest[:1] == ["--"] else rest


def main(argv: Optional[List[str]] = None) -> int:
    from cqtd.checking.checker import CheckResult  # noqa: F401  (import errors surface early)
    from cqtd.io.plan_file import PlanFileError
    from cqtd.io.task_file import TaskFileError
    from cqtd.planning.registry import UnknownPlannerError
    from cqtd.terrain.elevation_map import MapError
    from cqtd.terrain.generator import TerrainGenerationError

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    head, rest = split_pass_through(argv)
    args = parser.parse_args(head)
    if rest is not None:
        setattr(args, PASS_THROUGH[args.command], rest)
    try:
        return args.func(args)
    except (CliError, CalibrationError, TaskFileError, PlanFileError, MapError,
            UnknownPlannerError, TerrainGenerationError) as err:
        print("cqtd: error: %s" % err, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cqtd: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
