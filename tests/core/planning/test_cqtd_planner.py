"""The ``cqtd`` diffusion planner: guidance costs, repair, selection, fallback, receding horizon,
and loading errors. A tiny seeded model (untrained) stands in where the test is about the
machinery around the model; the shipped model is exercised by the planner contract test in
test_planners.py and measured by the benchmark."""

import math

import numpy as np
import pytest
import torch

from cqtd.calibration import default_geometry
from cqtd.checking.checker import check_plan
from cqtd.learning.checkpoint import (CheckpointConfig, CheckpointError, ConditionConfig,
                                      load_checkpoint, save_checkpoint)
from cqtd.learning.guidance import CostField, CostWeights, trajectory_cost
from cqtd.learning.model import ModelConfig, TrajectoryDenoiser
from cqtd.learning.normalizer import Normalizer
from cqtd.learning.schedule import ScheduleConfig
from cqtd.learning.trajectory import CHANNEL_NAMES, local_frame, plan_to_channels
from cqtd.planning.astar import AStarPlanner
from cqtd.planning.diffusion import CQTDConfig, CQTDPlanner, _shares, coarse_route
from cqtd.terrain.elevation_map import ElevationMap

from team_maps import build_map, straight_task

GEOM = default_geometry()
PSI = -0.5 * math.pi  # robots side-by-side facing +x: payload axis along -y


def wall_map(size=(8.0, 8.0), gap=None):
    """A 1 m high wall across x = 4 m (with a gap of ``gap`` m at y = 4 m, if given)."""
    def terrain(x, y):
        h = np.zeros_like(x)
        wall = np.abs(x - 4.0) <= 0.2
        if gap is not None:
            wall &= np.abs(y - 4.0) > 0.5 * gap
        h[wall] = 1.0
        return h
    return build_map(size, 0.1, origin=(0.05, 0.05), terrain=terrain)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """An untrained, seeded model with a normaliser fitted to 16 m straight runs."""
    folder = str(tmp_path_factory.mktemp("tiny_cqtd"))
    torch.manual_seed(0)
    mc = ModelConfig(horizon=16, map_size=16, encoder_width=4, map_code_dim=16,
                     pose_embed_dim=16, step_embed_dim=16, down_dims=[16, 32], n_groups=4)
    n = 8
    traj = np.zeros((n, 16, len(CHANNEL_NAMES)), np.float32)
    traj[:, :, 0] = np.linspace(-1.0, 1.0, 16)[None] * np.linspace(2.0, 8.0, n)[:, None]
    traj[:, :, 1] = np.linspace(-8.0, 8.0, 16)[None]
    traj[:, :, 2] = 1.0
    traj[:, :, 4] = 1.0
    traj[:, :, 6] = 1.0
    samples = {"height": np.zeros((n, 2, 16, 16), np.float32), "traj": traj,
               "start": np.zeros((n, 3), np.float32), "goal": np.zeros((n, 4), np.float32)}
    norm = Normalizer.fit(samples, list(CHANNEL_NAMES), "minmax")
    cfg = CheckpointConfig(model=mc, schedule=ScheduleConfig(num_train_steps=20),
                           condition=ConditionConfig(window_m=16.0))
    save_checkpoint(folder, TrajectoryDenoiser(mc), cfg, norm, "tiny test model")
    return folder


def expert_channels(emap, task):
    """The astar plan of ``task`` in the planner's channel layout (L = 64, task frame)."""
    res = AStarPlanner(GEOM).plan(emap, task, 30.0)
    assert res.success
    frame = local_frame(task.start, task.goal)
    return frame, plan_to_channels(frame.plan_to_local(res.plan), 64).astype(np.float64)


# ----------------------------------------------------------------------------- guidance


