"""Training of the ``dqn`` baseline (the paper's ref. [12]): deep Q-learning over the MDP of
``cqtd.planning.dqn.mdp`` on generated terrains.

Standard DQN (Mnih et al.) with a Double-DQN target (van Hasselt et al.):
y = r + gamma (1 - done) Q_target(s', argmax_a Q(s', a)), Huber loss on Q(s, a) - y, Adam,
a replay buffer, a target network copied every ``target_update_every`` updates, and
epsilon-greedy exploration decayed linearly. ``n_envs`` episodes run in lockstep on one map
(so one call checks every action of all of them); the map changes every ``map_switch_steps``
lockstep steps. To keep env steps cheap, training checks each action's segment at
``segment_samples`` evenly spaced states (its end included) rather than at the SPEC 5.1
spacing; the planner checks exactly, so its plans stay valid as written. Maps come from
``generate_tasks`` with seeds drawn below ``train_seed_limit`` (seeds >= 1,000,000 are the
benchmark's held-out maps); validation uses the seeds from ``val_first_seed`` on, which
training never draws.

Reward per action: the progress -Delta(d + w_yaw |yaw error| max(0, 1 - d / r_yaw)) toward the
goal (m; the yaw term only near a goal that has a yaw), minus ``time_cost_per_s`` x the
segment's least time under the velocity limits and ``step_cost``; a colliding action (its
segment fails the SPEC 2 checks at those states) leaves the team where it was and costs
``collision_penalty``; reaching the goal (the snap segment of ``snap_to_goal``) ends the
episode with ``goal_bonus``. Curriculum: a share of the episodes (falling from
``short_prob_start`` to ``short_prob_end``) go to a nearer goal, drawn up to a distance growing
from ``short_max_start_m`` to ``short_max_end_m`` over ``curriculum_fraction`` of the run; the
rest are the generator's tasks (either way round). A share ``gentle_map_prob`` of the maps are
smaller and gentler (``gentle_terrain``).

Folders:

    OUT/          the model (``cqtd.planning.dqn.folder``: model.pt, config.json, card.md), written
                  at the end of the run
    RUN/train_state.pt   weights, target, optimiser, counters, RNG states, history
                  (torch.save, loads with weights_only=True), replaced every
                  ``checkpoint_every`` env steps; ``--resume`` continues from it (the replay
                  buffer is not saved: a resumed run refills ``learning_starts`` transitions
                  before it updates again)
    RUN/train_log.jsonl  one line per log interval and per validation

CLI: ``python -m cqtd.learning.dqn_train --out models/dqn [--run-dir OUT/run] [--env-steps N]
[--max-minutes M] [--resume] [--config JSON]``.
"""

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field, ValidationError, model_validator

from cqtd.calibration import TeamGeometry, default_geometry
from cqtd.checking.checker import check_plan
from cqtd.config import StrictModel
from cqtd.io.task_file import Task
from cqtd.learning.model_folder import (MODEL_FILE, RunFolder, capture_rng, mean_or_na,
                                        model_card, restore_rng)
from cqtd.planning.dqn.actions import N_ACTIONS, N_FEATURES
from cqtd.planning.dqn.folder import DQNConfig, save_model
from cqtd.planning.dqn.mdp import (MDPConfig, TeamStates, goal_errors, make_states, observe,
                                   snap_to_goal, successors)
from cqtd.planning.dqn.network import NetworkConfig, QNetwork, patch_tensor
from cqtd.planning.dqn.planner import DQNPlanner
from cqtd.team.constraints import evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.terrain.generator import TerrainConfig, TerrainGenerationError, generate_tasks

#: Settings a resumed run may change (the rest must match the saved state's).
RESUMABLE = frozenset({"env_steps", "checkpoint_every", "log_every", "eval_every", "val_maps",
                       "final_val_maps", "val_budget_s"})
#: Seeds from here on are the benchmark's held-out test maps: training never touches them.
TEST_SEEDS_FROM = 1_000_000


class DQNTrainError(ValueError):
    """A training state that does not fit the config, or an unusable setting."""


