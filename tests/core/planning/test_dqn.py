"""The ``dqn`` baseline: its MDP, model folder, planner (cqtd.planning.dqn) and training
(cqtd.learning.dqn_train). Maps are 8 m x 8 m with the team starting side-by-side at (2, 4),
payload axis along -y, robots facing +x (as in test_planners)."""

import dataclasses
import json
import math
import os
import re
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cqtd.checking.checker import check_plan  # noqa: E402
from cqtd.learning import dqn_train, model_folder  # noqa: E402
from cqtd.learning.dqn_train import (DQNTrainConfig, DQNTrainError, ReplayBuffer,  # noqa: E402
                                     td_loss, train)
from cqtd.planning.base import Planner, PlanResult  # noqa: E402
from cqtd.planning.dqn.actions import N_ACTIONS, N_FEATURES, Action  # noqa: E402
from cqtd.planning.dqn.folder import (FORMAT, DQNConfig, DQNModelError,  # noqa: E402
                                      default_model_dir, load_model, save_model)
from cqtd.planning.dqn.mdp import (MDPConfig, make_states, observe,  # noqa: E402
                                   snap_to_goal, successors)
from cqtd.planning.dqn.network import NetworkConfig, QNetwork, patch_tensor  # noqa: E402
from cqtd.planning.dqn.planner import DQNPlanner  # noqa: E402

from team_maps import build_map, straight_task  # noqa: E402

PSI = -0.5 * math.pi
TINY_MDP = MDPConfig(patch_cells=16)
TINY_NET = NetworkConfig(conv_channels=[4, 8], feature_dim=8, hidden_dim=16)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models run fastest (and alike on every machine) on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def flat_map():
    return build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05))


def wall_map():
    """A tall wall across x in [2.6, 2.9]: just ahead of a team at x = 2."""
    def terrain(x, y):
        return np.where((x >= 2.6) & (x <= 2.9), 1.0, 0.0)
    return build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=terrain)


def start_state(emap, geom, center=(2.0, 4.0)):
    return make_states(emap, geom, MDPConfig(), np.array([center]), np.array([PSI]),
                       np.array([PSI + 0.5 * math.pi]))


def tiny_config(**kw):
    base = dict(mdp=TINY_MDP, network=TINY_NET, env_steps=240, n_envs=4, map_switch_steps=20,
                tasks_per_map=2, learning_starts=40, batch_size=16, train_every=2,
                target_update_every=10, checkpoint_every=80, log_every=40, eval_every=10 ** 6,
                val_maps=0, final_val_maps=1, val_budget_s=0.5)
    base.update(kw)
    return DQNTrainConfig(**base)


def random_planner(geom, seed=0):
    torch.manual_seed(seed)
    config = DQNConfig(mdp=TINY_MDP, network=TINY_NET)
    return DQNPlanner(geom, net=QNetwork(TINY_MDP, TINY_NET).eval(), model_config=config)


# ----------------------------------------------------------------------------- the MDP
def test_actions_move_the_team_in_its_own_frame(geom):
    emap = flat_map()
    s = start_state(emap, geom)
    succ = successors(emap, geom, MDPConfig(), s)
    assert succ.valid.shape == (1, N_ACTIONS) and succ.valid.all()
    fwd = succ.pick(np.array([Action.FORWARD]))
    np.testing.assert_allclose(fwd.center[0], [2.25, 4.0], atol=1e-12)
    left = succ.pick(np.array([Action.LEFT]))
    np.testing.assert_allclose(left.center[0], [2.0, 4.25], atol=1e-12)
    turn = succ.pick(np.array([Action.TURN_LEFT]))
    assert turn.psi[0] - PSI == pytest.approx(math.radians(10.0))
    assert turn.heading[0] - s.heading[0] == pytest.approx(math.radians(10.0))
    switch = succ.pick(np.array([Action.SWITCH]))
    assert switch.heading[0] == pytest.approx(PSI)                # now in line
    np.testing.assert_array_equal(switch.robots_xy, s.robots_xy)   # turned in place
    back = successors(emap, geom, MDPConfig(), switch).pick(np.array([Action.SWITCH]))
    assert back.heading[0] == pytest.approx(PSI + 0.5 * math.pi)
    # forward is the fast direction, sideways the slow one (0.5 vs 0.25 m/s)
    assert succ.durations[0, Action.FORWARD] == pytest.approx(0.5)
    assert succ.durations[0, Action.LEFT] == pytest.approx(1.0)


