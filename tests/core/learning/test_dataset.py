"""cqtd.learning.dataset: determinism over workers, resume, split by seed, decoding, manifest."""
import json
import math
import os
import shutil

import numpy as np
import pytest
from pydantic import ValidationError

from cqtd.angles import angle_diff
from cqtd.learning.dataset import (MANIFEST_NAME, DatasetConfig, DatasetError, build_dataset,
                                   load_shards, make_pool, split_of)
from cqtd.learning.trajectory import CHANNEL_NAMES, channels_to_states, local_frame
from cqtd.terrain.generator import generate_tasks

#: Tiny maps: 8 m at 0.1 m, 2 tasks each, horizon 16, seeds 7, 8, 9 (9 is validation).
TINY = dict(first_seed=7, n_maps=3, tasks_per_map=2, horizon=16, window_m=8.0, window_cells=16,
            maps_per_shard=2, time_budget_s=60.0,
            terrain={"size_m": 8.0, "resolution": 0.1, "start_goal_distance_m": [3.0, 5.0],
                     "scenario_mix": [["open", 1.0], ["alley", 1.0], ["straddle", 1.0]]})


def _shards(d):
    with open(os.path.join(d, MANIFEST_NAME)) as f:
        m = json.load(f)
    out = {}
    for s in m["shards"]:
        with np.load(os.path.join(d, s["file"]), allow_pickle=False) as z:
            out[s["file"]] = {k: z[k] for k in z.files}
    return m, out