def test_costs_are_zero_in_the_open_and_high_through_a_wall():
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    frame = local_frame(task.start, task.goal)
    # local frame: x along psi (-y of the map), so the goal lies along local +y
    line = np.zeros((1, 32, len(CHANNEL_NAMES)))
    line[0, :, 1] = np.linspace(0.0, 4.0, 32)
    line[0, :, 2] = 1.0
    line[0, :, 5] = 1.0  # robots face local +y (map +x)
    line[0, :, 7] = 1.0
    x = torch.from_numpy(line).float()
    open_cost = trajectory_cost(x, CostField(build_map((8.0, 8.0), 0.1, (0.05, 0.05)), GEOM),
                                frame)
    wall_cost = trajectory_cost(x, CostField(wall_map(), GEOM), frame)
    assert float(open_cost) == pytest.approx(0.0, abs=1e-6)
    assert float(wall_cost) > 1.0


@pytest.mark.parametrize("rule", ["robot", "payload", "pitch", "turn"])
def test_each_rule_costs_in_proportion_to_its_weight(rule):
    emap = rock_map()
    field = CostField(emap, GEOM)
    frame = local_frame((2.6, 3.1, 0.7), (5.0, 5.0, 0.0))
    rng = np.random.default_rng(5)
    x = np.zeros((3, 16, len(CHANNEL_NAMES)))
    x[..., 0] = np.linspace(0.0, 2.5, 16) + rng.normal(0.0, 0.2, (3, 16))
    x[..., 1] = rng.normal(0.0, 0.4, (3, 16))
    for pair in (2, 4, 6):
        a = rng.normal(0.0, 0.8, (3, 16))
        x[..., pair], x[..., pair + 1] = np.cos(a), np.sin(a)
    x = torch.from_numpy(x)
    off = dict(robot=0.0, payload=0.0, pitch=0.0, turn=0.0)
    one = trajectory_cost(x, field, frame, CostWeights(**dict(off, **{rule: 1.0})))
    three = trajectory_cost(x, field, frame, CostWeights(**dict(off, **{rule: 3.0})))
    assert float(one.max()) > 0.0
    np.testing.assert_allclose(three.numpy(), 3.0 * one.numpy(), rtol=1e-9)
    assert float(trajectory_cost(x, field, frame, CostWeights(**off)).abs().max()) == 0.0
    with pytest.raises(ValueError, match=rule):
        CostWeights(**{rule: -1.0})


def test_cost_field_blocks_unknown_and_off_map_cells():
    elev = np.zeros((40, 40), np.float32)
    elev[:, 30:] = np.nan
    field = CostField(build_map((4.0, 4.0), 0.1, (0.05, 0.05)), GEOM)
    known = CostField(ElevationMap(elev, 0.1, (0.05, 0.05)), GEOM)
    points = torch.tensor([[1.0, 2.0], [3.5, 2.0], [-0.5, 2.0]])  # map frame
    clear = known.sample_points(known.robot_clearance, points)[0]
    assert float(clear[0]) > 1.0          # well inside the known part
    assert float(clear[1]) < 0.05         # unknown cells block
    assert float(field.sample_points(field.robot_clearance, points)[0, 2]) < 0.05  # off the map