def test_a_wall_ahead_masks_the_forward_actions(geom):
    emap = wall_map()
    s = start_state(emap, geom, center=(2.2, 4.0))
    exact = successors(emap, geom, MDPConfig(), s)
    assert not exact.valid[0, Action.FORWARD] and exact.valid[0, Action.BACK]
    cheap = successors(emap, geom, MDPConfig(), s, samples=2)     # training's check
    assert not cheap.valid[0, Action.FORWARD] and cheap.valid[0, Action.BACK]


def test_observation_is_egocentric_and_masks_the_unknown(geom):
    emap = wall_map()
    mdp = MDPConfig()
    s = start_state(emap, geom, center=(2.2, 4.0))
    succ = successors(emap, geom, mdp, s)
    goal = np.array([[6.0, 4.0, np.nan]])
    patch, feats = observe(emap, geom, mdp, s, goal, succ.valid)
    assert patch.shape == (1, 24, 24) and patch.dtype == np.int8
    assert feats.shape == (1, N_FEATURES) and feats.dtype == np.float32
    # the wall is ahead (columns along the heading, +x here): high values right of centre
    assert patch[0, 12, 14:].max() == 127 and patch[0, 12, :10].max() == 0
    np.testing.assert_allclose(feats[0, :2], [1.0, 0.0], atol=1e-6)   # goal straight ahead
    np.testing.assert_array_equal(feats[0, -N_ACTIONS:], succ.valid[0].astype(np.float32))
    off = start_state(emap, geom, center=(1.2, 4.0))                   # near the map's edge
    patch, _ = observe(emap, geom, mdp, off, goal, succ.valid)
    assert (patch[0, :, 0] == -128).all()
    x = patch_tensor(patch)
    assert x.shape == (1, 2, 24, 24) and float(x[0, 1, 0, 0]) == 1.0 and float(x[0, 0, 0, 0]) == 0


def test_snap_reaches_a_near_goal_only(geom):
    emap = flat_map()
    s = start_state(emap, geom)
    ok, at = snap_to_goal(emap, geom, MDPConfig(), s, np.array([[2.2, 4.1, PSI + 0.1]]))
    assert ok[0]
    np.testing.assert_allclose(at.center[0], [2.2, 4.1])
    assert at.psi[0] == pytest.approx(PSI + 0.1)
    far, _ = snap_to_goal(emap, geom, MDPConfig(), s, np.array([[3.0, 4.0, np.nan]]))
    wrong_yaw, _ = snap_to_goal(emap, geom, MDPConfig(), s, np.array([[2.1, 4.0, PSI + 1.0]]))
    assert not far[0] and not wrong_yaw[0]


# ----------------------------------------------------------------------------- model folder
@pytest.fixture()
def model_dir(tmp_path):
    folder = str(tmp_path / "dqn")
    save_model(folder, QNetwork(TINY_MDP, TINY_NET), DQNConfig(mdp=TINY_MDP, network=TINY_NET),
               "# card\n")
    return folder


def test_model_folder_round_trip(model_dir):
    assert sorted(os.listdir(model_dir)) == ["card.md", "config.json", "model.pt"]
    net, config = load_model(model_dir)
    assert config.format == FORMAT and config.mdp == TINY_MDP and config.network == TINY_NET
    assert not net.training


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(DQNModelError, match="no such DQN model folder"):
        load_model(str(tmp_path / "nowhere"))


def test_missing_files_are_named(model_dir):
    os.remove(os.path.join(model_dir, "model.pt"))
    with pytest.raises(DQNModelError, match=r"model\.pt: missing"):
        load_model(model_dir)
    os.remove(os.path.join(model_dir, "config.json"))
    with pytest.raises(DQNModelError, match=r"config\.json: missing"):
        load_model(model_dir)


def test_corrupt_weights_are_named(model_dir):
    with open(os.path.join(model_dir, "model.pt"), "wb") as f:
        f.write(b"not a torch file")
    with pytest.raises(DQNModelError, match=r"model\.pt: corrupt"):
        load_model(model_dir)


def test_pickled_object_is_refused(model_dir):
    torch.save([1, 2, 3], os.path.join(model_dir, "model.pt"))
    with pytest.raises(DQNModelError, match="expected a state_dict"):
        load_model(model_dir)


