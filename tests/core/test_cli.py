"""cqtd.cli: the command line end to end on temporary files; bad input is exit 2 and one line."""

import json
import math
import os

import numpy as np
import pytest

from cqtd.calibration import default_geometry
from cqtd.cli import main
from cqtd.planning.registry import make_planner
from cqtd.io.task_file import Task, load_tasks, save_tasks

from team_maps import build_map

PSI = -0.5 * math.pi


def small_task_file(path, starts=((2.0, 4.0, PSI),), terrain=None):
    """An 8 m flat (or ``terrain``) map with tasks 4 m along +x from each start."""
    emap = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=terrain)
    tasks = [Task(start=s, goal=(s[0] + 4.0, s[1], float("nan")),
                  start_headings=(s[2] + 0.5 * math.pi,) * 2, index=i)
             for i, s in enumerate(starts)]
    save_tasks(str(path), emap, tasks)
    return str(path)


def assert_one_line_error(capsys, rc, *words):
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("cqtd: error: ")
    for w in words:
        assert w in lines[0]
    assert "Traceback" not in err


def test_terrain_plan_check_show(tmp_path, capsys):
    tasks = str(tmp_path / "map.npz")
    plan = str(tmp_path / "plan.json")
    png = str(tmp_path / "plan.png")
    assert main(["terrain", "--out", tasks, "--tasks", "2", "--seed", "3",
                 "--scenario", "open", "--resolution", "0.2"]) == 0
    ts = load_tasks(tasks)
    assert len(ts.tasks) == 2 and ts.map.resolution == pytest.approx(0.2)
    assert all(t.scenario == "open" for t in ts.tasks)
    assert main(["plan", "--tasks", tasks, "--out", plan, "--time-budget", "20"]) == 0
    doc = json.loads(open(plan).read())
    assert doc["format"] == "cqtd-plan/1" and doc["planner"] == "astar"
    assert [t["success"] for t in doc["tasks"]] == [True, True]
    capsys.readouterr()
    assert main(["check", tasks, plan]) == 0
    out = capsys.readouterr().out
    assert "summary: 2 / 2 plans valid" in out
    assert main(["show", tasks, plan, "--task", "1", "--out", png]) == 0
    with open(png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_terrain_writes_a_folder_of_maps(tmp_path):
    out = tmp_path / "maps"
    assert main(["terrain", "--out", str(out), "--maps", "2", "--tasks", "1", "--seed", "5",
                 "--scenario", "open", "--resolution", "0.2"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["map_5.npz", "map_6.npz"]


@pytest.fixture
def planned(tmp_path):
    """A small task file and its astar plan file."""
    tasks = small_task_file(tmp_path / "tasks.npz")
    plan = str(tmp_path / "plan.json")
    assert main(["plan", "--tasks", tasks, "--out", plan, "--time-budget", "20"]) == 0
    return tasks, plan


def test_check_exits_1_for_a_tampered_plan(planned, capsys):
    tasks, plan = planned
    assert main(["check", tasks, plan]) == 0
    doc = json.loads(open(plan).read())
    states = doc["tasks"][0]["states"]
    assert len(states) >= 2
    states[-1]["robots"][1][0] += 0.5                 # stretch the chain at the goal
    with open(plan, "w") as f:
        json.dump(doc, f)
    capsys.readouterr()
    assert main(["check", tasks, plan]) == 1
    out = capsys.readouterr().out
    assert "INVALID" in out and "summary: 0 / 1 plans valid" in out


def test_check_exits_1_for_a_missing_entry(planned, capsys):
    tasks, plan = planned
    doc = json.loads(open(plan).read())
    doc["tasks"] = []
    with open(plan, "w") as f:
        json.dump(doc, f)
    assert main(["check", tasks, plan]) == 1
    assert "no entry" in capsys.readouterr().out


def test_show_without_a_plan(tmp_path, capsys):
    tasks = small_task_file(tmp_path / "tasks.npz")
    png = tmp_path / "map.png"
    assert main(["show", tasks, "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert_one_line_error(capsys, main(["show", tasks, "--task", "3", "--out", str(png)]),
                          "--task 3")


def test_missing_task_file(tmp_path, capsys):
    missing = str(tmp_path / "none.npz")
    rc = main(["plan", "--tasks", missing, "--out", str(tmp_path / "p.json")])
    assert_one_line_error(capsys, rc, missing)


def test_task_file_without_goals(tmp_path, capsys):
    path = str(tmp_path / "tasks.npz")
    np.savez(path, elevation=np.zeros((20, 20), np.float32), resolution=0.1,
             origin=np.array([0.05, 0.05]), starts=np.array([[1.0, 1.0, 0.0]]))
    rc = main(["plan", "--tasks", path, "--out", str(tmp_path / "p.json")])
    assert_one_line_error(capsys, rc, "goals")


def test_nan_in_starts(tmp_path, capsys):
    path = small_task_file(tmp_path / "tasks.npz", starts=((2.0, 4.0, PSI), (2.0, 5.0, PSI)))
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["starts"][1, 1] = np.nan
    np.savez(path, **arrays)
    rc = main(["plan", "--tasks", path, "--out", str(tmp_path / "p.json")])
    assert_one_line_error(capsys, rc, "starts", "task 1")


def test_start_in_collision(tmp_path, capsys):
    path = small_task_file(tmp_path / "tasks.npz",
                           terrain=lambda x, y: np.where(np.hypot(x - 2.0, y - 4.0) < 0.3, 0.8, 0.0))
    out = tmp_path / "p.json"
    rc = main(["plan", "--tasks", path, "--out", str(out)])
    assert_one_line_error(capsys, rc, "task 0", "collision")
    assert not out.exists()


def test_unknown_terrain_under_the_start_is_named_as_such(tmp_path, capsys):
    """Not 'in collision': the map does not know what is under the robots."""
    path = small_task_file(tmp_path / "tasks.npz", terrain=lambda x, y: np.where(
        np.hypot(x - 2.0, y - 4.0) < 1.0, np.nan, 0.0))
    rc = main(["plan", "--tasks", path, "--out", str(tmp_path / "p.json")])
    assert_one_line_error(capsys, rc, "task 0", "start is on unknown terrain (robot 1:")
    planner_msg = make_planner("astar", default_geometry()).plan(
        load_tasks(path).map, load_tasks(path).tasks[0], 5.0).message
    assert planner_msg.startswith("start on unknown terrain (robot 1:") \
        and "collision" not in planner_msg, planner_msg


def test_unknown_planner(tmp_path, capsys):
    path = small_task_file(tmp_path / "tasks.npz")
    rc = main(["plan", "--tasks", path, "--planner", "warp-drive", "--out", str(tmp_path / "p")])
    assert_one_line_error(capsys, rc, "warp-drive", "astar")


def test_planner_settings(tmp_path, capsys):
    path = small_task_file(tmp_path / "tasks.npz")
    good = tmp_path / "astar.json"
    good.write_text('{"step_m": 0.2, "heuristic_weight": 2.0}')
    plan = tmp_path / "p.json"
    assert main(["plan", "--tasks", path, "--planner-settings", str(good), "--out", str(plan),
                 "--time-budget", "20"]) == 0
    assert main(["check", path, str(plan)]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text('{"step_meters": 0.2}')
    rc = main(["plan", "--tasks", path, "--planner-settings", str(bad), "--out", str(plan)])
    assert_one_line_error(capsys, rc, "step_meters", "planner astar")
    rc = main(["plan", "--tasks", path, "--planner-settings", str(tmp_path / "none.json"),
               "--out", str(plan)])
    assert_one_line_error(capsys, rc, "none.json")


def test_bad_time_budget(tmp_path, capsys):
    path = small_task_file(tmp_path / "tasks.npz")
    rc = main(["plan", "--tasks", path, "--time-budget", "0", "--out", str(tmp_path / "p")])
    assert_one_line_error(capsys, rc, "--time-budget")


def test_corrupt_plan_file(tmp_path, capsys):
    tasks = small_task_file(tmp_path / "tasks.npz")
    plan = tmp_path / "plan.json"
    plan.write_bytes(b"\x00\xff not json {")
    assert_one_line_error(capsys, main(["check", tasks, str(plan)]), str(plan))


def test_bad_calibration_folder(tmp_path, capsys):
    tasks = small_task_file(tmp_path / "tasks.npz")
    rc = main(["--calibration", str(tmp_path), "plan", "--tasks", tasks,
               "--out", str(tmp_path / "p.json")])
    assert_one_line_error(capsys, rc, "team.yaml")


def test_unknown_scenario(tmp_path, capsys):
    rc = main(["terrain", "--out", str(tmp_path / "t.npz"), "--scenario", "lava"])
    assert_one_line_error(capsys, rc, "lava")


def test_valid_start_on_a_slope_is_not_rejected(tmp_path, capsys, geom):
    """SPEC 3: robot positions follow from the payload pose; with the closed chain (3-D mount
    distance D, as the terrain generator places them) this start is valid by SPEC 2, so it is
    no "bad input". Along the payload axis the slope is 0.24: a planar span of D would stretch
    the 3-D mount distance to 1.234 m, beyond the 0.03 m tolerance."""
    from cqtd.team.constraints import evaluate_states
    from cqtd.team.kinematics import robots_from_payload_pose

    path = small_task_file(tmp_path / "tasks.npz", terrain=lambda x, y: 0.24 * y)
    ts = load_tasks(path)
    task = ts.tasks[0]
    xy = robots_from_payload_pose(ts.map, geom, task.start)
    assert evaluate_states(ts.map, geom, xy[None], np.array([task.start_headings])).valid[0]
    rc = main(["plan", "--tasks", path, "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert rc == 0, err


# ----------------------------------------------------------------------------- subcommand plumbing
#: Per subcommand, an option its own --help names (the pass-through ones: their program's).
HELP_OPTION = {"terrain": "--family", "plan": "--planner-settings", "check": "plan",
               "show": "--task", "benchmark": "--feasibility-budget", "dataset": "--horizon",
               "train": "--distill-to", "train-dqn": "--run-dir", "report": "trial",
               "calibrate": "--measured", "preflight": "--no-estop"}


def test_every_subcommand_is_covered_here():
    from cqtd.cli import build_parser

    usage = build_parser().format_usage()
    listed = usage[usage.index("{") + 1:usage.index("}")].split(",")
    assert sorted(listed) == sorted(HELP_OPTION)


@pytest.mark.parametrize("name", sorted(HELP_OPTION))
def test_each_subcommands_help(name, capfd):
    """``cqtd NAME --help`` (and ``cqtd NAME -- --help`` for the pass-through ones) is the help
    of the program that takes NAME's options, exit 0."""
    from cqtd.cli import PASS_THROUGH

    for argv in ([name, "--help"], [name, "-h"]) + (([name, "--", "--help"],)
                                                    if name in PASS_THROUGH else ()):
        with pytest.raises(SystemExit) as exit_:
            rc = main(argv)
            raise SystemExit(rc)  # preflight runs in its own interpreter and returns its code
        assert exit_.value.code in (0, None), argv
        out = capfd.readouterr().out
        assert "usage:" in out and HELP_OPTION[name] in out, (argv, out)


def test_pass_through_splits_after_the_subcommand():
    from cqtd.cli import split_pass_through

    assert split_pass_through(["train-dqn", "--out", "X"]) == (["train-dqn"], ["--out", "X"])
    assert split_pass_through(["--calibration", "c", "train", "--", "-h"]) == (
        ["--calibration", "c", "train"], ["-h"])
    assert split_pass_through(["--cal=c", "calibrate", "b.bag", "--out=f"]) == (
        ["--cal=c", "calibrate"], ["b.bag", "--out=f"])
    assert split_pass_through(["plan", "--tasks", "t"]) == (["plan", "--tasks", "t"], None)
    assert split_pass_through(["--calibration", "train", "plan"]) == (
        ["--calibration", "train", "plan"], None)          # a folder named train
    assert split_pass_through([]) == ([], None)


def _repository_files():
    """(path, size, mtime) of every file in the repository but its environment, build outputs,
    Python caches and the datasets' folder (a dataset generation may run beside the tests)."""
    from cqtd.learning.model_folder import REPO_ROOT

    skip_names = {".git", ".venv", "__pycache__", ".pytest_cache"}
    skip_paths = {"catkin_ws/build", "catkin_ws/devel", "catkin_ws/install", "data"}
    out = set()
    for root, dirs, files in os.walk(REPO_ROOT):
        dirs[:] = [d for d in dirs if d not in skip_names
                   and os.path.relpath(os.path.join(root, d), REPO_ROOT) not in skip_paths]
        for f in files:
            st = os.lstat(os.path.join(root, f))   # a link's own entry (ROS logs' dangling "latest")
            out.add((os.path.relpath(os.path.join(root, f), REPO_ROOT), st.st_size,
                     st.st_mtime_ns))
    return out


@pytest.fixture
def tiny_dataset(tmp_path_factory):
    """A 2-map dataset (seed 9 is a validation map) of 8 m maps, horizon 16, 16 x 16 cells."""
    from cqtd.learning.dataset import DatasetConfig, build_dataset

    folder = str(tmp_path_factory.mktemp("data"))
    build_dataset(folder, DatasetConfig(
        first_seed=8, n_maps=2, tasks_per_map=2, horizon=16, window_m=8.0, window_cells=16,
        maps_per_shard=2, time_budget_s=60.0,
        terrain={"size_m": 8.0, "resolution": 0.1, "start_goal_distance_m": [3.0, 5.0],
                 "scenario_mix": [["open", 1.0]]}), workers=1, progress=False)
    return folder


def test_train_and_train_dqn_write_only_where_asked(tmp_path, monkeypatch, capsys, tiny_dataset):
    """The smallest real runs of ``cqtd train-dqn --out X`` and ``cqtd train`` from a folder
    outside the repository: their options reach the trainers, the model and the run state go
    under X, and nothing in the repository is added or changed."""
    from cqtd.learning.checkpoint import load_checkpoint
    from cqtd.planning.dqn.folder import load_model

    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    monkeypatch.chdir(tmp_path)
    before = _repository_files()
    dqn_cfg = tmp_path / "dqn.json"
    dqn_cfg.write_text(json.dumps({
        "mdp": {"patch_cells": 16}, "network": {"conv_channels": [4], "feature_dim": 8,
                                                "hidden_dim": 16},
        "n_envs": 4, "map_switch_steps": 10, "tasks_per_map": 1, "learning_starts": 20,
        "batch_size": 8, "train_every": 2, "log_every": 20, "checkpoint_every": 20,
        "eval_every": 10 ** 6, "val_maps": 0, "final_val_maps": 0, "val_budget_s": 0.5}))
    try:
        assert main(["train-dqn", "--out", "dqn_model", "--env-steps", "40", "--config",
                     str(dqn_cfg), "--no-progress"]) == 0, capsys.readouterr().err
    finally:
        torch.set_num_threads(threads)
    net, config = load_model(str(tmp_path / "dqn_model"))
    assert config.training["env_steps"] == 40 and config.network.conv_channels == [4]
    assert (tmp_path / "dqn_model" / "run" / "train_state.pt").is_file()
    assert "--out dqn_model --env-steps 40" in (tmp_path / "dqn_model" / "card.md").read_text()
    # a second run into the same folder is refused, not overwritten
    assert main(["train-dqn", "--out", "dqn_model", "--config", str(dqn_cfg)]) == 2
    assert "pass --resume or choose another --run-dir" in capsys.readouterr().err

    tiny = {"encoder_width": 4, "map_code_dim": 16, "pose_embed_dim": 16, "step_embed_dim": 16,
            "down_dims": [16, 32], "n_groups": 4}
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"model": tiny, "val_every": 2, "closed_loop_every": 0}))
    assert main(["train", "--data", tiny_dataset, "--out", "diffusion_run", "--steps", "2",
                 "--batch", "2", "--config", str(cfg), "--no-progress"]) == 0, \
        capsys.readouterr().err
    ckpt = load_checkpoint(str(tmp_path / "diffusion_run" / "model"))
    assert ckpt.config.training["steps"] == 2 and ckpt.config.model.horizon == 16
    assert (tmp_path / "diffusion_run" / "train_state.pt").is_file()
    assert _repository_files() == before


def test_benchmark_needs_its_out_folder(tmp_path, monkeypatch, capsys):
    """No default folder (it was results/benchmark under whatever folder it ran in, the
    repository's own results/ from its root)."""
    monkeypatch.chdir(tmp_path)
    assert_one_line_error(capsys, main(["benchmark", "--maps", "1", "--tasks-per-map", "1"]),
                          "--out DIR is required")
    assert list(tmp_path.iterdir()) == []
