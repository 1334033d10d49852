"""The benchmark on the families test split: per-family rows and table (cqtd benchmark --families)."""
import json
import os

from cqtd.benchmark import read_results, run_benchmark, summarise, write_results
from cqtd.cli import main
from cqtd.terrain.families import family_of_test_seed, family_test_seeds

FAMS = ["goal_yaw", "alleys"]


class NeverPlanner:
    name = "never"

    def __init__(self, geometry):
        pass

    def plan(self, emap, task, time_budget_s):
        from cqtd.planning.base import PlanResult

        return PlanResult(False, None, 0.001, "gave up", {})


def test_families_run_scores_family_by_family(geom, tmp_path):
    result = run_benchmark(["astar", NeverPlanner], geom, 0, 1, 1, 10.0, 0.0, reference=None,
                           execute=False, families=FAMS)
    seeds = [family_test_seeds(f, 1)[0] for f in FAMS]
    assert [r.map_seed for r in result.rows] == [seeds[0], seeds[0], seeds[1], seeds[1]]
    assert [r.scenario for r in result.rows] == ["goal_yaw"] * 2 + ["alleys"] * 2
    assert all(family_of_test_seed(r.map_seed) == r.scenario for r in result.rows)
    assert result.families == FAMS and not result.skipped_maps
    out = str(tmp_path / "fam")
    write_results(out, result, summarise(result, 10.0), "cqtd benchmark --families ...")
    with open(os.path.join(out, "table.md")) as f:
        table = f.read()
    assert "Success by terrain family" in table and "Success by scenario" not in table
    never = [ln for ln in table.splitlines() if ln.startswith("| alleys |")][0]
    assert "0 / 1 (0%)" in never and never.count("|") == 7
    again, budget, _ = read_results(out)
    assert again.families == FAMS and budget == 10.0
    with open(os.path.join(out, "summary.json")) as f:
        assert json.load(f)["families"] == FAMS


def test_cli_families_flag(tmp_path, capsys):
    out = str(tmp_path / "b")
    assert main(["benchmark", "--planners", "never_there", "--families", "ramps",
                 "--out", out]) == 2
    assert "never_there" in capsys.readouterr().err
    assert main(["benchmark", "--planners", "astar", "--families", "swamp", "--out", out]) == 2
    assert "unknown terrain family swamp" in capsys.readouterr().err
    assert main(["benchmark", "--planners", "astar", "--families", "goal_yaw", "--maps", "1",
                 "--tasks-per-map", "1", "--no-execute", "--feasibility-budget", "0",
                 "--out", out]) == 0
    assert "| goal_yaw | 1 | 1 |" in capsys.readouterr().out


def test_families_with_two_workers_give_the_same_rows(geom):
    one = run_benchmark(["astar"], geom, 0, 1, 1, 10.0, 0.0, execute=False, families=FAMS)
    two = run_benchmark(["astar"], geom, 0, 1, 1, 10.0, 0.0, execute=False, families=FAMS,
                        workers=2)
    key = [(r.map_seed, r.task, r.scenario, r.success, round(r.path_length_m, 6))
           for r in one.rows]
    assert key == [(r.map_seed, r.task, r.scenario, r.success, round(r.path_length_m, 6))
                   for r in two.rows]
    assert two.families == FAMS and two.workers == 2