class DQNTrainConfig(StrictModel):
    """Training run settings; ``mdp`` and ``network`` go into the model's config.json."""

    mdp: MDPConfig = Field(default_factory=MDPConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    env_steps: int = Field(100_000, ge=1, description="environment steps in all")
    n_envs: int = Field(8, ge=1, le=256, description="episodes run in lockstep on one map")
    map_switch_steps: int = Field(150, ge=1, description="lockstep steps per map")
    tasks_per_map: int = Field(10, ge=1, le=100, description="generator tasks per map")
    gentle_map_prob: float = Field(0.25, ge=0.0, le=1.0, description="share of gentle maps")
    segment_samples: int = Field(2, ge=0, le=64,
                                 description="states checked per action segment in training "
                                 "(cheap); 0 = the exact SPEC 5.1 sampling")
    train_seed_limit: int = Field(900_000, ge=1, le=TEST_SEEDS_FROM,
                                  description="training map seeds are drawn from [0, this)")
    # --- DQN
    buffer_size: int = Field(100_000, ge=1, description="replay transitions kept")
    batch_size: int = Field(64, ge=1, description="transitions per update")
    learning_starts: int = Field(2000, ge=1, description="env steps before the first update")
    train_every: int = Field(4, ge=1, description="env steps per gradient update")
    target_update_every: int = Field(500, ge=1, description="updates between target copies")
    gamma: float = Field(0.98, gt=0.0, lt=1.0, description="discount")
    lr: float = Field(5e-4, gt=0.0, le=1.0, description="Adam learning rate")
    grad_clip: float = Field(10.0, ge=0.0, description="max gradient norm; 0 = off")
    eps_start: float = Field(1.0, ge=0.0, le=1.0, description="exploration at the start")
    eps_end: float = Field(0.05, ge=0.0, le=1.0, description="exploration after the decay")
    eps_fraction: float = Field(0.4, gt=0.0, le=1.0, description="share of the run to decay")
    # --- reward
    progress_per_m: float = Field(1.0, ge=0.0, description="reward per m closer to the goal")
    yaw_per_rad: float = Field(0.5, ge=0.0, description="reward per rad of goal-yaw error cut")
    yaw_radius_m: float = Field(2.0, gt=0.0, description="m, the yaw term fades out beyond")
    time_cost_per_s: float = Field(0.05, ge=0.0, description="cost per s of segment time")
    step_cost: float = Field(0.01, ge=0.0, description="cost per action")
    collision_penalty: float = Field(0.5, ge=0.0, description="cost of a colliding action")
    goal_bonus: float = Field(3.0, ge=0.0, description="reward on reaching the goal")
    # --- episodes and curriculum
    episode_base_steps: int = Field(30, ge=1, description="action cap: base + ratio d/step")
    episode_step_ratio: float = Field(3.0, ge=1.0, description="x the straight-line actions")
    episode_max_steps: int = Field(300, ge=1, description="action cap, at most")
    short_prob_start: float = Field(0.8, ge=0.0, le=1.0, description="share of near goals")
    short_prob_end: float = Field(0.3, ge=0.0, le=1.0, description="... at the end")
    short_min_m: float = Field(1.0, gt=0.0, description="m, near goals at least this far")
    short_max_start_m: float = Field(3.0, gt=0.0, description="m, near goals at most, first")
    short_max_end_m: float = Field(14.0, gt=0.0, description="m, ... after the curriculum")
    curriculum_fraction: float = Field(0.6, gt=0.0, le=1.0, description="share of the run")
    bearing_noise_deg: float = Field(45.0, ge=0.0, le=180.0,
                                     description="deg, near goals around the task's direction")
    # --- bookkeeping
    checkpoint_every: int = Field(10_000, ge=1, description="env steps between saved states")
    log_every: int = Field(2_000, ge=1, description="env steps between log lines")
    eval_every: int = Field(25_000, ge=1, description="env steps between validations")
    val_first_seed: int = Field(900_000, ge=0, lt=TEST_SEEDS_FROM,
                                description="validation map seeds start here")
    val_maps: int = Field(6, ge=0, description="maps per periodic validation (1 task each)")
    final_val_maps: int = Field(30, ge=0, description="maps in the final validation")
    val_budget_s: float = Field(10.0, gt=0.0, description="s, planning budget per task")
    seed: int = Field(0, ge=0, description="seeds maps, tasks, exploration and the weights")

    @model_validator(mode="after")
    def _disjoint_seeds(self) -> "DQNTrainConfig":
        last = self.val_first_seed + max(self.val_maps, self.final_val_maps) * 2
        if self.train_seed_limit > self.val_first_seed or last > TEST_SEEDS_FROM:
            raise ValueError("seeds: training [0, %d) must end before validation [%d, %d), "
                             "which must end before the test maps (%d)"
                             % (self.train_seed_limit, self.val_first_seed, last,
                                TEST_SEEDS_FROM))
        return self


def gentle_terrain() -> TerrainConfig:
    """The gentler, smaller maps mixed into training and validated on separately."""
    return replace(TerrainConfig(), size_m=10.0, hill_amplitude_m=(0.0, 0.3),
                   scenario_mix=(("open", 0.5), ("straddle", 0.25), ("alley", 0.25)),
                   start_goal_distance_m=(3.0, 7.0), rock_count=(0, 3))


# ----------------------------------------------------------------------------- replay


class ReplayBuffer:
    """A ring buffer of transitions (patches as int8, features float32)."""

    def __init__(self, capacity: int, cells: int):
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.patch = np.zeros((capacity, cells, cells), np.int8)
        self.next_patch = np.zeros((capacity, cells, cells), np.int8)
        self.feats = np.zeros((capacity, N_FEATURES), np.float32)
        self.next_feats = np.zeros((capacity, N_FEATURES), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)

    def add(self, patch, feats, action, reward, next_patch, next_feats, done) -> None:
        """Add B transitions (arrays lead with B)."""
        for b in range(len(action)):
            i = self.pos
            self.patch[i], self.feats[i], self.action[i] = patch[b], feats[b], action[b]
            self.reward[i], self.done[i] = reward[b], done[b]
            self.next_patch[i], self.next_feats[i] = next_patch[b], next_feats[b]
            self.pos = (i + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, n: int) -> Dict[str, torch.Tensor]:
        i = rng.integers(0, self.size, size=n)
        return {"patch": patch_tensor(self.patch[i]), "feats": torch.from_numpy(self.feats[i]),
                "action": torch.from_numpy(self.action[i]),
                "reward": torch.from_numpy(self.reward[i]), "done": torch.from_numpy(self.done[i]),
                "next_patch": patch_tensor(self.next_patch[i]),
                "next_feats": torch.from_numpy(self.next_feats[i])}


def td_loss(online: QNetwork, target: QNetwork, batch: Dict[str, torch.Tensor],
            gamma: float) -> torch.Tensor:
    """Huber loss of Q(s, a) against the Double-DQN target (held fixed)."""
    q = online(batch["patch"], batch["feats"]).gather(1, batch["action"][:, None])[:, 0]
    with torch.no_grad():
        best = online(batch["next_patch"], batch["next_feats"]).argmax(dim=1, keepdim=True)
        q_next = target(batch["next_patch"], batch["next_feats"]).gather(1, best)[:, 0]
        y = batch["reward"] + gamma * (1.0 - batch["done"]) * q_next
    return F.smooth_l1_loss(q, y)


# ----------------------------------------------------------------------------- episodes


@dataclass
class _Episode:
    goal: np.ndarray            # [3] x, y, psi or NaN
    max_steps: int
    steps: int = 0
    ret: float = 0.0


class BatchEnv:
    """``n`` episodes in lockstep on one map (see the module docstring)."""

    def __init__(self, emap: ElevationMap, tasks: List[Task], geom: TeamGeometry,
                 cfg: DQNTrainConfig, rng: np.random.Generator):
        self.emap, self.tasks, self.geom, self.cfg, self.rng = emap, tasks, geom, cfg, rng
        self.mdp = cfg.mdp
        self.episodes: List[_Episode] = []
        self.states: Optional[TeamStates] = None

    # -- tasks
    def _pose_valid(self, xy: np.ndarray, psi: np.ndarray, heading: np.ndarray) -> np.ndarray:
        robots = closed_chain_robots(self.emap, self.geom, xy, psi,
                                     iterations=self.mdp.chain_iterations)
        yaw = np.stack([heading, heading], axis=1)
        return evaluate_states(self.emap, self.geom, robots, yaw).valid

    def draw_episode(self, progress: float) -> Tuple[np.ndarray, float, np.ndarray]:
        """A start pose (x, y, psi), its side-by-side heading and a goal [3] on this map."""
        cfg, rng = self.cfg, self.rng
        task = self.tasks[int(rng.integers(len(self.tasks)))]
        start, goal = np.array(task.start), np.array(task.goal)
        if rng.random() < 0.5:                      # the other way round, when valid there
            back = math.atan2(start[1] - goal[1], start[0] - goal[0])
            psi = goal[2] if np.isfinite(goal[2]) else back - 0.5 * math.pi
            if self._pose_valid(goal[None, :2], np.array([psi]),
                                np.array([psi + 0.5 * math.pi]))[0]:
                start, goal = np.array([goal[0], goal[1], psi]), np.array(
                    [start[0], start[1], np.nan if rng.random() < 0.5 else start[2]])
        c = min(1.0, progress / cfg.curriculum_fraction)
        p_short = cfg.short_prob_start + (cfg.short_prob_end - cfg.short_prob_start) * progress
        if rng.random() < p_short:
            near = self._near_goal(start, goal, cfg.short_max_start_m
                                   + c * (cfg.short_max_end_m - cfg.short_max_start_m))
            if near is not None:
                goal = near
        return start, start[2] + 0.5 * math.pi, goal

    def _near_goal(self, start: np.ndarray, goal: np.ndarray, reach: float
                   ) -> Optional[np.ndarray]:
        rng, cfg, n = self.rng, self.cfg, 16
        d = rng.uniform(cfg.short_min_m, max(cfg.short_min_m, reach), size=n)
        bearing = math.atan2(goal[1] - start[1], goal[0] - start[0]) + np.radians(
            rng.uniform(-cfg.bearing_noise_deg, cfg.bearing_noise_deg, size=n))
        xy = start[None, :2] + d[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], 1)
        x0, x1, y0, y1 = self.emap.extent
        inside = ((xy[:, 0] > x0 + 1.0) & (xy[:, 0] < x1 - 1.0) & (xy[:, 1] > y0 + 1.0)
                  & (xy[:, 1] < y1 - 1.0))
        free = rng.random(n) < 0.5
        psi = np.where(free, bearing - 0.5 * math.pi, rng.uniform(-math.pi, math.pi, size=n))
        ok = inside & (self._pose_valid(xy, psi, psi + 0.5 * math.pi)
                       | self._pose_valid(xy, psi, psi))
        if not ok.any():
            return None
        i = int(np.flatnonzero(ok)[0])
        return np.array([xy[i, 0], xy[i, 1], np.nan if free[i] else psi[i]])

    def _new_episode(self, progress: float) -> Tuple[np.ndarray, float, np.ndarray, _Episode]:
        start, h, goal = self.draw_episode(progress)
        d = math.hypot(goal[0] - start[0], goal[1] - start[1])
        cap = min(self.cfg.episode_max_steps, int(self.cfg.episode_base_steps
                                                  + self.cfg.episode_step_ratio * d
                                                  / self.mdp.step_m))
        return start, h, goal, _Episode(goal, cap)

    def reset(self, progress: float, rows: Optional[List[int]] = None) -> None:
        """Start new episodes in ``rows`` (all when None)."""
        n = self.cfg.n_envs
        if rows is None or self.states is None:
            rows = list(range(n))
            self.episodes = [None] * n  # type: ignore[list-item]
            center, psi, heading = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
        else:
            center, psi, heading = (self.states.center.copy(), self.states.psi.copy(),
                                    self.states.heading.copy())
        for r in rows:
            start, h, _, ep = self._new_episode(progress)
            center[r], psi[r], heading[r] = start[:2], start[2], h
            self.episodes[r] = ep
        self.states = make_states(self.emap, self.geom, self.mdp, center, psi, heading)
        self.succ = self._successors(self.states)
        self.obs = observe(self.emap, self.geom, self.mdp, self.states, self.goals,
                           self.succ.valid)

    def _successors(self, states: TeamStates):
        samples = self.cfg.segment_samples or None
        return successors(self.emap, self.geom, self.mdp, states, samples)

    @property
    def goals(self) -> np.ndarray:
        return np.array([ep.goal for ep in self.episodes])

    def _potential(self, states: TeamStates) -> np.ndarray:
        d, err = goal_errors(states, self.goals)
        near = np.clip(1.0 - d / self.cfg.yaw_radius_m, 0.0, 1.0)
        return -self.cfg.progress_per_m * d - self.cfg.yaw_per_rad * np.abs(err) * near

    def step(self, actions: np.ndarray, truncate_all: bool):
        """Apply ``actions`` [n]; returns (transition arrays, finished episodes as
        (return, reached) pairs). The caller resets the finished rows."""
        cfg, succ, states = self.cfg, self.succ, self.states
        n = len(actions)
        rows = np.arange(n)
        valid = succ.valid[rows, actions]
        moved = succ.pick(actions)
        keep = ~valid
        nxt = TeamStates(np.where(keep[:, None], states.center, moved.center),
                         np.where(keep, states.psi, moved.psi),
                         np.where(keep, states.heading, moved.heading),
                         np.where(keep[:, None, None], states.robots_xy, moved.robots_xy))
        reached, at_goal = snap_to_goal(self.emap, self.geom, self.mdp, nxt, self.goals)
        reward = (self._potential(at_goal) - self._potential(states)
                  - cfg.time_cost_per_s * np.where(valid, succ.durations[rows, actions], 0.0)
                  - cfg.step_cost - cfg.collision_penalty * keep + cfg.goal_bonus * reached)
        next_succ = self._successors(nxt)
        next_obs = observe(self.emap, self.geom, self.mdp, nxt, self.goals, next_succ.valid)
        transition = (self.obs[0], self.obs[1], actions, reward.astype(np.float32),
                      next_obs[0], next_obs[1], reached.astype(np.float32))
        finished, rows_done = [], []
        for r, ep in enumerate(self.episodes):
            ep.steps += 1
            ep.ret += float(reward[r])
            if reached[r] or ep.steps >= ep.max_steps or truncate_all:
                finished.append((ep.ret, bool(reached[r])))
                rows_done.append(r)
        self.states, self.succ, self.obs = nxt, next_succ, next_obs
        return transition, finished, rows_done