def test_mismatched_config_is_named(model_dir):
    path = os.path.join(model_dir, "config.json")
    with open(path) as f:
        data = json.load(f)
    data["network"]["hidden_dim"] = 32
    with open(path, "w") as f:
        json.dump(data, f)
    with pytest.raises(DQNModelError, match=r"model\.pt does not match the architecture"):
        load_model(model_dir)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(format="cqtd-diffusion/1"), "unknown format version"),
    (lambda d: d["mdp"].update(step_m=-1.0), "invalid config"),
    (lambda d: d.update(extra_key=1), "invalid config"),
])
def test_bad_config_json_is_named(model_dir, edit, match):
    path = os.path.join(model_dir, "config.json")
    with open(path) as f:
        data = json.load(f)
    edit(data)
    with open(path, "w") as f:
        json.dump(data, f)
    with pytest.raises(DQNModelError, match=r"config\.json: " + match):
        load_model(model_dir)


def test_unreadable_config_is_named(model_dir):
    with open(os.path.join(model_dir, "config.json"), "w") as f:
        f.write("{not json")
    with pytest.raises(DQNModelError, match=r"config\.json: not readable JSON"):
        load_model(model_dir)


def test_default_model_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(model_folder.MODELS_ENV, raising=False)
    assert default_model_dir() == os.path.join(model_folder.REPO_ROOT, "models", "dqn")
    assert os.path.isdir(os.path.join(model_folder.REPO_ROOT, "calibration"))
    monkeypatch.setenv(model_folder.MODELS_ENV, str(tmp_path))
    assert default_model_dir() == os.path.join(str(tmp_path), "dqn")
    with pytest.raises(DQNModelError, match=re.escape(str(tmp_path))):
        DQNPlanner(None)


# ----------------------------------------------------------------------------- planner
def test_untrained_planner_claims_only_valid_plans(geom):
    planner = random_planner(geom)
    assert isinstance(planner, Planner) and planner.name == "dqn"
    emap = flat_map()
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    result = planner.plan(emap, task, 5.0)
    assert isinstance(result, PlanResult)
    if result.success:
        assert check_plan(emap, geom, task, result.plan).valid
    else:
        assert result.message and result.plan is None


def test_planner_fails_without_raising(geom):
    planner = random_planner(geom)
    emap = wall_map()
    in_wall = planner.plan(emap, straight_task((2.75, 4.0), (6.0, 4.0), PSI), 5.0)
    assert not in_wall.success and "start in collision" in in_wall.message
    off_map = planner.plan(emap, straight_task((2.0, 4.0), (9.0, 4.0), PSI), 5.0)
    assert not off_map.success and "off the map" in off_map.message
    no_time = planner.plan(flat_map(), straight_task((2.0, 4.0), (6.0, 4.0), PSI), 0.0)
    assert not no_time.success and "time budget" in no_time.message


def test_start_near_the_goal_snaps(geom):
    emap = flat_map()
    task = straight_task((2.0, 4.0), (2.2, 4.0), PSI)
    result = random_planner(geom).plan(emap, task, 5.0)
    assert result.success, result.message
    assert len(result.plan) == 2 and check_plan(emap, geom, task, result.plan).valid


def test_start_on_the_goal_is_a_one_state_plan(geom):
    emap = flat_map()
    task = straight_task((2.0, 4.0), (2.0, 4.0), PSI)
    result = random_planner(geom).plan(emap, task, 5.0)
    assert result.success, result.message
    assert len(result.plan) == 1 and check_plan(emap, geom, task, result.plan).valid


def test_custom_start_headings_are_turned_onto_the_formation(geom):
    emap = flat_map()
    task = straight_task((2.0, 4.0), (2.1, 4.0), PSI)
    task = dataclasses.replace(task, start_headings=(0.4, -0.3))
    result = random_planner(geom).plan(emap, task, 5.0)
    assert result.success, result.message
    np.testing.assert_allclose(result.plan.robot_yaw[0], [0.4, -0.3])
    np.testing.assert_allclose(result.plan.robot_yaw[1], [0.0, 0.0], atol=1e-12)
    assert check_plan(emap, geom, task, result.plan).valid


def test_shipped_model_crosses_a_flat_map(geom):
    """models/dqn (trained by `python -m cqtd.learning.dqn_train`) on the easiest task."""
    planner = DQNPlanner(geom)
    emap = flat_map()
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    result = planner.plan(emap, task, 20.0)
    assert result.success, result.message
    check = check_plan(emap, geom, task, result.plan)
    assert check.valid, check.reasons
    assert 3.8 <= check.path_length_m <= 5.0        # a greedy policy: not always the straightest


