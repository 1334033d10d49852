"""``dqn``: the learned baseline of Table I -- a deep Q-network over the team's payload pose
(the paper's ref. [12], deep Q-learning for cooperative object transport).

The MDP (shared by training, ``cqtd.learning.dqn_train``, and planning):

* **State**: the payload pose (x, y, psi) (m, m, rad; psi directed from robot 1's mount to
  robot 2's) and the robots' common heading h (rad). The robots stand where the closed chain
  puts them (``closed_chain_robots``); h - psi is pi/2 (mod pi) side-by-side or 0 (mod pi) in
  line. Headings are kept unwrapped, so consecutive states turn along the shorter arc.
* **Actions** (``Action``), in the team frame of h (forward f = (cos h, sin h), left
  l = (-sin h, cos h)): ``step_m`` forward / back / left / right / diagonally forward, turn the
  payload +-``turn_deg`` about its centre (headings turn along), forward arcs (both at once),
  and a formation switch (both robots turn 90 deg in place). Every action is one straight
  SPEC 5.1 segment, checked with ``check_segments`` -- the plan checker's own rule.
* **Observation**: an egocentric height patch (``patch_cells`` x ``patch_cells`` points,
  ``patch_resolution_m`` apart, centred on the payload, rows along l, columns along f) of the
  terrain relative to the team's height, clipped to +-``height_clip_m`` and quantised to int8
  (-128 = unknown or off the map); and ``N_FEATURES`` floats: the goal's bearing and distance
  in the team frame, its yaw error when it has one, h - psi, and which actions are valid now.
* **Goal**: within ``snap_radius_m`` (and ``snap_yaw_deg`` of a goal yaw) a last segment onto
  the exact goal pose is tried; when it is valid the episode ends at the goal.

Planning is a greedy rollout of the Q-network: at each state the colliding actions are masked
out (the exact segment check; the network was trained without the mask, a collision costing a
penalty) and so are the actions leading back to a visited state (a loop guard on a
``visit_xy_m`` / ``visit_yaw_deg`` grid); it stops at the goal, at a dead end, after
``max_steps`` or at the time budget. The path is timed by ``parametrise`` (the robots'
anisotropic limits) and success is claimed only when ``check_plan`` accepts it.

The model is a folder a person can read (``<repo>/models/dqn`` by default, or
``$CQTD_MODELS_DIR/dqn``):

    model.pt      the Q-network's state_dict (torch.save; loaded with weights_only=True)
    config.json   format tag ``cqtd-dqn/1``, the MDP (``MDPConfig``), the network
                  (``NetworkConfig``) and a record of the training settings and results
    card.md       the model card: training run, hardware, measured validation success

Every problem loading it is a ``DQNModelError`` naming the file.
"""

import math
import os
import time
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Callable, Dict, List, Optional, Set, Tuple

import numpy as np
import torch
import torch.nn as nn
from pydantic import Field, model_validator

from cqtd.angles import angle_diff, wrap_angle
from cqtd.calibration import TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.config import StrictModel
from cqtd.io.task_file import Task
from cqtd.learning import model_folder
from cqtd.planning.base import Plan, PlanResult, PlanningFailure, timed_plan
from cqtd.team.constraints import (check_segments, describe_start, evaluate_states,
                                   interpolate_segments)
from cqtd.team.kinematics import closed_chain_robots
from cqtd.team.timing import parametrise, segment_min_times
from cqtd.terrain.elevation_map import ElevationMap

#: The folder layout version this code writes and reads.
FORMAT = "cqtd-dqn/1"


class DQNModelError(ValueError):
    """A DQN model folder that is missing, incomplete, corrupt or incompatible."""


class Action(IntEnum):
    """The discrete actions, in the team frame of the robots' heading h."""

    FORWARD = 0
    BACK = 1
    LEFT = 2
    RIGHT = 3
    FORWARD_LEFT = 4
    FORWARD_RIGHT = 5
    TURN_LEFT = 6      # payload psi and h + turn, centre fixed
    TURN_RIGHT = 7
    ARC_LEFT = 8       # forward and turn left in one segment
    ARC_RIGHT = 9
    SWITCH = 10        # both robots turn 90 deg in place (side-by-side <-> in line)