def _copy_with_manifest(src, dst, edit):
    """A copy of the dataset folder ``src`` at ``dst`` whose manifest ``edit(manifest)``
    changed in place; returns ``dst``."""
    shutil.copytree(src, dst)
    path = os.path.join(dst, MANIFEST_NAME)
    with open(path) as f:
        m = json.load(f)
    edit(m)
    with open(path, "w") as f:
        json.dump(m, f)
    return dst


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The tiny dataset built with 2 worker processes and, separately, in-process."""
    cfg = DatasetConfig(**TINY)
    d2 = str(tmp_path_factory.mktemp("ds2"))
    d1 = str(tmp_path_factory.mktemp("ds1"))
    build_dataset(d2, cfg, workers=2, progress=False)
    build_dataset(d1, cfg, workers=1, progress=False)
    return cfg, d1, d2


def test_same_config_same_arrays_with_1_or_2_workers(built):
    _, d1, d2 = built
    m1, s1 = _shards(d1)
    m2, s2 = _shards(d2)
    assert sorted(s1) == sorted(s2) == ["shard_7_0.npz", "shard_7_1.npz"]
    total = 0
    for name in s1:
        assert sorted(s1[name]) == sorted(s2[name])
        for key in s1[name]:
            np.testing.assert_array_equal(s1[name][key], s2[name][key], err_msg=key)
        total += len(s1[name]["map_seed"])
        seeds = s1[name]["map_seed"]
        assert (np.diff(seeds) >= 0).all()  # sorted by seed inside a shard
    assert total >= 4  # the tiny tasks are easy: most are solved
    assert m1["totals"] == m2["totals"]


def test_manifest_content(built):
    cfg, _, d2 = built
    m, shards = _shards(d2)
    assert m["format"] == "cqtd-dataset/1"
    assert m["config"] == cfg.sample_key()
    assert DatasetConfig.model_validate_json(json.dumps(m["config"])) == cfg
    assert m["channels"] == list(CHANNEL_NAMES)
    assert [(s["index"], s["seeds"]) for s in m["shards"]] == [(0, [7, 8]), (1, [9, 9])]
    for s in m["shards"]:
        n = len(shards[s["file"]]["map_seed"])
        assert s["samples"] == n == s["train"] + s["validation"] == s["valid"]
        assert s["tasks"] == s["maps"] * cfg.tasks_per_map
    assert m["totals"]["samples"] == len(load_shards(d2, "all")["map_seed"])
    assert m["totals"]["validation"] == m["shards"][1]["samples"]
    assert "1000000" in m["split_rule"] and "% 10 == 9" in m["split_rule"]
    assert m["code_revision"] is None or isinstance(m["code_revision"], str)
    run = m["runs"][-1]
    assert run["workers"] == 2 and run["maps"] == 3 and run["samples"] == m["totals"]["samples"]
    assert run["samples_per_core_s"] > 0


def test_split_by_seed(built):
    cfg, d1, _ = built
    train = load_shards(d1, "train")
    val = load_shards(d1, "validation")
    everything = load_shards(d1, "all")
    assert len(train["map_seed"]) and len(val["map_seed"])
    assert not (train["map_seed"] % 10 == 9).any()
    assert (val["map_seed"] % 10 == 9).all()
    assert len(train["map_seed"]) + len(val["map_seed"]) == len(everything["map_seed"])
    assert split_of(19) == "validation" and split_of(18) == "train"
    assert split_of(1_000_009) == "test"
    with pytest.raises(ValidationError):  # the test maps are never generated here
        DatasetConfig(first_seed=999_999, n_maps=2)
    with pytest.raises(ValueError):
        load_shards(d1, "test")


def test_samples_decode_to_the_task(built, geom):
    cfg, d1, _ = built
    data = load_shards(d1, "all")
    assert data["trajectory"].shape[1:] == (16, 8)
    assert data["height_map"].shape[1:] == (2, 16, 16)
    assert set(np.unique(data["height_map"][:, 1])) <= {0.0, 1.0}
    maps = {}
    for i in range(len(data["map_seed"])):
        seed = int(data["map_seed"][i])
        if seed not in maps:
            maps[seed] = generate_tasks(seed, cfg.terrain_config(), cfg.tasks_per_map,
                                        geometry=geom)
        emap, tasks = maps[seed]
        task = tasks[int(data["task_index"][i])]
        assert np.allclose(data["start"][i], task.start)
        assert bool(data["goal_has_yaw"][i]) == task.goal_has_yaw
        frame = local_frame(data["start"][i], task.goal)
        robots, yaw = channels_to_states(frame.to_map(data["trajectory"][i]), geom, emap)
        center0 = robots[0].mean(axis=0)
        assert np.hypot(*(center0 - task.start[:2])) < 1e-3
        d = robots[0, 1] - robots[0, 0]
        assert abs(float(angle_diff(math.atan2(d[1], d[0]), task.start[2]))) < 1e-3
        assert np.abs(angle_diff(yaw[0], task.start_headings)).max() < 1e-3
        assert np.hypot(*(robots[-1].mean(axis=0) - task.goal[:2])) < 0.2  # reaches the goal
        assert data["duration"][i] > 0


def test_resume_after_a_lost_shard_rewrites_only_that_shard(built, tmp_path):
    cfg, d1, _ = built
    d = str(tmp_path / "ds")
    shutil.copytree(d1, d)
    first, last = os.path.join(d, "shard_7_0.npz"), os.path.join(d, "shard_7_1.npz")
    # A kill after the last shard's file but before its manifest entry, and a deleted shard:
    # both are planned again.
    os.remove(last)
    before = os.stat(first).st_mtime_ns
    m = build_dataset(d, cfg, workers=1, progress=False)
    assert os.path.isfile(last) and os.stat(first).st_mtime_ns == before
    assert m["runs"][-1]["maps"] == 1 and m["runs"][-1]["shards_written"] == 1
    _, ref = _shards(d1)
    _, now = _shards(d)
    for key in ref["shard_7_1.npz"]:
        np.testing.assert_array_equal(ref["shard_7_1.npz"][key], now["shard_7_1.npz"][key])
    # A complete dataset: the rerun plans nothing and touches no shard.
    stamps = {p: os.stat(os.path.join(d, p)).st_mtime_ns for p in ("shard_7_0.npz",
                                                                   "shard_7_1.npz")}
    m = build_dataset(d, cfg, workers=2, progress=False)
    assert m["runs"][-1]["maps"] == 0
    assert stamps == {p: os.stat(os.path.join(d, p)).st_mtime_ns for p in stamps}


def test_resume_after_a_kill_before_the_manifest_update(built, tmp_path):
    cfg, d1, _ = built
    # shard 1's file is there, but the manifest never listed it
    d = _copy_with_manifest(d1, str(tmp_path / "ds"),
                            lambda m: m.update(shards=m["shards"][:1]))
    first = os.path.join(d, "shard_7_0.npz")
    before = os.stat(first).st_mtime_ns
    m = build_dataset(d, cfg, workers=1, progress=False)
    assert [s["index"] for s in m["shards"]] == [0, 1]
    assert m["runs"][-1]["maps"] == 1 and os.stat(first).st_mtime_ns == before


def test_another_config_in_the_same_folder_is_refused(built):
    cfg, d1, _ = built
    other = DatasetConfig(**dict(TINY, horizon=32))
    with pytest.raises(DatasetError, match="another config"):
        build_dataset(d1, other, workers=1, progress=False)


def test_more_maps_grow_a_dataset_into_the_one_built_at_that_size(tmp_path):
    """--maps raised on a folder whose shards are whole continues it: the first shards stay
    untouched, and the grown folder holds the same shards as one built at the larger size.
    Fewer maps, or growing from a partial last shard, is refused."""
    small = DatasetConfig(**dict(TINY, n_maps=2))          # one whole shard (2 maps a shard)
    grown, fresh = str(tmp_path / "grown"), str(tmp_path / "fresh")
    build_dataset(grown, small, workers=1, progress=False)
    first = os.path.join(grown, "shard_7_0.npz")
    before = os.stat(first).st_mtime_ns
    big = DatasetConfig(**dict(TINY, n_maps=4))
    m = build_dataset(grown, big, workers=1, progress=False)
    assert m["config"]["n_maps"] == 4 and m["runs"][-1]["maps"] == 2
    assert os.stat(first).st_mtime_ns == before
    build_dataset(fresh, big, workers=1, progress=False)
    (mg, g), (mf, f) = _shards(grown), _shards(fresh)
    assert sorted(g) == sorted(f) == ["shard_7_0.npz", "shard_7_1.npz"]
    for name in f:
        for key in f[name]:
            np.testing.assert_array_equal(g[name][key], f[name][key], err_msg=key)
    assert mg["totals"] == mf["totals"]
    with pytest.raises(DatasetError, match="would not continue"):
        build_dataset(grown, small, workers=1, progress=False)
    partial = str(tmp_path / "partial")                    # 3 maps: shard 1 holds one
    build_dataset(partial, DatasetConfig(**TINY), workers=1, progress=False)
    with pytest.raises(DatasetError, match="partial"):
        build_dataset(partial, big, workers=1, progress=False)


def test_config_is_strict():
    with pytest.raises(ValidationError):
        DatasetConfig(**dict(TINY, terrain={"no_such_field": 1.0}))
    with pytest.raises(ValidationError):
        DatasetConfig(**dict(TINY, horizon=1))
    with pytest.raises(ValidationError):
        DatasetConfig(**dict(TINY, engine="spark"))
    cfg = DatasetConfig(**TINY)
    assert cfg.terrain_config().start_goal_distance_m == (3.0, 5.0)
    assert cfg.n_shards == 2 and cfg.shard_seeds(1) == [9]


def test_ray_engine_fails_clearly_without_ray():
    try:
        import ray  # noqa: F401
    except ImportError:
        with pytest.raises(DatasetError, match="ray"):
            make_pool("ray", 2)
    else:  # pragma: no cover
        pytest.skip("ray is installed")


def test_a_manifest_from_before_a_new_config_field_still_resumes(built, tmp_path):
    """A field added later (here expert_margin_m) takes its default in the stored config."""
    cfg, d1, _ = built
    d = _copy_with_manifest(d1, str(tmp_path / "ds"),
                            lambda m: m["config"].pop("expert_margin_m"))
    m = build_dataset(d, cfg, workers=1, progress=False)
    assert m["runs"][-1]["maps"] == 0
    with pytest.raises(DatasetError, match="another config"):
        build_dataset(d, DatasetConfig(**dict(TINY, expert_margin_m=0.1)), workers=1,
                      progress=False)


def test_the_expert_margin_keeps_room_from_obstacles(geom, tmp_path):
    from cqtd.checking.checker import check_plan
    from cqtd.learning.trajectory import plan_to_channels
    from cqtd.planning.astar import AStarPlanner

    margin = 0.1
    cfg = DatasetConfig(**dict(TINY, expert_margin_m=margin))
    d = str(tmp_path / "ds")
    m = build_dataset(d, cfg, workers=1, progress=False)
    assert 0 < m["totals"]["margin"] <= m["totals"]["valid"] == m["totals"]["samples"]
    wide = geom.widened(margin)
    from_wide = 0
    for split in ("train", "validation"):
        data = load_shards(d, split)
        for i, seed in enumerate(data["map_seed"]):
            emap, tasks = generate_tasks(int(seed), cfg.terrain_config(), cfg.tasks_per_map,
                                         geometry=geom)
            task = tasks[int(data["task_index"][i])]
            res = AStarPlanner(wide).plan(emap, task, cfg.time_budget_s)
            if not (res.success and check_plan(emap, geom, task, res.plan).valid):
                continue
            # the sample is the widened expert's plan, which keeps the margin's room
            assert check_plan(emap, wide, task, res.plan).valid
            frame = local_frame(task.start, task.goal)
            np.testing.assert_allclose(
                data["trajectory"][i], plan_to_channels(frame.plan_to_local(res.plan),
                                                        cfg.horizon), atol=1e-5)
            from_wide += 1
    assert from_wide == m["totals"]["margin"]


def test_training_on_several_dataset_folders_uses_all_their_samples(built, tmp_path, capsys):
    from cqtd.learning import train as train_module
    from cqtd.learning.checkpoint import load_checkpoint

    cfg, d1, d2 = built
    tiny = {"encoder_width": 4, "map_code_dim": 16, "pose_embed_dim": 16, "step_embed_dim": 16,
            "down_dims": [16, 32], "n_groups": 4}
    run_cfg = tmp_path / "cfg.json"
    run_cfg.write_text(json.dumps({"model": tiny, "val_every": 2, "closed_loop_every": 2,
                                   "closed_loop_tasks": 4}))
    n_train = len(load_shards(d1, "train")["map_seed"])
    n_val = len(load_shards(d1, "validation")["map_seed"])
    out = str(tmp_path / "run")
    args = ["--data", d1, "--data", d2, "--out", out, "--steps", "2", "--batch", "4",
            "--config", str(run_cfg), "--no-progress"]
    assert train_module.main(args) == 0
    card = load_checkpoint(os.path.join(out, "model")).card
    assert "training samples: %d; validation samples: %d" % (2 * n_train, 2 * n_val) in card
    assert "% at step 2" in card  # the closed-loop check ran on the folders' validation tasks
    # one model cuts one height window: folders that cut different ones are refused
    other = _copy_with_manifest(d2, str(tmp_path / "wide"),
                                lambda m: m["config"].update(window_m=10.0))
    assert train_module.main(["--data", d1, "--data", other, "--out", str(tmp_path / "r2"),
                              "--steps", "2", "--batch", "4", "--config", str(run_cfg),
                              "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "different height windows" in err and "wide" in err


def test_code_revision_reads_a_checkout_and_a_worktree(tmp_path):
    """The manifest's code_revision: HEAD's commit in a plain checkout (loose ref, then packed)
    and in a git worktree (whose .git is a file); None outside a repository."""
    import subprocess

    from cqtd.learning.dataset import code_revision

    def git(*args, cwd=tmp_path / "repo"):
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                              cwd=str(cwd), check=True, stdout=subprocess.PIPE,
                              universal_newlines=True).stdout.strip()

    (tmp_path / "repo" / "sub").mkdir(parents=True)
    git("init", "-q")
    (tmp_path / "repo" / "sub" / "f").write_text("x")
    git("add", ".")
    git("commit", "-qm", "one")
    head = git("rev-parse", "HEAD")
    assert code_revision(str(tmp_path / "repo" / "sub")) == head
    git("worktree", "add", "-q", "-b", "other", str(tmp_path / "wt"))
    (tmp_path / "wt" / "g").write_text("y")
    git("add", ".", cwd=tmp_path / "wt")
    git("commit", "-qm", "two", cwd=tmp_path / "wt")
    assert code_revision(str(tmp_path / "wt" / "sub")) == git("rev-parse", "HEAD",
                                                              cwd=tmp_path / "wt") != head
    git("pack-refs", "--all")
    assert code_revision(str(tmp_path / "repo")) == head
    assert code_revision(str(tmp_path / "wt")) != head
    assert code_revision(str(tmp_path)) is None          # pytest's tmp folder: no repository


def test_concat_consuming_matches_concatenate_and_frees_the_parts():
    from cqtd.learning.dataset import concat_consuming

    rng = np.random.default_rng(3)
    parts = [{"a": rng.normal(size=(n, 2, 3)).astype(np.float32),
              "b": np.arange(n, dtype=np.int16)} for n in (4, 0, 7)]
    want = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    got = concat_consuming(parts)
    assert set(got) == set(want)
    for k in want:
        assert got[k].dtype == want[k].dtype and np.array_equal(got[k], want[k])
    assert parts == [{}, {}, {}]                        # each array dropped once copied
    with pytest.raises(ValueError, match="shape"):
        concat_consuming([{"a": np.zeros((1, 2))}, {"a": np.zeros((1, 3))}])