def test_cost_is_the_same_in_any_task_frame():
    """One trajectory, expressed in a turned and shifted task frame or in the map frame,
    costs the same (float64): the frame's transform and the fields' grid agree."""
    emap = rock_map()
    field = CostField(emap, GEOM)
    rng = np.random.default_rng(3)
    turned = local_frame((2.6, 3.1, 0.7), (5.0, 5.0, 0.0))
    identity = local_frame((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    local = np.zeros((4, 16, len(CHANNEL_NAMES)))
    local[..., 0] = np.linspace(0.0, 2.5, 16) + rng.normal(0.0, 0.2, (4, 16))
    local[..., 1] = rng.normal(0.0, 0.4, (4, 16))
    for pair, angle in ((2, 0.3), (4, 1.2), (6, -0.4)):
        a = angle + rng.normal(0.0, 0.5, (4, 16))
        local[..., pair], local[..., pair + 1] = np.cos(a), np.sin(a)
    in_turned = trajectory_cost(torch.from_numpy(local), field, turned)
    in_map = trajectory_cost(torch.from_numpy(turned.to_map(local)), field, identity)
    assert float(in_map.max()) > 1.0   # some of them run over the rock
    np.testing.assert_allclose(in_turned.numpy(), in_map.numpy(), rtol=1e-9)


def rock_map():
    """A 0.8 m high rock of radius 0.6 m at (4, 4)."""
    def terrain(x, y):
        h = np.zeros_like(x)
        h[np.hypot(x - 4.0, y - 4.0) <= 0.6] = 0.8
        return h
    return build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=terrain)


def test_repair_pushes_a_run_off_a_rock_and_makes_it_valid(tiny_model):
    emap = rock_map()
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    frame, raw = expert_channels(emap, task)   # astar's detour around the rock
    noisy = raw.copy()
    noisy[:, 0] *= 0.7                         # the detour pulled 30 % back onto the rock
    planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, repair_rounds=1))
    field = CostField(emap, GEOM)
    before = planner._decode(emap, frame, noisy[None])[0]
    assert not check_plan(emap, GEOM, task, before).valid
    (fixed,) = list(planner._repair(field, frame, noisy[None], False))
    after = planner._decode(emap, frame, fixed)[0]
    check = check_plan(emap, GEOM, task, after)
    assert check.valid, check.reasons
    c0 = float(trajectory_cost(torch.from_numpy(noisy[None]).float(), field, frame))
    c1 = float(trajectory_cost(torch.from_numpy(fixed).float(), field, frame))
    assert c1 < 0.2 * c0
    # in shares: the same steps, the batch handed out after each share of them
    rounds = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, repair_rounds=4))
    steps = list(rounds._repair(field, frame, noisy[None], False))
    assert len(steps) == 4
    np.testing.assert_allclose(steps[-1], fixed, atol=1e-6)
    costs = [float(trajectory_cost(torch.from_numpy(x).float(), field, frame)) for x in steps]
    assert costs[0] < c0 and costs[-1] < 0.2 * c0


@pytest.mark.parametrize("n, rounds, sizes", [(8, 1, [8]), (8, 2, [4, 4]), (7, 2, [4, 3]),
                                              (2, 4, [1, 1]), (40, 3, [14, 13, 13])])
def test_shares(n, rounds, sizes):
    assert _shares(n, rounds) == sizes


# ----------------------------------------------------------------------------- planning


def test_selection_returns_the_shortest_valid_candidate(tiny_model):
    emap = build_map((8.0, 8.0), 0.1, (0.05, 0.05))
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    frame, raw = expert_channels(emap, task)
    detour = raw.copy()
    detour[1:-1, 0] += 0.6 * np.sin(np.linspace(0.0, math.pi, 64))[1:-1]
    planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model))
    plans = planner._decode(emap, frame, np.stack([detour, raw]))
    best, clean, roomy = planner._best_valid(emap, task, plans)
    assert clean == 2 and roomy  # open ground: room for the margin too
    assert best is plans[1]


def test_no_valid_sample_falls_back_to_astar_and_says_so(tiny_model):
    emap = wall_map(gap=2.0)
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, repair_candidates=0,
                                           route_candidate=False))
    res = planner.plan(emap, task, 30.0)
    # an untrained model draws noise: nothing it samples crosses the gate validly
    assert res.success and res.info["fallback"] == "astar" and res.info["source"] == "astar"
    assert check_plan(emap, GEOM, task, res.plan).valid
    assert "astar fallback" in res.message