N_ACTIONS = len(Action)
_S = math.sqrt(0.5)
#: Per action: (forward, left) translation in step_m, payload turn in turn_deg units.
_MOVES = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (_S, _S, 0), (_S, -_S, 0),
                   (0, 0, 1), (0, 0, -1), (1, 0, 1), (1, 0, -1), (0, 0, 0)], dtype=np.float64)
#: Features: bearing (2), distance (2), goal offset (2), goal yaw (3), h - psi (2), mask (K).
N_FEATURES = 11 + N_ACTIONS


class MDPConfig(StrictModel):
    """The MDP's actions and observation (stored in config.json; training and planning share it)."""

    step_m: float = Field(0.25, gt=0.0, le=1.0, description="m, translation per action")
    turn_deg: float = Field(10.0, gt=0.0, le=20.0,
                            description="deg, payload turn per action (SPEC 5.1: <= ~20)")
    patch_cells: int = Field(24, ge=8, le=128, description="W, patch points per side (mult. of 8)")
    patch_resolution_m: float = Field(0.2, gt=0.0, le=1.0, description="m between patch points")
    height_clip_m: float = Field(1.0, gt=0.0, le=5.0, description="m, +- relative height kept")
    goal_near_m: float = Field(2.0, gt=0.0, description="m, scale of the near-goal features")
    goal_far_m: float = Field(8.0, gt=0.0, description="m, scale of the far-goal distance")
    snap_radius_m: float = Field(0.3, gt=0.0, le=1.0,
                                 description="m, try the last segment onto the goal within this")
    snap_yaw_deg: float = Field(15.0, gt=0.0, le=20.0,
                                description="deg, and within this of a goal yaw")
    chain_iterations: int = Field(3, ge=1, le=20,
                                  description="fixed-point steps of the closed-chain span")

    @model_validator(mode="after")
    def _whole_patch(self) -> "MDPConfig":
        if self.patch_cells % 8:
            raise ValueError("patch_cells %d must be a multiple of 8 (stride-2 convs)"
                             % self.patch_cells)
        return self


class NetworkConfig(StrictModel):
    """The Q-network's architecture (stored in config.json)."""

    conv_channels: List[int] = Field(default_factory=lambda: [16, 32, 32], min_length=1,
                                     max_length=4, description="stride-2 3x3 conv widths")
    feature_dim: int = Field(64, ge=1, le=1024, description="embedding of the features")
    hidden_dim: int = Field(256, ge=1, le=4096, description="hidden layer of the heads")