# ----------------------------------------------------------------------------- validation


def _load_map(seed: int, gentle: bool, n_tasks: int, geom: TeamGeometry):
    """(map, tasks) of a seed, falling back to the default terrain when gentle fails."""
    if gentle:
        try:
            return generate_tasks(seed, gentle_terrain(), n_tasks, geometry=geom)
        except TerrainGenerationError:
            pass
    return generate_tasks(seed, TerrainConfig(), n_tasks, geometry=geom)


def evaluate(net: QNetwork, config: DQNConfig, geom: TeamGeometry, seeds: List[int],
             gentle: bool, budget_s: float) -> Dict[str, Any]:
    """Success of the greedy planner on the first task of each seed's map (checked by
    ``check_plan``): {"tasks", "successes", "success_rate", "path_length_mean_m"}."""
    planner = DQNPlanner(geom, net=net.eval(), model_config=config)
    n, ok, lengths = 0, 0, []
    for seed in seeds:
        try:
            emap, tasks = _load_map(seed, gentle, 1, geom)
        except TerrainGenerationError:
            continue                    # no task on this map: not counted
        n += 1
        result = planner.plan(emap, tasks[0], budget_s)
        check = check_plan(emap, geom, tasks[0], result.plan) if result.success else None
        if check is not None and check.valid:
            ok += 1
            lengths.append(check.path_length_m)
    return {"tasks": n, "successes": ok, "success_rate": ok / n if n else float("nan"),
            "path_length_mean_m": float(np.mean(lengths)) if lengths else float("nan")}


