"""The benchmark (SPEC 6): rows, the summary (ratios against astar, execution success,
fallbacks), the written table / CSV / plots, the process pool and the command line.

Terrains are 8 m maps with 3-5 m tasks so that astar solves them in about a second."""

import csv
import json
import math
import os

import pytest

from cqtd.benchmark import (BenchmarkResult, Row, by_source, execution_seed, read_results,
                            run_benchmark, summarise, write_results)
from cqtd.cli import main
from cqtd.planning.astar import AStarPlanner
from cqtd.planning.base import PlanResult
from cqtd.planning.registry import ConfiguredPlanner, PlannerSettingsError
from cqtd.terrain.generator import TerrainConfig

SMALL = TerrainConfig(size_m=8.0, start_goal_distance_m=(3.0, 5.0), gate_edge_clearance_m=2.0,
                      edge_margin_m=1.0)
SEED = 1_000_000
BUDGET_S = 10.0


class FallbackPlanner:
    """astar under another name, reporting that it fell back to astar (its margin search)."""

    name = "fallbacky"

    def __init__(self, geometry):
        self.inner = AStarPlanner(geometry)

    def plan(self, emap, task, time_budget_s):
        r = self.inner.plan(emap, task, time_budget_s)
        return PlanResult(r.success, r.plan, r.planning_time_s, r.message,
                          dict(r.info, fallback="astar", source="astar", fallback_margin=True,
                               fallback_margin_m=0.1))


class NeverPlanner:
    """Fails every task."""

    name = "never"

    def __init__(self, geometry):
        pass

    def plan(self, emap, task, time_budget_s):
        return PlanResult(False, None, 0.001, "gave up", {"expansions": 0})


@pytest.fixture(scope="module")
def run(geom):
    """1 map x 2 tasks: astar, astar-with-fallback-info and a planner that always fails."""
    return run_benchmark(["astar", FallbackPlanner, NeverPlanner], geom, SEED, 1, 2, BUDGET_S,
                         1.0, reference=None, config=SMALL)


def test_rows_are_interleaved_and_valid_plans_are_executed(run):
    rows = run.rows
    assert [(r.task, r.planner) for r in rows] == [
        (0, "astar"), (0, "fallbacky"), (0, "never"), (1, "astar"), (1, "fallbacky"),
        (1, "never")]
    for r in rows:
        if r.success:
            assert r.executed is not None
            assert r.executed == (r.execution_message == "")
        else:
            assert r.executed is None
    astar = [r for r in rows if r.planner == "astar"]
    assert all(r.success for r in astar)
    assert json.loads(rows[1].info)["fallback"] == "astar"
    assert json.loads(rows[2].info) == {"expansions": 0}
    assert " " not in rows[2].info                                  # compact
    # The same task gets the same execution noise for every planner (same plan, same result).
    for a, f in zip(rows[0::3], rows[1::3]):
        assert a.executed == f.executed and a.path_length_m == f.path_length_m


def test_summary_ratios_execution_and_fallbacks(run):
    s = summarise(run, BUDGET_S)
    a, f, n = s["astar"], s["fallbacky"], s["never"]
    assert a["solved"] == 2 and f["solved"] == 2 and n["solved"] == 0
    # fallbacky plans exactly what astar plans: path ratios 1 on the 2 tasks both solved.
    assert f["both_solved_with_astar"] == 2
    assert f["path_ratio_vs_astar"] == pytest.approx(1.0)
    assert f["path_ratio_of_means_vs_astar"] == pytest.approx(1.0)
    assert f["time_ratio_vs_astar"] > 0
    assert a["path_ratio_vs_astar"] == pytest.approx(1.0)
    assert math.isnan(n["path_ratio_vs_astar"]) and n["both_solved_with_astar"] == 0
    assert f["fallback_count"] == 2 and a["fallback_count"] == 0 and n["fallback_count"] == 0
    executed = sum(bool(r.executed) for r in run.rows if r.planner == "astar")
    assert a["executed"] == executed
    assert a["execution_success_rate"] == pytest.approx(executed / 2)
    assert a["execution_success_rate_all"] == pytest.approx(executed / 2)
    assert math.isnan(n["execution_success_rate"])                 # nothing solved
    assert n["execution_success_rate_all"] == 0.0


def test_without_execution_nothing_runs_and_the_rates_are_nan(geom):
    res = run_benchmark(["astar"], geom, SEED, 1, 1, BUDGET_S, 1.0, config=SMALL,
                        execute=False)
    assert not res.executed and res.rows[0].success and res.rows[0].executed is None
    s = summarise(res, BUDGET_S)["astar"]
    assert math.isnan(s["execution_success_rate"]) and math.isnan(s["execution_success_rate_all"])