def test_the_fallback_plans_with_the_margin_first(tiny_model):
    emap = wall_map(gap=2.0)
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    cfg = CQTDConfig(model_dir=tiny_model, repair_candidates=0, route_candidate=False)
    res = CQTDPlanner(GEOM, cfg).plan(emap, task, 30.0)
    assert res.success and res.info["source"] == "astar" and res.info["fallback_margin"]
    # valid for the true team, and with room for tracking error around it
    assert check_plan(emap, GEOM, task, res.plan).valid
    assert res.info["fallback_margin_m"] == cfg.fallback_margins_m[0] == 0.10
    assert check_plan(emap, GEOM.widened(0.10), task, res.plan).valid
    # without margins the search is the plain astar's
    plain = CQTDPlanner(GEOM, cfg.model_copy(update={"fallback_margins_m": []})).plan(
        emap, task, 30.0)
    assert plain.success and plain.info["fallback_margin"] is False
    assert plain.info["fallback_margin_m"] == 0.0


def test_the_fallback_tries_smaller_margins_in_turn(tiny_model):
    """A 0.6 m gap: the team passes in line; widened by 0.5 m (robots 0.8 m wide) it cannot,
    widened by 0.1 m it can: the second margin's plan is returned."""
    emap = wall_map(gap=0.6)
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    cfg = CQTDConfig(model_dir=tiny_model, repair_candidates=0, route_candidate=False,
                     fallback_margins_m=[0.1, 0.5], fallback_margin_share=0.9)
    res = CQTDPlanner(GEOM, cfg).plan(emap, task, 60.0)
    assert res.success and res.info["source"] == "astar", res.message
    assert res.info["fallback_margin"] and res.info["fallback_margin_m"] == 0.1
    assert check_plan(emap, GEOM.widened(0.1), task, res.plan).valid
    assert not check_plan(emap, GEOM.widened(0.5), task, res.plan).valid
    # the largest margin goes first, whatever the order given
    wide = CQTDPlanner(GEOM, cfg.model_copy(update={"fallback_margins_m": [0.05, 0.2]})).plan(
        wall_map(gap=2.0), task, 60.0)
    assert wide.success and wide.info["fallback_margin_m"] == 0.2
    with pytest.raises(ValueError, match="fallback margins"):
        CQTDConfig(fallback_margins_m=[0.1, -0.05])


def test_the_coarse_route_is_a_candidate_and_named_when_it_wins(tiny_model):
    emap = build_map((8.0, 8.0), 0.1, (0.05, 0.05))
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, fallback="none"))
    res = planner.plan(emap, task, 10.0)
    # the straight route is valid with the margin: it is checked first and nothing is sampled
    assert res.success and res.info["source"] == "route" and res.info.get("sampled", 0) == 0
    check = check_plan(emap, GEOM, task, res.plan)
    assert check.valid and check.path_length_m < 4.2
    # a wall in the way: the route is not valid, the samples are drawn
    walled = planner.plan(wall_map(), task, 10.0)
    assert walled.info["sampled"] == planner.config.candidates


def test_a_plan_without_the_margin_is_repaired_for_it_and_kept_when_that_fails(tiny_model):
    """A corridor the team fits but the team widened by 0.5 m does not: the route is valid
    without the margin. With ``repair_for_margin`` the repair runs; it wins only with the
    margin, otherwise the valid plan found before stays."""
    def corridor(x, y):
        return np.where(np.abs(y - 4.0) >= 1.1, 1.0, 0.0)
    emap = build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05), terrain=corridor)
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    wide = GEOM.widened(0.5)
    results = {}
    for repair in (False, True):
        planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, fallback="none",
                                               margin_m=0.5, repair_for_margin=repair))
        results[repair] = planner.plan(emap, task, 10.0)
    without = results[False]
    assert without.success and without.info["source"] in ("route", "sample")
    assert "clean_repairs" not in without.info  # valid: no repair without the flag
    assert not check_plan(emap, wide, task, without.plan).valid
    with_ = results[True]
    assert with_.success and "clean_repairs" in with_.info
    if with_.info["source"] == "repair":
        assert check_plan(emap, wide, task, with_.plan).valid
    else:
        assert with_.info["source"] == without.info["source"]
        np.testing.assert_array_equal(with_.plan.robots_xy, without.plan.robots_xy)