def _val_seeds(cfg: DQNTrainConfig, n: int, gentle: bool) -> List[int]:
    """Validation seeds: the default-terrain ones first, then the gentle ones."""
    first = cfg.val_first_seed + (max(cfg.val_maps, cfg.final_val_maps) if gentle else 0)
    return list(range(first, first + n))


# ----------------------------------------------------------------------------- training


@dataclass
class TrainResult:
    """What a run did (counters include the resumed part)."""

    out_dir: str
    start_env_steps: int
    env_steps: int
    updates: int
    episodes: int
    wall_s: float
    losses: List[float] = field(default_factory=list)       # mean loss per log interval
    evals: List[Dict[str, Any]] = field(default_factory=list)
    final_eval: Dict[str, Any] = field(default_factory=dict)
    stopped_early: bool = False


def _hardware() -> str:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return "%s, %d logical cores (torch threads %d), torch %s, Python %s" % (
        model, os.cpu_count() or 0, torch.get_num_threads(), torch.__version__,
        platform.python_version())


def _rate(ev: Dict[str, Any]) -> str:
    if not ev or not ev.get("tasks"):
        return "not measured"
    return "%d / %d = %.1f %%" % (ev["successes"], ev["tasks"], 100.0 * ev["success_rate"])


def _card(cfg: DQNTrainConfig, result: TrainResult, command: str, params: int, weight_bytes: int
          ) -> str:
    fe = result.final_eval
    model = [
        "parameters: %d; model.pt %d bytes" % (params, weight_bytes),
        "observation: %d x %d height patch at %.2f m (relative to the team, +-%.1f m, "
        "unknown masked) + %d features" % (cfg.mdp.patch_cells, cfg.mdp.patch_cells,
                                           cfg.mdp.patch_resolution_m, cfg.mdp.height_clip_m,
                                           N_FEATURES),
        "actions: step %.2f m, turn %.0f deg, formation switch; conv widths %s, hidden %d, "
        "dueling head" % (cfg.mdp.step_m, cfg.mdp.turn_deg, cfg.network.conv_channels,
                          cfg.network.hidden_dim)]
    run = [
        "command: `%s`" % command,
        "env steps: %d; episodes: %d; gradient updates: %d (batch %d)%s"
        % (result.env_steps, result.episodes, result.updates, cfg.batch_size,
           "; stopped early by the wall-time limit" if result.stopped_early else ""),
        "DQN: Double-DQN target, Huber loss, Adam lr %g, gamma %g, replay %d, target copy "
        "every %d updates, epsilon %.2f -> %.2f over %.0f %% of the run, seed %d"
        % (cfg.lr, cfg.gamma, cfg.buffer_size, cfg.target_update_every, cfg.eps_start,
           cfg.eps_end, 100 * cfg.eps_fraction, cfg.seed),
        "maps: generate_tasks with seeds drawn from [0, %d) (%.0f %% gentle 10 m maps), "
        "%d episodes in lockstep per map, a new map every %d steps"
        % (cfg.train_seed_limit, 100 * cfg.gentle_map_prob, cfg.n_envs, cfg.map_switch_steps),
        "wall time: %.0f s (%.1f min), all runs of it together" % (result.wall_s,
                                                                   result.wall_s / 60.0),
        "hardware: %s" % _hardware()]
    results = [
        "validation, default terrain (seeds %s, first task each, %.0f s budget): %s"
        % (_span(fe.get("default_seeds")), cfg.val_budget_s, _rate(fe.get("default", {}))),
        "validation, gentle terrain (seeds %s): %s" % (_span(fe.get("gentle_seeds")),
                                                       _rate(fe.get("gentle", {}))),
        "flat 8 m map, 4 m straight task: %s" % fe.get("flat", "not measured"),
        "training loss (Huber), mean of the first / last log interval: %s / %s"
        % (mean_or_na(result.losses[:1]), mean_or_na(result.losses[-1:])),
        "the held-out test maps (seeds >= %d) were not used; run the benchmark for them."
        % TEST_SEEDS_FROM]
    return model_card(
        "DQN baseline model card",
        ["Deep Q-network planner `dqn` (paper Table I, ref. [12]): a greedy rollout of Q(s, a)",
         "over the team's payload pose with %d discrete team-frame actions (cqtd.planning.dqn)."
         % N_ACTIONS],
        [("Model", model), ("Training run", run),
         ("Results (measured at the end of training; greedy rollout, checked by check_plan)",
          results)])


