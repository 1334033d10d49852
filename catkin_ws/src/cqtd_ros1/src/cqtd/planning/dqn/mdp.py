"""The ``dqn`` MDP, shared by training (``cqtd.learning.dqn_train``) and planning
(``cqtd.planning.dqn.planner``):

* **State**: the payload pose (x, y, psi) (m, m, rad; psi directed from robot 1's mount to
  robot 2's) and the robots' common heading h (rad). The robots stand where the closed chain
  puts them (``closed_chain_robots``); h - psi is pi/2 (mod pi) side-by-side or 0 (mod pi) in
  line. Headings are kept unwrapped, so consecutive states turn along the shorter arc.
* **Actions** (``cqtd.planning.dqn.actions.Action``): every action is one straight SPEC 5.1
  segment, checked with ``check_segments`` -- the plan checker's own rule.
* **Observation**: an egocentric height patch (``patch_cells`` x ``patch_cells`` points,
  ``patch_resolution_m`` apart, centred on the payload, rows along l, columns along f) of the
  terrain relative to the team's height, clipped to +-``height_clip_m`` and quantised to int8
  (-128 = unknown or off the map); and ``N_FEATURES`` floats: the goal's bearing and distance
  in the team frame, its yaw error when it has one, h - psi, and which actions are valid now.
* **Goal**: within ``snap_radius_m`` (and ``snap_yaw_deg`` of a goal yaw) a last segment onto
  the exact goal pose is tried; when it is valid the episode ends at the goal.
"""

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
from pydantic import Field, model_validator

from cqtd.angles import angle_diff
from cqtd.calibration import TeamGeometry
from cqtd.config import StrictModel
from cqtd.planning.dqn.actions import MOVES, N_ACTIONS, Action
from cqtd.team.constraints import check_segments, evaluate_states, interpolate_segments
from cqtd.team.kinematics import closed_chain_robots
from cqtd.team.timing import segment_min_times
from cqtd.terrain.elevation_map import ElevationMap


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
    fwd, lat, turn = (MOVES[None, :, i] for i in range(3))  # [1, K]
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
