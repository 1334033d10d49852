"""``rrtstar``: RRT* in the continuous team configuration space (a Table I baseline).

A tree node is a payload pose (x, y, psi) (m, m, rad; psi directed from robot 1's mount to
robot 2's) in one formation m (``cspace.SIDE_BY_SIDE``: robots face psi + pi/2;
``cspace.IN_LINE``: robots face psi; headings matter mod pi, the boxes and limits being
symmetric). The robots stand where the closed chain puts them (``closed_chain_robots``).

Growth (Karaman and Frazzoli's RRT*): draw a sample (x, y, psi, m) -- the goal with
probability ``goal_bias`` --, take the nearest node under
d = sqrt(dx^2 + dy^2 + (yaw_weight_m dpsi)^2) (+ ``switch_penalty_m`` in the other formation),
and steer: translate at most ``step_m`` and turn the payload at most ``max_turn_deg``. When the
nearest node is in the other formation, the new node is instead its formation switch: both
robots turn in place by 90 deg, an edge of its own. The new node takes the cheapest valid
parent among its neighbours within r = min(max_radius_m, gamma (log n / n)^(1/3)) and rewires
them through itself where that is cheaper. Edges turning the payload more than
``max_turn_deg`` are split into several segments (SPEC 5.1 allows about 20 deg per segment).

Every edge is checked with ``check_segments`` -- the plan checker's own rule and sampling --
so the returned plan is valid by SPEC section 5 as written. Edge cost = the segments' minimum
time under both robots' anisotropic limits (``segment_min_times``) + ``length_weight`` x the
payload centre's planar path length. The root is the exact start state (the task's start
headings); it is joined to each formation by an in-place turn onto that formation's line.

The search stops at the first node within ``goal_tolerance_m`` (and ``goal_yaw_tolerance_deg``
when the goal has a yaw) if ``first_solution``, otherwise it keeps improving until the time
budget or ``max_iterations``; a last segment onto the exact goal is appended when valid.
Everything random is drawn from ``seed``, so a task gives the same plan on every run (as
long as the budget does not cut the search short).
"""

import math
import time
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
from pydantic import Field

from cqtd.angles import angle_diff, wrap_angle
from cqtd.calibration import TeamGeometry
from cqtd.config import StrictModel
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan, PlanResult, PlanningFailure, timed_plan
from cqtd.planning.cspace import FORMATION_OFFSET
from cqtd.team.constraints import check_segments, describe_start, evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.team.timing import parametrise, segment_min_times
from cqtd.terrain.elevation_map import ElevationMap

_NO_LAYER = -1          # the root: exact start headings, in no formation
#: Fixed-point steps of the closed-chain span (it contracts by about slope^2 per step).
_CHAIN_ITERATIONS = 3


class RRTStarConfig(StrictModel):
    """RRT* settings (the defaults are what the benchmark uses)."""

    seed: int = Field(0, ge=0, description="seed of every random draw")
    step_m: float = Field(0.5, gt=0.0, le=2.0, description="m, translation per extension, max")
    max_turn_deg: float = Field(15.0, gt=0.0, le=20.0,
                                description="deg, payload turn per segment, max (SPEC 5.1)")
    goal_bias: float = Field(0.1, ge=0.0, le=1.0, description="share of samples at the goal")
    yaw_weight_m: float = Field(0.6, gt=0.0, description="m per rad of payload yaw in distances")
    switch_penalty_m: float = Field(0.5, ge=0.0,
                                    description="m added to distances across formations")
    gamma: float = Field(4.0, gt=0.0, description="m, RRT* neighbour radius constant")
    max_radius_m: float = Field(1.0, gt=0.0, description="m, neighbour radius cap")
    max_neighbours: int = Field(20, ge=1, description="neighbours considered per new node")
    length_weight: float = Field(0.2, ge=0.0, description="s/m, cost per metre of payload path")
    goal_tolerance_m: float = Field(0.15, gt=0.0, lt=0.2, description="m, goal region radius")
    goal_yaw_tolerance_deg: float = Field(10.0, gt=0.0, lt=15.0,
                                          description="deg, goal region yaw half-width")
    edge_margin_m: float = Field(0.5, ge=0.0, description="m, samples stay this far inside")
    first_solution: bool = Field(True, description="return the first path found")
    shortcut: bool = Field(True, description="straighten the found path greedily along the "
                           "tree path (valid, cheaper direct edges within a formation)")
    max_iterations: int = Field(20000, ge=1, description="samples drawn per task, max")