def _span(seeds: Optional[List[int]]) -> str:
    return "%d-%d" % (seeds[0], seeds[-1]) if seeds else "none"


def _flat_check(net: QNetwork, config: DQNConfig, geom: TeamGeometry, budget_s: float) -> str:
    """The planner on a flat 8 m map, a 4 m straight task (the tests' sanity case)."""
    x, y = np.meshgrid(np.arange(80) * 0.1 + 0.05, np.arange(80) * 0.1 + 0.05)
    emap = ElevationMap(np.zeros_like(x, dtype=np.float32), 0.1, (0.05, 0.05))
    psi = -0.5 * math.pi
    task = Task(start=(2.0, 4.0, psi), goal=(6.0, 4.0, float("nan")),
                start_headings=(0.0, 0.0))
    r = DQNPlanner(geom, net=net.eval(), model_config=config).plan(emap, task, budget_s)
    if not r.success:
        return "failed (%s)" % r.message
    check = check_plan(emap, geom, task, r.plan)
    return "%s, path %.2f m, %d states" % ("valid" if check.valid else "INVALID",
                                           check.path_length_m, len(r.plan))


def _fixed(config: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in config.items() if k not in RESUMABLE}


def train(cfg: DQNTrainConfig, out_dir: str, run_dir: str, resume: bool = False,
          progress: bool = True, max_minutes: Optional[float] = None, command: str = "",
          geom: Optional[TeamGeometry] = None) -> TrainResult:
    """Train (or resume) up to ``cfg.env_steps`` env steps, or ``max_minutes`` of this run's
    wall time; validate; write the model folder ``out_dir``. Returns what the run did."""
    from tqdm import tqdm

    geom = geom or default_geometry()
    os.makedirs(run_dir, exist_ok=True)
    run = RunFolder(run_dir, DQNTrainError, flag="--run-dir")
    config_json = cfg.model_dump_json(exclude={"env_steps"})
    state = run.load_state() if resume else None
    if state is not None:
        if _fixed(json.loads(state.get("config", "{}"))) != _fixed(json.loads(config_json)):
            raise DQNTrainError("%s: trained with another config (only %s may change); use "
                                "another run dir or start afresh"
                                % (run.state_path, ", ".join(sorted(RESUMABLE))))
    else:
        run.clear_log()

    torch.manual_seed(cfg.seed)
    online = QNetwork(cfg.mdp, cfg.network)
    target = QNetwork(cfg.mdp, cfg.network)
    target.load_state_dict(online.state_dict())
    optimizer = torch.optim.Adam(online.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    counters = {"env_steps": 0, "updates": 0, "episodes": 0, "wall_s": 0.0}
    history: Dict[str, list] = {"losses": [], "evals": [], "successes": [], "returns": []}
    if state is not None:
        online.load_state_dict(state["online"])
        target.load_state_dict(state["target"])
        optimizer.load_state_dict(state["optimizer"])
        restore_rng(state, numpy_rng=rng)
        counters = json.loads(state["counters"])
        history = json.loads(state["history"])
    model_config = DQNConfig(mdp=cfg.mdp, network=cfg.network)
    buffer = ReplayBuffer(min(cfg.buffer_size, cfg.env_steps), cfg.mdp.patch_cells)
    run_t0, wall_before = time.monotonic(), float(counters["wall_s"])
    resumed_at = int(counters["env_steps"])

    def wall() -> float:
        return wall_before + time.monotonic() - run_t0

    def save_state() -> None:
        counters["wall_s"] = wall()
        run.save_state(dict(capture_rng(numpy_rng=rng), online=online.state_dict(),
                            target=target.state_dict(), optimizer=optimizer.state_dict(),
                            counters=json.dumps(counters), history=json.dumps(history),
                            config=config_json))

    log = run.log

    def new_env() -> BatchEnv:
        seed = int(rng.integers(cfg.train_seed_limit))
        gentle = bool(rng.random() < cfg.gentle_map_prob)
        emap, tasks = _load_map(seed, gentle, cfg.tasks_per_map, geom)
        env = BatchEnv(emap, tasks, geom, cfg, rng)
        env.reset(counters["env_steps"] / cfg.env_steps)
        return env

    bar = tqdm(total=cfg.env_steps, initial=counters["env_steps"], unit="step", desc="dqn",
               disable=not progress, mininterval=2.0)
    env = new_env()
    lockstep, since_loss = 0, []  # type: int, List[float]
    next_log = (counters["env_steps"] // cfg.log_every + 1) * cfg.log_every
    next_ckpt = (counters["env_steps"] // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    next_eval = (counters["env_steps"] // cfg.eval_every + 1) * cfg.eval_every
    stopped_early = False
    while counters["env_steps"] < cfg.env_steps:
        if max_minutes is not None and time.monotonic() - run_t0 > 60.0 * max_minutes:
            stopped_early = True
            break
        frac = counters["env_steps"] / cfg.env_steps
        eps = cfg.eps_start + (cfg.eps_end - cfg.eps_start) * min(1.0, frac / cfg.eps_fraction)
        patch, feats = env.obs
        with torch.no_grad():
            greedy = online(patch_tensor(patch), torch.from_numpy(feats)).argmax(dim=1).numpy()
        explore = rng.random(len(greedy)) < eps
        actions = np.where(explore, rng.integers(0, N_ACTIONS, size=len(greedy)), greedy)
        lockstep += 1
        switch = lockstep >= cfg.map_switch_steps
        transition, finished, rows = env.step(actions, switch)
        buffer.add(*transition)
        n = len(actions)
        counters["env_steps"] += n
        bar.update(n)
        for ret, reached in finished:
            counters["episodes"] += 1
            history["returns"] = (history["returns"] + [ret])[-200:]
            history["successes"] = (history["successes"] + [float(reached)])[-200:]
        if switch:
            env, lockstep = new_env(), 0
        elif rows:
            env.reset(counters["env_steps"] / cfg.env_steps, rows)
        if counters["env_steps"] - resumed_at >= cfg.learning_starts and buffer.size >= \
                cfg.batch_size:
            for _ in range(n // cfg.train_every):
                loss = td_loss(online, target, buffer.sample(rng, cfg.batch_size), cfg.gamma)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(online.parameters(), cfg.grad_clip)
                optimizer.step()
                value = float(loss.detach())
                if not math.isfinite(value):
                    raise DQNTrainError("the TD loss is %s after %d updates; lower lr?"
                                        % (value, counters["updates"]))
                since_loss.append(value)
                counters["updates"] += 1
                if counters["updates"] % cfg.target_update_every == 0:
                    target.load_state_dict(online.state_dict())
        steps = counters["env_steps"]
        if steps >= next_log:
            next_log += cfg.log_every
            mean_loss = float(np.mean(since_loss)) if since_loss else float("nan")
            if since_loss:
                history["losses"].append(mean_loss)
            since_loss = []
            succ = float(np.mean(history["successes"])) if history["successes"] else 0.0
            log({"env_steps": steps, "updates": counters["updates"],
                 "episodes": counters["episodes"], "epsilon": eps, "loss": mean_loss,
                 "train_success_200": succ,
                 "train_return_200": float(np.mean(history["returns"] or [0.0])),
                 "wall_s": wall()})
            bar.set_postfix(loss="%.3f" % mean_loss, eps="%.2f" % eps, succ="%.2f" % succ)
        if steps >= next_eval and cfg.val_maps > 0:
            next_eval += cfg.eval_every
            ev = evaluate(online, model_config, geom, _val_seeds(cfg, cfg.val_maps, False), False,
                          cfg.val_budget_s)
            evg = evaluate(online, model_config, geom, _val_seeds(cfg, cfg.val_maps, True), True,
                           cfg.val_budget_s)
            online.train()
            record = {"env_steps": steps, "val_default": ev, "val_gentle": evg}
            history["evals"].append(record)
            log(record)
            bar.write("validation at %d steps: default %s, gentle %s"
                      % (steps, _rate(ev), _rate(evg)))
        if steps >= next_ckpt:
            next_ckpt += cfg.checkpoint_every
            save_state()
    bar.close()
    save_state()

    online.eval()
    final: Dict[str, Any] = {"default_seeds": _val_seeds(cfg, cfg.final_val_maps, False),
                             "gentle_seeds": _val_seeds(cfg, cfg.final_val_maps, True)}
    if cfg.final_val_maps > 0:
        final["default"] = evaluate(online, model_config, geom, final["default_seeds"], False,
                                    cfg.val_budget_s)
        final["gentle"] = evaluate(online, model_config, geom, final["gentle_seeds"], True,
                                   cfg.val_budget_s)
    final["flat"] = _flat_check(online, model_config, geom, cfg.val_budget_s)
    log({"env_steps": counters["env_steps"], "final_validation": final})
    result = TrainResult(out_dir=out_dir, start_env_steps=resumed_at,
                         env_steps=counters["env_steps"],
                         updates=counters["updates"], episodes=counters["episodes"],
                         wall_s=wall(), losses=list(history["losses"]),
                         evals=list(history["evals"]), final_eval=final,
                         stopped_early=stopped_early)
    record = {"settings": json.loads(cfg.model_dump_json(exclude={"mdp", "network"})),
              "env_steps": result.env_steps, "episodes": result.episodes,
              "updates": result.updates, "wall_s": round(result.wall_s, 1),
              "final_validation": final, "command": command}
    model_config = DQNConfig(mdp=cfg.mdp, network=cfg.network, training=record)
    params = sum(p.numel() for p in online.parameters())
    save_model(out_dir, online, model_config, "")
    size = os.path.getsize(os.path.join(out_dir, MODEL_FILE))
    save_model(out_dir, online, model_config, _card(cfg, result, command, params, size))
    return result


# ----------------------------------------------------------------------------- CLI


def main(argv: Optional[List[str]] = None) -> int:
    """``--out DIR [--run-dir DIR] [--env-steps N] [--max-minutes M] [--resume] [--config JSON]
    [--threads T] [--no-progress]``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="cqtd-train-dqn", description="Train the DQN baseline.")
    p.add_argument("--out", required=True, help="model folder to write (e.g. models/dqn)")
    p.add_argument("--run-dir", default="",
                   help="training state and log (default: OUT/run, beside the model it trains; "
                        "never the repository's own folders)")
    p.add_argument("--env-steps", type=int, help="total env steps (default: the config's)")
    p.add_argument("--max-minutes", type=float,
                   help="stop this run after this much wall time, then validate and save")
    p.add_argument("--resume", action="store_true", help="continue from RUN/train_state.pt")
    p.add_argument("--config", help="DQNTrainConfig as JSON (default: the built-in defaults)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        torch.set_num_threads(max(1, args.threads))
        base: Dict[str, Any] = {}
        if args.config:
            with open(args.config) as f:
                base = json.load(f)
        if args.env_steps is not None:
            base["env_steps"] = args.env_steps
        cfg = DQNTrainConfig.model_validate(base)
        args.run_dir = args.run_dir or os.path.join(args.out, "run")
        RunFolder(args.run_dir, DQNTrainError, flag="--run-dir").refuse_overwrite(args.resume)
        command = "python -m cqtd.learning.dqn_train " + " ".join(argv)
        result = train(cfg, args.out, args.run_dir, resume=args.resume,
                       progress=not args.no_progress, max_minutes=args.max_minutes,
                       command=command)
    except (DQNTrainError, ValidationError, OSError, ValueError) as err:
        print("cqtd-train-dqn: error: %s" % " ".join(str(err).split()), file=sys.stderr)
        return 2
    fe = result.final_eval
    print("%s: %d env steps, %d episodes, %.0f s; validation default %s, gentle %s; flat: %s"
          % (result.out_dir, result.env_steps, result.episodes, result.wall_s,
             _rate(fe.get("default", {})), _rate(fe.get("gentle", {})), fe.get("flat")))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