def test_execution_of_chosen_planners_only(geom):
    res = run_benchmark(["astar", FallbackPlanner], geom, SEED, 1, 1, BUDGET_S, 1.0,
                        config=SMALL, execute_planners=["fallbacky"])
    by = {r.planner: r for r in res.rows}
    assert by["astar"].success and by["astar"].executed is None
    assert by["fallbacky"].success and by["fallbacky"].executed is not None
    s = summarise(res, BUDGET_S)
    assert math.isnan(s["astar"]["execution_success_rate"])
    assert not math.isnan(s["fallbacky"]["execution_success_rate"])


def test_no_astar_in_the_run_gives_no_ratios(geom):
    res = run_benchmark([NeverPlanner], geom, SEED, 1, 1, BUDGET_S, 1.0, config=SMALL)
    s = summarise(res, BUDGET_S)["never"]
    assert math.isnan(s["path_ratio_vs_astar"]) and math.isnan(s["time_ratio_vs_astar"])


def test_written_results(run, tmp_path):
    out = str(tmp_path / "bench")
    write_results(out, run, summarise(run, BUDGET_S), "cqtd benchmark test")
    with open(os.path.join(out, "table.md")) as f:
        table = f.read()
    head = ("| planner | success rate | planning time (s) median / mean | path length (m) "
            "| path ratio vs astar | time ratio vs astar | execution success |")
    assert head in table
    assert "time p90 (s)" in table and "fallbacks" in table          # the detail is kept
    assert "Success by scenario" in table
    never = [line for line in table.splitlines() if line.startswith("| never | 0.0%")]
    assert never and never[0].count("| - ") >= 3                     # NaN shown as "-"
    with open(os.path.join(out, "per_task.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6
    assert {"executed", "info", "execution_message"} <= set(rows[0])
    assert rows[0]["executed"] in ("0", "1") and rows[2]["executed"] == ""
    assert json.loads(rows[1]["info"])["fallback"] == "astar"
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    assert summary["planners"]["fallbacky"]["fallback_count"] == 2
    for png in ("planning_time.png", "success_by_scenario.png"):
        with open(os.path.join(out, png), "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_the_source_names_the_fallback_margin_and_reads_older_rows():
    def row(task, info):
        return Row(0, task, "s", "cqtd", True, True, 1.0, 10.0, 20.0, info=json.dumps(info))
    rows = [row(0, {"source": "astar", "fallback_margin": True, "fallback_margin_m": 0.05}),
            row(1, {"source": "astar", "fallback_margin": True}),     # before fallback_margin_m
            row(2, {"source": "astar", "fallback_margin": False, "fallback_margin_m": 0.0}),
            row(3, {"source": "repair"})]
    assert sorted(by_source(BenchmarkResult(rows=rows))["cqtd"]) == [
        "astar with 0.05 m margin", "astar with margin", "astar without margin", "repair"]


def test_plans_by_source_and_the_report_from_the_csv(run, tmp_path, capsys):
    sources = by_source(run)
    assert list(sources) == ["fallbacky"]                  # astar and never name no source
    cell = sources["fallbacky"]["astar with 0.10 m margin"]
    solved = [r for r in run.rows if r.planner == "fallbacky" and r.success]
    assert cell["plans"] == len(solved) and cell["executed"] == len(solved)
    assert cell["execution_success"] == sum(bool(r.executed) for r in solved)
    out = str(tmp_path / "bench")
    write_results(out, run, summarise(run, BUDGET_S), "cqtd benchmark test")
    with open(os.path.join(out, "table.md")) as f:
        table = f.read()
    assert "| fallbacky | astar with 0.10 m margin | %d |" % len(solved) in table
    # read back from the CSV: the same rows, and the same tables when written again
    again, budget, command = read_results(out)
    assert budget == BUDGET_S and command == "cqtd benchmark test"
    assert [(r.planner, r.map_seed, r.task, r.success, r.executed, r.info) for r in again.rows] \
        == [(r.planner, r.map_seed, r.task, r.success, r.executed, r.info) for r in run.rows]
    assert main(["benchmark", "--report", out]) == 0
    assert "Valid plans by what produced them" in capsys.readouterr().out
    with open(os.path.join(out, "table.md")) as f:
        reported = f.read()
    # the same table, up to the CSV's rounding of times and lengths; stable from then on
    assert reported.count("\n") == table.count("\n")
    assert reported.split("Valid plans")[1] == table.split("Valid plans")[1]
    assert main(["benchmark", "--report", out]) == 0
    with open(os.path.join(out, "table.md")) as f:
        assert f.read() == reported
    assert main(["benchmark", "--report", str(tmp_path / "nothing")]) == 2
    assert "not a benchmark's results" in capsys.readouterr().err


def test_workers_give_the_same_rows(geom):
    args = (["astar"], geom, SEED, 2, 1, BUDGET_S, 1.0)
    one = run_benchmark(*args, reference="astar", config=SMALL, workers=1)
    two = run_benchmark(*args, reference="astar", config=SMALL, workers=2)
    assert two.workers == 2 and one.workers == 1

    def key(r: Row):
        return (r.map_seed, r.task, r.planner, r.success, round(r.path_length_m, 9),
                r.executed, r.feasible)
    assert [key(r) for r in one.rows] == [key(r) for r in two.rows]
    assert [r.map_seed for r in two.rows] == [SEED, SEED + 1]


def test_workers_need_names_or_factories(geom):
    with pytest.raises(ValueError, match="names or factories"):
        run_benchmark([AStarPlanner(geom)], geom, SEED, 2, 1, BUDGET_S, 1.0, config=SMALL,
                      workers=2)
    with pytest.raises(ValueError, match="workers"):
        run_benchmark(["astar"], geom, SEED, 1, 1, BUDGET_S, 1.0, config=SMALL, workers=0)


def test_seed_step_and_planner_settings(geom, tmp_path):
    """Every tenth map, a planner with settings run by the workers; the settings are written
    with the results and read back."""
    tuned = ConfiguredPlanner("astar", {"heuristic_weight": 2.0})
    res = run_benchmark([tuned], geom, SEED + 9, 2, 1, BUDGET_S, 1.0, config=SMALL,
                        execute=False, workers=2, seed_step=10)
    assert [r.map_seed for r in res.rows] == [SEED + 9, SEED + 19]
    assert [r.planner for r in res.rows] == ["astar", "astar"]
    assert res.settings == {"astar": {"heuristic_weight": 2.0}}
    out = str(tmp_path / "tuned")
    write_results(out, res, summarise(res, BUDGET_S), "cqtd benchmark ...")
    with open(os.path.join(out, "table.md")) as f:
        assert 'Settings of astar: `{"heuristic_weight": 2.0}`' in f.read()
    assert read_results(out)[0].settings == res.settings
    with pytest.raises(PlannerSettingsError, match="heuristic"):
        run_benchmark([ConfiguredPlanner("astar", {"heuristic": 2.0})], geom, SEED, 1, 1,
                      BUDGET_S, 1.0, config=SMALL, workers=2)
    with pytest.raises(ValueError, match="seed_step"):
        run_benchmark(["astar"], geom, SEED, 1, 1, BUDGET_S, 1.0, config=SMALL, seed_step=0)


def test_execution_seed_differs_per_task_and_map():
    seeds = {execution_seed(s, t) for s in (SEED, SEED + 1) for t in range(5)}
    assert len(seeds) == 10


def test_cli_benchmark_flags(tmp_path, capsys):
    out = str(tmp_path / "cli")
    rc = main(["benchmark", "--planners", "astar", "--maps", "1", "--tasks-per-map", "1",
               "--time-budget", "0.001", "--feasibility-budget", "0.001", "--no-execute",
               "--workers", "1", "--out", out])
    assert rc == 0
    assert "execution success" in capsys.readouterr().out
    with open(os.path.join(out, "per_task.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["executed"] == ""


def test_cli_benchmark_planner_settings_and_seed_step(tmp_path, capsys):
    settings = tmp_path / "astar.json"
    settings.write_text('{"heuristic_weight": 2.0}')
    out = str(tmp_path / "cli")
    rc = main(["benchmark", "--planners", "astar", "--planner-settings", "astar=%s" % settings,
               "--first-seed", str(SEED + 9), "--seed-step", "10", "--maps", "2",
               "--tasks-per-map", "1", "--time-budget", "0.001", "--feasibility-budget", "0",
               "--no-execute", "--out", out])
    assert rc == 0
    with open(os.path.join(out, "per_task.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["map_seed"]) for r in rows] == [SEED + 9, SEED + 19]
    assert all(r["feasible"] == "unknown" for r in rows if r["success"] == "0")  # no re-run
    with open(os.path.join(out, "summary.json")) as f:
        assert json.load(f)["settings"] == {"astar": {"heuristic_weight": 2.0}}
    twice = ["--planner-settings", "astar=%s" % settings] * 2
    assert main(["benchmark", "--maps", "1", "--out", out] + twice) == 2
    assert "given twice" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--planners", "nosuch"], "unknown planner"),
    (["--workers", "0"], "--workers"),
    (["--seed-step", "0"], "--seed-step"),
    (["--planner-settings", "astar"], "NAME=FILE"),
    (["--planner-settings", "cqtd=x.json"], "not among --planners"),
    (["--planner-settings", "astar=/nonexistent.json"], "cannot read"),
])
def test_cli_benchmark_errors(tmp_path, capsys, argv, message):
    rc = main(["benchmark", "--maps", "1", "--tasks-per-map", "1", "--out",
               str(tmp_path / "x")] + argv)
    assert rc == 2
    assert message in capsys.readouterr().err