def test_without_fallback_a_failure_is_reported_not_raised(tiny_model):
    emap = wall_map()  # no gap: nothing crosses
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, fallback="none",
                                           repair_iters=5))
    res = planner.plan(emap, task, 5.0)
    assert not res.success and res.plan is None and "no valid candidate" in res.message
    assert "fallback" not in res.info


def test_sampling_is_seeded_per_task(tiny_model):
    """The same task draws the same samples in two planners; another task index draws others
    (the samples themselves compared, whether or not any is valid)."""
    import dataclasses

    emap = build_map((8.0, 8.0), 0.1, (0.05, 0.05))
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    cfg = CQTDConfig(model_dir=tiny_model, fallback="none", repair_candidates=0,
                     route_candidate=False)
    draws = []

    def recording(planner):
        sample = planner._sample

        def wrapped(*args, **kw):
            raw = sample(*args, **kw)
            draws.append(raw.copy())
            return raw
        planner._sample = wrapped
        return planner

    a, b = recording(CQTDPlanner(GEOM, cfg)), recording(CQTDPlanner(GEOM, cfg))
    ra, rb = a.plan(emap, task, 5.0), b.plan(emap, task, 5.0)
    a.plan(emap, dataclasses.replace(task, index=task.index + 1), 5.0)
    assert len(draws) == 3 and draws[0].shape[0] == cfg.candidates
    np.testing.assert_array_equal(draws[0], draws[1])
    assert not np.allclose(draws[0], draws[2])
    assert ra.success == rb.success and ra.info == rb.info


@pytest.mark.parametrize("onednn", [False, True])
def test_the_convolution_kernels_change_only_rounding_and_torch_keeps_its_setting(
        tiny_model, onednn):
    emap = build_map((8.0, 8.0), 0.1, (0.05, 0.05))
    task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
    field = CostField(emap, GEOM)
    frame = local_frame(np.array(task.start[:3]), task.goal)
    headings = np.array(task.start_headings)

    def draw(use):
        planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, onednn=use))
        return planner._sample(emap, field, frame, headings, True,
                               torch.Generator().manual_seed(3), None)

    before = torch.backends.mkldnn.enabled
    try:
        torch.backends.mkldnn.enabled = not onednn  # the opposite of the planner's choice
        theirs = draw(not onednn)
        ours = draw(onednn)
        assert torch.backends.mkldnn.enabled == (not onednn)
    finally:
        torch.backends.mkldnn.enabled = before
    assert np.isfinite(ours).all()
    np.testing.assert_allclose(ours, theirs, atol=1e-4)


# ----------------------------------------------------------------------------- receding horizon


def test_coarse_route_goes_through_the_gate():
    emap = wall_map(size=(8.0, 8.0), gap=1.6)
    route = coarse_route(CostField(emap, GEOM), np.array([2.0, 1.5]), np.array([6.0, 1.5]), 0.4)
    crossing = [p for p in route if abs(p[0] - 4.0) < 0.3]
    assert crossing and all(abs(p[1] - 4.0) < 1.0 for p in crossing)


def test_far_goals_are_split_into_legs_within_reach(tiny_model):
    emap = build_map((40.0, 8.0), 0.1, (0.05, 0.05))
    task = straight_task((2.0, 4.0), (38.0, 4.0), PSI)
    planner = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model))
    legs = planner._subgoals(emap, CostField(emap, GEOM), task)
    reach = planner.config.reach_fraction * planner.window_m
    points = [np.array(task.start[:2])] + [g[:2] for g, _ in legs]
    assert len(legs) >= 3
    assert all(np.hypot(*(b - a)) <= reach + 1e-6 for a, b in zip(points[:-1], points[1:]))
    assert not any(has for _, has in legs[:-1])     # sub-goals leave the yaw free
    np.testing.assert_allclose(legs[-1][0][:2], task.goal[:2])