class DQNConfig(StrictModel):
    """config.json of a DQN model folder."""

    format: str = Field(FORMAT, description="layout version, " + FORMAT)
    mdp: MDPConfig = Field(default_factory=MDPConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    training: Dict[str, Any] = Field(default_factory=dict,
                                     description="record of the training settings and results")


# ----------------------------------------------------------------------------- network


class QNetwork(nn.Module):
    """Q(s, .) for a batch of observations: a small CNN over the height patch, an MLP over the
    features, joined into a dueling head (Q = V + A - mean A).

    Inputs: ``patch`` (B, 2, W, W) float (relative height / height_clip, unknown mask) and
    ``features`` (B, N_FEATURES) float. Output: (B, N_ACTIONS) Q-values.
    """

    def __init__(self, mdp: MDPConfig, net: NetworkConfig):
        super().__init__()
        layers: List[nn.Module] = []
        width, side = 2, mdp.patch_cells
        for c in net.conv_channels:
            layers += [nn.Conv2d(width, c, 3, stride=2, padding=1), nn.ReLU()]
            width, side = c, (side + 1) // 2
        self.conv = nn.Sequential(*layers, nn.Flatten())
        self.features = nn.Sequential(nn.Linear(N_FEATURES, net.feature_dim), nn.ReLU())
        joined = width * side * side + net.feature_dim
        self.value = nn.Sequential(nn.Linear(joined, net.hidden_dim), nn.ReLU(),
                                   nn.Linear(net.hidden_dim, 1))
        self.advantage = nn.Sequential(nn.Linear(joined, net.hidden_dim), nn.ReLU(),
                                       nn.Linear(net.hidden_dim, N_ACTIONS))

    def forward(self, patch: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        z = torch.cat([self.conv(patch), self.features(features)], dim=1)
        a = self.advantage(z)
        return self.value(z) + a - a.mean(dim=1, keepdim=True)


def patch_tensor(patch: np.ndarray) -> torch.Tensor:
    """The network's (B, 2, W, W) float input from int8 patches (B, W, W) (-128 = unknown)."""
    q = torch.from_numpy(np.ascontiguousarray(patch)).float()
    unknown = (q == -128.0).float()
    return torch.stack([q * (1.0 - unknown) / 127.0, unknown], dim=1)


# ----------------------------------------------------------------------------- the MDP


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class TeamStates:
    """E MDP states on one map.

    Attributes:
        center: [E, 2] payload centre (x, y), m.
        psi: [E] payload yaw, rad (unwrapped).
        heading: [E] both robots' heading h, rad (unwrapped).
        robots_xy: [E, 2, 2] robots' (x, y) on the closed chain, m.
    """

    center: np.ndarray
    psi: np.ndarray
    heading: np.ndarray
    robots_xy: np.ndarray

    def __len__(self) -> int:
        return len(self.psi)

    def take(self, index) -> "TeamStates":
        return TeamStates(self.center[index], self.psi[index], self.heading[index],
                          self.robots_xy[index])

    @property
    def robot_yaw(self) -> np.ndarray:
        """[E, 2] both robots' headings, rad."""
        return np.repeat(self.heading[:, None], 2, axis=1)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class Successors:
    """Every action from E states: ``states`` holds E x K states (row e * K + k),
    ``violations`` [E, K] the ``check_segments`` bit masks (0 = valid), ``durations`` [E, K]
    the segments' least times under the velocity limits, s."""

    states: TeamStates
    violations: np.ndarray
    durations: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.violations == 0

    def pick(self, actions: np.ndarray) -> TeamStates:
        """The successor of each of the E states under ``actions`` [E]."""
        e = len(actions)
        return self.states.take(np.arange(e) * N_ACTIONS + np.asarray(actions))


def make_states(emap: ElevationMap, geom: TeamGeometry, mdp: MDPConfig, center: np.ndarray,
                psi: np.ndarray, heading: np.ndarray) -> TeamStates:
    """States for payload poses ``center`` [E, 2], ``psi`` [E] and headings ``heading`` [E]."""
    center = np.asarray(center, dtype=np.float64).reshape(-1, 2)
    psi = np.asarray(psi, dtype=np.float64).reshape(-1)
    heading = np.asarray(heading, dtype=np.float64).reshape(-1)
    xy = closed_chain_robots(emap, geom, center, psi, iterations=mdp.chain_iterations)
    return TeamStates(center, psi, heading, xy)


def _in_line(states: TeamStates) -> np.ndarray:
    return np.abs(np.sin(states.heading - states.psi)) < 0.5


def successors(emap: ElevationMap, geom: TeamGeometry, mdp: MDPConfig, states: TeamStates,
               samples: Optional[int] = None) -> Successors:
    """Apply every action to every state and check the segments: exactly as SPEC 5.1 says
    (``check_segments``) when ``samples`` is None, else -- cheaper, for training only -- at
    ``samples`` evenly spaced states along each segment (its end included)."""
    e, k = len(states), N_ACTIONS
    h = states.heading[:, None]
    f = np.stack([np.cos(h), np.sin(h)], axis=-1)           # [E, 1, 2]
    left = np.stack([-np.sin(h), np.cos(h)], axis=-1)
    fwd, lat, turn = (_MOVES[None, :, i] for i in range(3))  # [1, K]
    center = states.center[:, None, :] + mdp.step_m * (fwd[..., None] * f + lat[..., None] * left)
    dpsi = math.radians(mdp.turn_deg) * turn
    psi = states.psi[:, None] + dpsi
    switch = np.where(_in_line(states), 0.5 * math.pi, -0.5 * math.pi)
    dh = np.repeat(dpsi, e, axis=0)
    dh[:, Action.SWITCH] = switch
    heading = h + dh
    xy1 = closed_chain_robots(emap, geom, center.reshape(-1, 2), psi.reshape(-1),
                              iterations=mdp.chain_iterations).reshape(e, k, 2, 2)
    xy1[:, Action.SWITCH] = states.robots_xy            # turning in place: exactly where it was
    xy0 = np.repeat(states.robots_xy, k, axis=0)
    yaw0 = np.repeat(states.robot_yaw, k, axis=0)
    yaw1 = np.repeat(heading.reshape(-1, 1), 2, axis=1)
    xy1 = xy1.reshape(-1, 2, 2)
    if samples is None:
        masks = check_segments(emap, geom, xy0, yaw0, xy1, yaw1).violations
    else:
        seg, xy_s, yaw_s = interpolate_segments(xy0, yaw0, xy1, yaw1,
                                                np.full(len(xy0), samples, dtype=np.int64))
        masks = np.zeros(len(xy0), dtype=np.int64)
        np.bitwise_or.at(masks, seg, evaluate_states(emap, geom, xy_s, yaw_s).violations)
    masks = masks.reshape(e, k)
    tau = segment_min_times(xy0, yaw0, xy1, yaw1, geom.velocity_limits).reshape(e, k)
    nxt = TeamStates(center.reshape(-1, 2), np.broadcast_to(psi, (e, k)).reshape(-1).copy(),
                     heading.reshape(-1), xy1)
    return Successors(nxt, masks, tau)


def goal_errors(states: TeamStates, goals: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Distance [E] (m) from each payload centre to its goal ``goals`` [E, 3] (x, y, psi or
    NaN), and the signed yaw error goal - psi [E] (rad; 0 where the goal has no yaw)."""
    d = np.hypot(goals[:, 0] - states.center[:, 0], goals[:, 1] - states.center[:, 1])
    has_yaw = np.isfinite(goals[:, 2])
    err = np.where(has_yaw, angle_diff(np.where(has_yaw, goals[:, 2], 0.0), states.psi), 0.0)
    return d, err


def observe(emap: ElevationMap, geom: TeamGeometry, mdp: MDPConfig, states: TeamStates,
            goals: np.ndarray, valid: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Observations of E states: int8 patches [E, W, W] and float32 features [E, N_FEATURES].

    Args:
        goals: [E, 3] goal (x, y, psi or NaN), m and rad.
        valid: [E, K] bool, the actions whose segments are valid from each state.
    """
    w, res = mdp.patch_cells, mdp.patch_resolution_m
    offs = (np.arange(w) - 0.5 * (w - 1)) * res
    u, v = np.meshgrid(offs, offs)                          # [W, W]: columns along f, rows along l
    c, s = np.cos(states.heading), np.sin(states.heading)
    px = states.center[:, 0, None, None] + c[:, None, None] * u - s[:, None, None] * v
    py = states.center[:, 1, None, None] + s[:, None, None] * u + c[:, None, None] * v
    z_team = np.nanmean(emap.height_at(states.robots_xy[..., 0], states.robots_xy[..., 1]),
                        axis=1) if len(states) else np.zeros(0)
    z_team = np.nan_to_num(z_team)
    rel = (emap.height_at(px, py) - z_team[:, None, None]) / mdp.height_clip_m
    patch = np.where(np.isfinite(rel), np.rint(np.clip(np.nan_to_num(rel), -1.0, 1.0) * 127.0),
                     -128.0).astype(np.int8)

    dx = goals[:, 0] - states.center[:, 0]
    dy = goals[:, 1] - states.center[:, 1]
    gf, gl = c * dx + s * dy, -s * dx + c * dy              # goal offset in the team frame
    d, err = goal_errors(states, goals)
    safe = np.maximum(d, 1e-6)
    has_yaw = np.isfinite(goals[:, 2]).astype(np.float64)
    rel_h = states.heading - states.psi
    near = mdp.goal_near_m
    feats = np.concatenate([
        np.stack([gf / safe, gl / safe, np.tanh(d / near), np.tanh(d / mdp.goal_far_m),
                  np.clip(gf / near, -1.0, 1.0), np.clip(gl / near, -1.0, 1.0),
                  has_yaw, has_yaw * np.cos(err), has_yaw * np.sin(err),
                  np.cos(rel_h), np.sin(rel_h)], axis=1),
        np.asarray(valid, dtype=np.float64)], axis=1)
    return patch, feats.astype(np.float32)


def snap_to_goal(emap: ElevationMap, geom: TeamGeometry, mdp: MDPConfig, states: TeamStates,
                 goals: np.ndarray) -> Tuple[np.ndarray, TeamStates]:
    """Which of E states reach their goal by one valid last segment onto the exact goal pose
    (tried within ``snap_radius_m`` and ``snap_yaw_deg``), and those goal states [E] (a
    state that does not reach keeps its own pose)."""
    d, err = goal_errors(states, goals)
    near = (d <= mdp.snap_radius_m) & (np.abs(err) <= math.radians(mdp.snap_yaw_deg))
    ok = np.zeros(len(states), dtype=bool)
    center, psi, heading, xy = (states.center.copy(), states.psi.copy(), states.heading.copy(),
                                states.robots_xy.copy())
    idx = np.flatnonzero(near)
    if idx.size:
        g = make_states(emap, geom, mdp, goals[idx, :2], states.psi[idx] + err[idx],
                        states.heading[idx] + err[idx])
        sub = states.take(idx)
        masks = check_segments(emap, geom, sub.robots_xy, sub.robot_yaw, g.robots_xy,
                               g.robot_yaw).violations
        good = masks == 0
        ok[idx[good]] = True
        sel = idx[good]
        center[sel], psi[sel], heading[sel], xy[sel] = (g.center[good], g.psi[good],
                                                        g.heading[good], g.robots_xy[good])
    return ok, TeamStates(center, psi, heading, xy)


# ----------------------------------------------------------------------------- model folder


def default_model_dir() -> str:
    """``$CQTD_MODELS_DIR/dqn`` when that variable is set, else ``<repo>/models/dqn``."""
    return model_folder.default_model_dir("dqn")


def save_model(folder: str, net: nn.Module, config: DQNConfig, card: str = "") -> None:
    """Write a DQN model folder (created if needed); each file is replaced atomically."""
    model_folder.write_model_folder(folder, net, config, FORMAT, card, DQNModelError)


def read_config(folder: str) -> DQNConfig:
    """config.json of a DQN model folder, validated."""
    return model_folder.read_folder_config(folder, DQNConfig, FORMAT, DQNModelError,
                                           "DQN model folder")


def load_model(folder: str) -> Tuple[QNetwork, DQNConfig]:
    """The Q-network (eval mode, cpu) and config of a model folder, checked for compatibility."""
    if not os.path.isdir(folder):
        raise DQNModelError("%s: no such DQN model folder (train one with "
                            "`python -m cqtd.learning.dqn_train --out %s`)" % (folder, folder))
    config = read_config(folder)
    net = model_folder.load_weights(folder, QNetwork(config.mdp, config.network), DQNModelError)
    return net.eval(), config


# ----------------------------------------------------------------------------- planner


class DQNPlannerConfig(StrictModel):
    """Rollout settings (the defaults are what the benchmark uses)."""

    max_steps: int = Field(400, ge=1, description="actions per task, max")
    visit_xy_m: float = Field(0.1, gt=0.0, description="m, loop-guard grid of the payload xy")
    visit_yaw_deg: float = Field(5.0, gt=0.0, description="deg, loop-guard grid of psi and h")


class DQNPlanner:
    """Greedy rollout of a trained Q-network; see the module docstring."""

    name = "dqn"

    def __init__(self, geometry: TeamGeometry, model_dir: Optional[str] = None,
                 config: DQNPlannerConfig = DQNPlannerConfig(),
                 clock: Callable[[], float] = time.perf_counter, net: Optional[QNetwork] = None,
                 model_config: Optional[DQNConfig] = None):
        """Load the model from ``model_dir`` (default ``default_model_dir()``), or use ``net``
        and ``model_config`` as given (training evaluates its network this way)."""
        self.geom = geometry
        self.cfg = config
        self.clock = clock
        if net is None or model_config is None:
            self.model_dir = model_dir or default_model_dir()
            net, model_config = load_model(self.model_dir)
        else:
            self.model_dir = model_dir or ""
        self.net = net
        self.model_config = model_config
        self.mdp = model_config.mdp

    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        return timed_plan(self.clock, lambda deadline: self._plan(emap, task, deadline),
                          time_budget_s)

    def _plan(self, emap: ElevationMap, task: Task, deadline: float):
        geom, mdp = self.geom, self.mdp
        if not emap.contains(task.goal[0], task.goal[1]):
            raise PlanningFailure("goal (%.2f, %.2f) is off the map" % task.goal[:2])
        xys, yaws, h = self._start(emap, task)
        state = make_states(emap, geom, mdp, np.array([task.start[:2]]), np.array([task.start[2]]),
                            np.array([h]))
        goal = np.array([task.goal], dtype=np.float64)
        visited: Set[Tuple[int, int, int, int]] = {self._key(state)}
        info: Dict[str, Any] = {"steps": 0, "masked": 0}
        for step in range(self.cfg.max_steps + 1):
            if self.clock() > deadline:
                raise PlanningFailure("time budget exceeded after %d steps" % step, info)
            reached, at_goal = snap_to_goal(emap, geom, mdp, state, goal)
            if reached[0]:
                if np.abs(at_goal.robots_xy[0] - xys[-1]).max() > 1e-9 or \
                        np.abs(at_goal.robot_yaw[0] - yaws[-1]).max() > 1e-9:
                    xys.append(at_goal.robots_xy[0])     # (not when already exactly there)
                    yaws.append(at_goal.robot_yaw[0])
                return self._finish(emap, task, xys, yaws, info)
            if step == self.cfg.max_steps:
                break
            succ = successors(emap, geom, mdp, state)
            patch, feats = observe(emap, geom, mdp, state, goal, succ.valid)
            with torch.no_grad():
                q = self.net(patch_tensor(patch), torch.from_numpy(feats))[0].numpy()
            allowed = succ.valid[0].copy()
            keys = [self._key(succ.states.take([k])) for k in range(N_ACTIONS)]
            for k in range(N_ACTIONS):
                if allowed[k] and keys[k] in visited:
                    allowed[k] = False
            info["masked"] += int(N_ACTIONS - allowed.sum())
            if not allowed.any():
                raise PlanningFailure("dead end after %d steps at (%.2f, %.2f): every action "
                                      "collides or returns to a visited state"
                                      % (step, state.center[0, 0], state.center[0, 1]), info)
            a = int(np.argmax(np.where(allowed, q, -np.inf)))
            state = succ.pick(np.array([a]))
            visited.add(keys[a])
            xys.append(state.robots_xy[0])
            yaws.append(state.robot_yaw[0])
            info["steps"] = step + 1
        raise PlanningFailure("goal not reached within %d steps" % self.cfg.max_steps, info)

    def _start(self, emap: ElevationMap, task: Task):
        """The start state, and a turn in place onto the side-by-side line when the task's
        start headings are not both on it (the MDP keeps both robots on one heading h).
        Returns (robots' xy [2, 2] per state, headings [2] per state, h)."""
        geom = self.geom
        xy = closed_chain_robots(emap, geom, np.array([task.start[:2]]), np.array([task.start[2]]),
                                 iterations=self.mdp.chain_iterations)
        yaw0 = np.array([task.start_headings], dtype=np.float64)
        first = evaluate_states(emap, geom, xy, yaw0)
        if first.violations[0]:
            raise PlanningFailure("start %s" % describe_start(emap, geom, xy[0], yaw0[0],
                                                             int(first.violations[0])))
        side = task.start[2] + 0.5 * math.pi
        # The side-by-side heading (facing either way) nearest robot 1's start heading.
        d = float(angle_diff(side, yaw0[0, 0]))
        d = (d + 0.5 * math.pi) % math.pi - 0.5 * math.pi
        target = np.full(2, yaw0[0, 0] + d)
        xys, yaws = [xy[0]], [yaw0[0]]
        if np.abs(angle_diff(target, yaw0[0])).max() > 1e-9:
            if check_segments(emap, geom, xy, yaw0, xy, target[None]).violations[0]:
                raise PlanningFailure("cannot turn the robots onto the side-by-side line at "
                                      "the start")
            xys.append(xy[0])
            yaws.append(target)
        return xys, yaws, float(target[0])

    def _finish(self, emap: ElevationMap, task: Task, xys, yaws, info):
        xy, yaw = np.array(xys), np.array(yaws)
        times = parametrise(xy, yaw, self.geom.velocity_limits)
        plan = Plan(times, xy, yaw)
        check = check_plan(emap, self.geom, task, plan)
        info = dict(info, states=len(times))
        if not check.valid:
            raise PlanningFailure("the rollout reached the goal but its plan is invalid: %s"
                                  % "; ".join(check.reasons), info)
        return plan, info

    def _key(self, state: TeamStates) -> Tuple[int, int, int, int]:
        xy_step = self.cfg.visit_xy_m
        yaw_step = math.radians(self.cfg.visit_yaw_deg)
        return (int(round(state.center[0, 0] / xy_step)), int(round(state.center[0, 1] / xy_step)),
                int(round(float(wrap_angle(state.psi[0])) / yaw_step)),
                int(round(float(wrap_angle(state.heading[0] - state.psi[0])) / yaw_step)))