# ----------------------------------------------------------------------------- training
def test_td_updates_lower_the_loss():
    torch.manual_seed(0)
    online, target = QNetwork(TINY_MDP, TINY_NET), QNetwork(TINY_MDP, TINY_NET)
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(64, TINY_MDP.patch_cells)
    n, w = 32, TINY_MDP.patch_cells

    def patches():
        return rng.integers(-128, 128, (n, w, w)).astype(np.int8)

    def features():
        return rng.random((n, N_FEATURES)).astype(np.float32)
    buf.add(patches(), features(), rng.integers(0, N_ACTIONS, n),
            rng.normal(size=n).astype(np.float32), patches(), features(),
            (rng.random(n) < 0.2).astype(np.float32))
    assert buf.size == n
    batch = buf.sample(rng, n)
    opt = torch.optim.Adam(online.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = td_loss(online, target, batch, 0.9)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert all(math.isfinite(v) for v in losses)
    assert losses[-1] < 0.3 * losses[0], (losses[0], losses[-1])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One 240-step run: (result, out_dir, run_dir)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("dqn")
    out, run = str(root / "model"), str(root / "run")
    result = train(tiny_config(), out, run, progress=False, command="test")
    return result, out, run


def test_tiny_training_run_writes_a_loadable_model(tiny_run, geom):
    result, out, run = tiny_run
    assert result.env_steps == 240 and result.start_env_steps == 0
    assert result.updates > 0 and result.losses
    assert all(math.isfinite(v) for v in result.losses)
    net, config = load_model(out)
    assert config.mdp == TINY_MDP and config.network == TINY_NET
    assert config.training["env_steps"] == 240
    with open(os.path.join(out, "card.md")) as f:
        card = f.read()
    assert "env steps: 240" in card and "command: `test`" in card and "hardware:" in card
    assert "validation, default terrain" in card
    ev = result.final_eval["default"]
    assert ev["tasks"] == 1 and 0 <= ev["successes"] <= 1
    planner = DQNPlanner(geom, model_dir=out)
    assert isinstance(planner.plan(flat_map(), straight_task((2.0, 4.0), (6.0, 4.0), PSI), 2.0),
                      PlanResult)
    with open(os.path.join(run, "train_log.jsonl")) as f:
        lines = [json.loads(line) for line in f]
    assert [r["env_steps"] for r in lines if "loss" in r] == [40, 80, 120, 160, 200, 240]
    assert "final_validation" in lines[-1]


def test_resume_continues_the_counts(tiny_run, tmp_path):
    result, _, run = tiny_run
    state = torch.load(os.path.join(run, model_folder.STATE_FILE), weights_only=True)
    assert json.loads(state["counters"])["env_steps"] == 240
    # continue a copy of that run to 320 steps
    copy = str(tmp_path / "run")
    shutil.copytree(run, copy)
    more = train(tiny_config(env_steps=320, final_val_maps=0), str(tmp_path / "model"), copy,
                 resume=True, progress=False)
    assert more.start_env_steps == 240 and more.env_steps == 320
    assert more.updates > result.updates and more.episodes >= result.episodes
    with pytest.raises(DQNTrainError, match="another config"):
        train(tiny_config(env_steps=400, gamma=0.9), str(tmp_path / "model"), copy,
              resume=True, progress=False)


def test_cli_refuses_to_overwrite_a_run_and_bad_configs(tiny_run, tmp_path, capsys):
    _, out, run = tiny_run
    assert dqn_train.main(["--out", str(tmp_path / "m"), "--run-dir", run]) == 2
    assert "pass --resume" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"train_seed_limit": 1_000_000}))
    assert dqn_train.main(["--out", str(tmp_path / "m"), "--run-dir", str(tmp_path / "r"),
                           "--config", str(bad)]) == 2
    assert "seeds" in capsys.readouterr().err


def test_training_never_draws_test_seeds():
    with pytest.raises(ValueError, match="seeds"):
        DQNTrainConfig(val_first_seed=999_990)
    with pytest.raises(ValueError, match="seeds"):
        DQNTrainConfig(train_seed_limit=950_000)
    cfg = DQNTrainConfig()
    seeds = dqn_train._val_seeds(cfg, cfg.final_val_maps, False) + \
        dqn_train._val_seeds(cfg, cfg.final_val_maps, True)
    assert len(set(seeds)) == len(seeds) and min(seeds) >= cfg.train_seed_limit
    assert max(seeds) < dqn_train.TEST_SEEDS_FROM