# ----------------------------------------------------------------------------- loading


def test_missing_model_folder_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint folder"):
        CQTDPlanner(GEOM, CQTDConfig(model_dir=str(tmp_path / "nothing")))


def test_model_without_position_channels_is_refused(tiny_model, tmp_path):
    ck = load_checkpoint(tiny_model)
    bad = ck.config.model.model_copy(update={"channel_names": ["a", "b", "c", "d", "e", "f",
                                                               "g", "h"]})
    with pytest.raises(ValueError, match="lack"):
        CQTDPlanner(GEOM, checkpoint=type(ck)(ck.folder, ck.config.model_copy(
            update={"model": bad}), ck.model, ck.schedule, ck.normalizer, ck.card))


# ------------------------------------------------------------- the search beside the model
def test_the_parallel_search_wins_where_the_model_has_nothing(tiny_model):
    """search: parallel. Through a gate the untrained model samples nothing valid: the search,
    started with the call in its own process, answers with the margin; on open ground the
    route wins at once and the search still running is killed (a fresh worker is started),
    and the next call is answered as usual."""
    cfg = CQTDConfig(model_dir=tiny_model, repair_candidates=0, route_candidate=False,
                     search="parallel")
    planner = CQTDPlanner(GEOM, cfg)
    try:
        task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
        gate = planner.plan(wall_map(gap=2.0), task, 30.0)
        assert gate.success and gate.info["search"] == "parallel", gate.message
        assert gate.info["source"] == "astar" and gate.info["fallback_margin"]
        assert check_plan(wall_map(gap=2.0), GEOM.widened(0.10), task, gate.plan).valid
        # the same plan as the search run in this process after the model
        after = CQTDPlanner(GEOM, cfg.model_copy(update={"search": "after"})).plan(
            wall_map(gap=2.0), task, 30.0)
        assert after.info["search"] == "after" and after.info["source"] == "astar"
        np.testing.assert_allclose(gate.plan.robots_xy, after.plan.robots_xy)

        planner.config = cfg.model_copy(update={"route_candidate": True})
        open_ground = build_map((8.0, 8.0), 0.1, (0.05, 0.05))
        won = planner.plan(open_ground, task, 30.0)
        assert won.success and won.info["source"] == "route" and "fallback" not in won.info
        planner.config = cfg
        again = planner.plan(wall_map(gap=2.0), task, 30.0)   # after the search was cut off
        assert again.success and again.info["source"] == "astar", again.message
    finally:
        planner.close()


def test_the_search_mode_is_chosen_by_the_cores_and_off_without_fallback(tiny_model,
                                                                         monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    p = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model))
    assert p._search_worker is None and p.plan(wall_map(gap=2.0), straight_task(
        (2.0, 4.0), (6.0, 4.0), PSI), 30.0).info["search"] == "after"
    monkeypatch.setattr("os.cpu_count", lambda: 8)
    p = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model, fallback="none"))
    assert p._search_worker is None
    p = CQTDPlanner(GEOM, CQTDConfig(model_dir=tiny_model))
    try:
        assert p._search_worker is not None
    finally:
        p.close()
    with pytest.raises(ValueError):
        CQTDConfig(search="sometimes")


def test_the_parallel_search_runs_inside_the_planner_nodes_worker_too(tiny_model):
    """The planner node runs cqtd in a ProcessPlanner worker: the search's own worker is a
    process started from that one (not daemonic, so allowed), and it answers there."""
    from cqtd.planning.worker import ProcessPlanner

    settings = {"model_dir": tiny_model, "repair_candidates": 0, "route_candidate": False,
                "search": "parallel"}
    with ProcessPlanner("cqtd", GEOM, settings, nice=0) as planner:
        task = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
        res = planner.plan(wall_map(gap=2.0), task, 30.0)
    assert res.success and res.info["search"] == "parallel", res.message
    assert res.info["source"] == "astar" and res.info["fallback_margin"]