class RRTStarPlanner:
    """RRT* over (x, y, psi, formation); see the module docstring."""

    name = "rrtstar"

    def __init__(self, geometry: TeamGeometry, config: RRTStarConfig = RRTStarConfig(),
                 clock: Callable[[], float] = time.perf_counter):
        self.geom = geometry
        self.cfg = config
        self.clock = clock

    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        return timed_plan(self.clock, lambda deadline: _Tree(self, emap, task, deadline).solve(),
                          time_budget_s)


class _Tree:
    """One task's search tree. Node arrays are preallocated and grown by doubling."""

    def __init__(self, planner: RRTStarPlanner, emap: ElevationMap, task: Task,
                 deadline: float):
        self.emap, self.task, self.deadline = emap, task, deadline
        self.geom, self.cfg, self.clock = planner.geom, planner.cfg, planner.clock
        self.rng = np.random.default_rng(self.cfg.seed)
        self.max_turn = math.radians(self.cfg.max_turn_deg)
        cap = 1024
        self.pose = np.zeros((cap, 3))              # payload x, y, psi
        self.layer = np.zeros(cap, dtype=np.int64)  # formation, _NO_LAYER for the root
        self.xy = np.zeros((cap, 2, 2))             # robots' xy as checked
        self.cost = np.zeros(cap)
        self.parent = np.full(cap, -1, dtype=np.int64)
        self.children: List[List[int]] = []
        self.switch_tried = np.zeros(cap, dtype=bool)
        self.n = 0
        self.goal_nodes: List[int] = []
        self.iterations = self.rewires = 0
        self.root_yaw = np.array(task.start_headings, dtype=np.float64)
        self.align_delta: Dict[int, np.ndarray] = {}   # align node -> heading turn from root

    # ------------------------------------------------------------ node store
    def _add(self, pose, layer: int, xy: np.ndarray, parent: int, cost: float) -> int:
        if self.n == len(self.cost):
            grow = len(self.cost)
            self.pose = np.concatenate([self.pose, np.zeros((grow, 3))])
            self.layer = np.concatenate([self.layer, np.zeros(grow, dtype=np.int64)])
            self.xy = np.concatenate([self.xy, np.zeros((grow, 2, 2))])
            self.cost = np.concatenate([self.cost, np.zeros(grow)])
            self.parent = np.concatenate([self.parent, np.full(grow, -1, dtype=np.int64)])
            self.switch_tried = np.concatenate([self.switch_tried, np.zeros(grow, dtype=bool)])
        i = self.n
        self.pose[i] = pose
        self.layer[i] = layer
        self.xy[i] = xy
        self.cost[i] = cost
        self.parent[i] = parent
        self.children.append([])
        if parent >= 0:
            self.children[parent].append(i)
        self.n += 1
        if layer != _NO_LAYER and self._in_goal(pose):
            self.goal_nodes.append(i)
        return i

    def _in_goal(self, pose) -> bool:
        gx, gy, gyaw = self.task.goal
        if math.hypot(pose[0] - gx, pose[1] - gy) > self.cfg.goal_tolerance_m:
            return False
        return (not self.task.goal_has_yaw or abs(float(angle_diff(pose[2], gyaw)))
                <= math.radians(self.cfg.goal_yaw_tolerance_deg))

    def _reparent(self, i: int, parent: int, cost: float) -> None:
        self.children[int(self.parent[i])].remove(i)
        self.children[parent].append(i)
        self.parent[i] = parent
        delta = cost - self.cost[i]
        stack = [i]
        while stack:                       # descendants keep their edges: shift their costs
            k = stack.pop()
            self.cost[k] += delta
            stack.extend(self.children[k])
        self.rewires += 1

    # ------------------------------------------------------------------ edges
    def robots(self, poses: np.ndarray) -> np.ndarray:
        """Robots' xy [K, 2, 2] holding the payload at poses [K, 3] (the closed chain)."""
        return closed_chain_robots(self.emap, self.geom, poses[:, :2], poses[:, 2],
                                   iterations=_CHAIN_ITERATIONS)

    def _pieces(self, dpsi: np.ndarray) -> np.ndarray:
        return np.maximum(1, np.ceil(np.abs(dpsi) / self.max_turn - 1e-9)).astype(np.int64)

    def edge_states(self, p0: np.ndarray, p1: np.ndarray, xy0: np.ndarray, xy1: np.ndarray):
        """K move edges (formation kept) as SPEC 5.1 segments, split so that none turns the
        payload more than ``max_turn_deg``.

        Returns ``(edge [S], poses0 [S, 3], poses1 [S, 3], xy0 [S, 2, 2], xy1 [S, 2, 2])``
        for the S segments, in order along each edge.
        """
        dpsi = angle_diff(p1[:, 2], p0[:, 2])
        k = self._pieces(dpsi)
        edge = np.repeat(np.arange(len(k)), k)
        first = np.cumsum(k) - k
        j = np.arange(int(k.sum())) - np.repeat(first, k)
        kk = k[edge]
        d = np.concatenate([p1[:, :2] - p0[:, :2], dpsi[:, None]], axis=1)

        def at(frac):
            return p0[edge] + frac[:, None] * d[edge]
        a, b = at(j / kk), at((j + 1) / kk)
        inner = (j > 0)
        last = (j == kk - 1)
        xa = np.empty((len(edge), 2, 2))
        xb = np.empty((len(edge), 2, 2))
        if inner.any():                    # interior states of split edges
            xa[inner] = self.robots(a[inner])
        xa[~inner] = xy0[edge[~inner]]
        xb[last] = xy1[edge[last]]
        if (~last).any():
            xb[~last] = xa[np.flatnonzero(~last) + 1]
        return edge, a, b, xa, xb

    def move_edges(self, p0: np.ndarray, p1: np.ndarray, xy0: np.ndarray, xy1: np.ndarray,
                   layer: int, check: bool = True):
        """Cost [K] (s) and validity [K] of K move edges in formation ``layer``."""
        edge, a, b, xa, xb = self.edge_states(p0, p1, xy0, xy1)
        off = FORMATION_OFFSET[layer]
        ya = np.repeat(a[:, 2:3] + off, 2, axis=1)
        yb = np.repeat(b[:, 2:3] + off, 2, axis=1)
        tau = segment_min_times(xa, ya, xb, yb, self.geom.velocity_limits)
        seg_cost = tau + self.cfg.length_weight * np.hypot(*(b[:, :2] - a[:, :2]).T)
        cost = np.zeros(len(p0))
        np.add.at(cost, edge, seg_cost)
        ok = np.ones(len(p0), dtype=bool)
        if check:
            masks = check_segments(self.emap, self.geom, xa, ya, xb, yb).violations
            bad = np.zeros(len(p0), dtype=np.int64)
            np.bitwise_or.at(bad, edge, masks)
            ok = bad == 0
        return cost, ok

    def switch_edge(self, i: int):
        """Cost (s) and validity of turning node i's robots in place onto the other formation."""
        m = int(self.layer[i])
        psi = self.pose[i, 2]
        y0 = np.full((1, 2), psi + FORMATION_OFFSET[m])
        y1 = np.full((1, 2), psi + FORMATION_OFFSET[1 - m])
        xy = self.xy[i:i + 1]
        tau = float(segment_min_times(xy, y0, xy, y1, self.geom.velocity_limits)[0])
        ok = check_segments(self.emap, self.geom, xy, y0, xy, y1).violations[0] == 0
        return tau, ok

    # ------------------------------------------------------------------ search
    def _start(self) -> None:
        task, geom, emap = self.task, self.geom, self.emap
        if not emap.contains(task.goal[0], task.goal[1]):
            raise PlanningFailure("goal (%.2f, %.2f) is off the map" % task.goal[:2])
        start = np.array([task.start], dtype=np.float64)
        xy = self.robots(start)
        first = evaluate_states(emap, geom, xy, self.root_yaw[None])
        if first.violations[0]:
            raise PlanningFailure("start %s" % describe_start(emap, geom, xy[0], self.root_yaw,
                                                             int(first.violations[0])))
        self._add(start[0], _NO_LAYER, xy[0], -1, 0.0)
        # Join the exact start to each formation by turning both robots onto its line.
        for m in (0, 1):
            line = task.start[2] + FORMATION_OFFSET[m]
            d = angle_diff(line, self.root_yaw)
            d = (d + 0.5 * math.pi) % math.pi - 0.5 * math.pi     # onto the line, either way
            target = (self.root_yaw + d)[None]
            tau = float(segment_min_times(xy, self.root_yaw[None], xy, target,
                                          geom.velocity_limits)[0])
            if np.abs(d).max() > 1e-12 and check_segments(
                    emap, geom, xy, self.root_yaw[None], xy, target).violations[0]:
                continue
            i = self._add(start[0], m, xy[0], 0, tau)
            self.align_delta[i] = d
        if self.n == 1:
            raise PlanningFailure("the robots cannot turn onto either formation at the start")

    def _sample(self) -> Tuple[np.ndarray, int]:
        """(x, y, psi) -- psi NaN: any -- and a formation (-1: any)."""
        rng, cfg = self.rng, self.cfg
        if rng.random() < cfg.goal_bias:
            return np.array(self.task.goal, dtype=np.float64), -1
        x0, x1, y0, y1 = self.emap.extent
        e = min(cfg.edge_margin_m, 0.25 * (x1 - x0), 0.25 * (y1 - y0))
        u = rng.random(4)
        return (np.array([x0 + e + u[0] * (x1 - x0 - 2 * e), y0 + e + u[1] * (y1 - y0 - 2 * e),
                          -math.pi + 2 * math.pi * u[2]]), int(u[3] < 0.5))

    def _distances(self, q: np.ndarray, idx: np.ndarray) -> np.ndarray:
        d2 = (self.pose[idx, 0] - q[0]) ** 2 + (self.pose[idx, 1] - q[1]) ** 2
        if not math.isnan(q[2]):
            d2 = d2 + (self.cfg.yaw_weight_m * angle_diff(self.pose[idx, 2], q[2])) ** 2
        return np.sqrt(d2)

    def _extend(self, q: np.ndarray, m: int) -> Optional[int]:
        cfg = self.cfg
        idx = np.arange(1, self.n)                          # the root is in no formation
        d = self._distances(q, idx)
        if m >= 0:
            d = d + cfg.switch_penalty_m * (self.layer[idx] != m)
        near = int(idx[int(np.argmin(d))])
        if m >= 0 and self.layer[near] != m:                # formation switch in place
            if self.switch_tried[near]:
                return None
            self.switch_tried[near] = True
            tau, ok = self.switch_edge(near)
            if not ok:
                return None
            return self._add(self.pose[near], m, self.xy[near], near, self.cost[near] + tau)
        layer = int(self.layer[near])
        p = self.pose[near]
        step = q[:2] - p[:2]
        dist = math.hypot(step[0], step[1])
        if dist > cfg.step_m:
            step = step * (cfg.step_m / dist)
        dpsi = 0.0 if math.isnan(q[2]) else float(angle_diff(q[2], p[2]))
        dpsi = max(-self.max_turn, min(self.max_turn, dpsi))
        if dist < 1e-9 and abs(dpsi) < 1e-9:
            return None
        new = np.array([p[0] + step[0], p[1] + step[1], float(wrap_angle(p[2] + dpsi))])
        new_xy = self.robots(new[None])
        cost, ok = self.move_edges(p[None], new[None], self.xy[near:near + 1], new_xy, layer)
        if not ok[0]:
            return None
        # Choose the cheapest valid parent among the neighbours, then rewire them.
        same = np.flatnonzero(self.layer[1:self.n] == layer) + 1
        n_nodes = self.n
        r = min(cfg.max_radius_m, cfg.gamma * (math.log(n_nodes) / n_nodes) ** (1.0 / 3.0))
        dn = self._distances(new, same)
        nb = same[(dn <= r) & (same != near)]
        if len(nb) > cfg.max_neighbours:
            nb = nb[np.argsort(dn[(dn <= r) & (same != near)], kind="stable")
                    [:cfg.max_neighbours]]
        best_parent, best_cost = near, float(self.cost[near] + cost[0])
        valid_nb = nb[:0]
        if len(nb):
            k = len(nb)
            rep_new = np.repeat(new[None], k, axis=0)
            rep_xy = np.repeat(new_xy, k, axis=0)
            c_in, ok_nb = self.move_edges(self.pose[nb], rep_new, self.xy[nb], rep_xy, layer)
            valid_nb = nb[ok_nb]                            # validity is symmetric
            total = self.cost[nb] + c_in
            for j in np.flatnonzero(ok_nb):
                if total[j] < best_cost - 1e-12:
                    best_parent, best_cost = int(nb[j]), float(total[j])
        i = self._add(new, layer, new_xy[0], best_parent, best_cost)
        if len(valid_nb):
            k = len(valid_nb)
            c_out, _ = self.move_edges(np.repeat(new[None], k, axis=0), self.pose[valid_nb],
                                       np.repeat(new_xy, k, axis=0), self.xy[valid_nb], layer,
                                       check=False)
            for j, v in enumerate(valid_nb):
                v = int(v)
                if v != best_parent and best_cost + c_out[j] < self.cost[v] - 1e-9 \
                        and not self._is_ancestor(v, i):
                    self._reparent(v, i, best_cost + float(c_out[j]))
        return i

    def _is_ancestor(self, a: int, i: int) -> bool:
        while i >= 0:
            if i == a:
                return True
            i = int(self.parent[i])
        return False

    def solve(self):
        self._start()
        cfg = self.cfg
        while self.iterations < cfg.max_iterations:
            if self.clock() > self.deadline:
                break
            if self.goal_nodes and cfg.first_solution:
                break
            self.iterations += 1
            q, m = self._sample()
            self._extend(q, m)
        info = {"iterations": self.iterations, "nodes": self.n, "rewires": self.rewires,
                "goal_nodes": len(self.goal_nodes)}
        if not self.goal_nodes:
            why = ("time budget exceeded" if self.iterations < cfg.max_iterations
                   else "iteration cap reached")
            raise PlanningFailure("%s after %d iterations (%d nodes) without reaching the "
                                  "goal" % (why, self.iterations, self.n), info)
        best = min(self.goal_nodes, key=lambda k: self.cost[k])
        xy, yaw = self.path(best)
        info.update({"cost": float(self.cost[best]), "states": len(xy)})
        times = parametrise(xy, yaw, self.geom.velocity_limits)
        return Plan(times, xy, yaw), info

    # ------------------------------------------------------------------- path
    def path(self, leaf: int):
        """Robots' xy [L, 2, 2] and headings [L, 2] from the exact start to ``leaf``, then on
        to the exact goal when that last segment is valid."""
        chain = [leaf]
        while self.parent[chain[-1]] >= 0:
            chain.append(int(self.parent[chain[-1]]))
        chain = chain[::-1]
        if self.cfg.shortcut:
            chain = self.shortcut(chain)
        xy = [self.xy[0]]
        canon = [self.root_yaw.copy()]   # the headings each segment was checked with
        yaw = [self.root_yaw.copy()]     # the plan's headings: the same turns, accumulated
        for a, b in zip(chain[:-1], chain[1:]):
            if a == 0:                                       # align at the start
                xy.append(self.xy[b])
                yaw.append(yaw[-1] + self.align_delta[b])
                canon.append(np.full(2, self.pose[b, 2] + FORMATION_OFFSET[int(self.layer[b])]))
                continue
            if self.layer[a] != self.layer[b]:               # formation switch
                xy.append(self.xy[b])
                c = np.full(2, self.pose[b, 2] + FORMATION_OFFSET[int(self.layer[b])])
                yaw.append(yaw[-1] + angle_diff(c, canon[-1]))
                canon.append(c)
                continue
            self._append_move(xy, yaw, canon, self.pose[a], self.pose[b], self.xy[a],
                              self.xy[b], int(self.layer[b]))
        # A last segment onto the exact goal (payload yaw too, when the goal has one).
        gx, gy, gyaw = self.task.goal
        p = self.pose[leaf]
        goal = np.array([gx, gy, gyaw if self.task.goal_has_yaw else p[2]])
        if np.abs(goal - p).max() > 1e-9:
            gxy = self.robots(goal[None])
            _, ok = self.move_edges(p[None], goal[None], self.xy[leaf:leaf + 1], gxy,
                                    int(self.layer[leaf]))
            if ok[0]:
                self._append_move(xy, yaw, canon, p, goal, self.xy[leaf], gxy[0],
                                  int(self.layer[leaf]))
        xy_a, yaw_a = np.array(xy), np.array(yaw)
        keep = [0] + [k for k in range(1, len(xy_a))        # drop zero-length segments
                      if np.abs(xy_a[k] - xy_a[k - 1]).max() > 1e-12
                      or np.abs(yaw_a[k] - yaw_a[k - 1]).max() > 1e-12]
        return xy_a[keep], yaw_a[keep]

    def shortcut(self, chain: List[int]) -> List[int]:
        """Greedily skip tree nodes: from each kept node, jump to the farthest later node of
        the same formation run whose direct edge is valid and cheaper than the tree path."""
        out = chain[:2]                 # the root and its align node stay
        i = 1
        while i < len(chain) - 1:
            end = i
            while end + 1 < len(chain) and self.layer[chain[end + 1]] == self.layer[chain[i]]:
                end += 1
            if end - i >= 2:
                a = chain[i]
                cand = np.array(chain[i + 2:end + 1])
                k = len(cand)
                cost, ok = self.move_edges(np.repeat(self.pose[a:a + 1], k, axis=0),
                                           self.pose[cand], np.repeat(self.xy[a:a + 1], k, axis=0),
                                           self.xy[cand], int(self.layer[a]))
                good = np.flatnonzero(ok & (cost < self.cost[cand] - self.cost[a] - 1e-9))
                if len(good):
                    i = i + 2 + int(good[-1])
                    out.append(chain[i])
                    continue
            i += 1
            out.append(chain[i])
        return out

    def _append_move(self, xy, yaw, canon, p0, p1, xy0, xy1, layer: int) -> None:
        _, _, b, _, xb = self.edge_states(p0[None], p1[None], xy0[None], xy1[None])
        for pose, rxy in zip(b, xb):
            c = np.full(2, pose[2] + FORMATION_OFFSET[layer])
            xy.append(rxy)
            yaw.append(yaw[-1] + angle_diff(c, canon[-1]))
            canon.append(c)
