"""``astar``: search over the team configuration (the paper's expert and its A* baseline).

The search runs over the lattice of ``planning.cspace`` -- payload centre (x, y) on a grid
of ~``step_m``, payload yaw psi in ``yaw_bins`` directions (directed: robot 1's mount to robot
2's), and the formation (robots facing across the payload axis, SIDE_BY_SIDE, or along it,
IN_LINE). Moves: translate in 16 directions; rotate the payload one yaw bin about its centre
(the robots' headings turn along); turn both robots in place by +-90 deg (formation switch;
the ball joints leave headings free). Edge cost = the move's minimum time under both robots'
anisotropic limits (``team.timing``) + ``length_weight`` x payload path length; the
heuristic is the admissible time along the shortest 2-D path to the goal over the cells where
some yaw and formation is valid (``_Search.goal_distances``) plus the yaw bins left to turn,
inflated by ``heuristic_weight``. The search loop and the goal distances run compiled
(``planning.lattice_search``), expanding what the plain-Python loop expanded.

The start and goal poses are joined to nearby vertices by short segments; the finished path
is checked with ``check_segments`` -- the very function the plan checker applies -- and a
segment that fails is blocked and the search repeated, so a returned plan is valid by SPEC
section 5 as written.
"""

import math
import time
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Set, Tuple

import numpy as np

from cqtd.angles import angle_diff
from cqtd.calibration import TeamGeometry
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan, PlanResult, PlanningFailure, timed_plan
from cqtd.planning.cspace import FORMATION_OFFSET, LatticeCSpace, build_cspace
from cqtd.planning.lattice_search import (LatticeProblem, SearchExhausted, SearchTimeout,
                                         SearchWorkspace, lattice_astar)
from cqtd.planning.lattice_search import goal_distances as lattice_goal_distances
from cqtd.team.constraints import check_segments, describe_start, evaluate_states
from cqtd.team.kinematics import closed_chain_robots, mounts_from_payload
from cqtd.team.timing import parametrise, segment_min_times
from cqtd.terrain.elevation_map import ElevationMap

#: Translations in lattice steps: the 8 neighbours and the 8 knight moves.
_TRANSLATIONS = ([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if (dx, dy) != (0, 0)]
                 + [(1, 2), (2, 1), (-1, 2), (-2, 1), (1, -2), (2, -1), (-1, -2), (-2, -1)])
#: Every move: (dx, dy, yaw-bin change, quarter turns of the robots).
MOVES = ([(dx, dy, 0, 0) for dx, dy in _TRANSLATIONS]
         + [(0, 0, 1, 0), (0, 0, -1, 0), (0, 0, 0, 1), (0, 0, 0, -1)])


@dataclass(frozen=True)
class AStarConfig:
    """Search settings (the defaults are what `cqtd plan` and the benchmark use).

    Attributes:
        step_m: lattice spacing of the payload centre, m; rounded to whole map cells.
        yaw_bins: payload yaw directions over 360 deg (a rotation move turns 360 / yaw_bins;
            SPEC 5.1 allows about 20 deg per segment, so >= 18).
        heuristic_weight: weighted-A* inflation (1 = optimal on the lattice).
        length_weight: cost per metre of payload path, s/m, added to the travel time.
        goal_tolerance_m: the search stops this close to the goal xy, m (< 0.20).
        goal_yaw_tolerance_deg: and this close to the goal yaw when it has one, deg (< 15).
        max_repairs: searches repeated after blocking segments that fail the exact check.
    """

    step_m: float = 0.1
    yaw_bins: int = 24
    heuristic_weight: float = 1.3
    length_weight: float = 0.2
    goal_tolerance_m: float = 0.15
    goal_yaw_tolerance_deg: float = 10.0
    max_repairs: int = 20


def warm_up_kernels() -> None:
    """Compile (or load from numba's cache) every compiled loop ``astar`` runs, once per
    process; planners call it when built, so a cold compile (seconds) is never timed."""
    from cqtd.planning import cspace, lattice_search
    from cqtd.team import cell_scan

    cell_scan.warm_up()
    cspace.warm_up()
    lattice_search.warm_up()


class AStarPlanner:
    """Weighted A* over (x, y, psi, formation); see the module docstring."""

    name = "astar"

    def __init__(self, geometry: TeamGeometry, config: AStarConfig = AStarConfig(),
                 clock: Callable[[], float] = time.perf_counter):
        if not 0.0 < config.goal_tolerance_m < 0.2 or config.yaw_bins < 18:
            raise ValueError("astar: goal_tolerance_m must be in (0, 0.2) and yaw_bins >= 18 "
                             "(a segment may turn the payload by about 20 deg at most)")
        self.geom = geometry
        self.cfg = config
        self.clock = clock
        warm_up_kernels()   # compiled loops ready before any timed plan
        self._cache: Tuple[Optional[ElevationMap], Optional[LatticeCSpace]] = (None, None)
        self._costs: Tuple[Optional[LatticeCSpace], Optional[np.ndarray]] = (None, None)
        #: idle per-state arrays of the search, reused task after task; a search takes one
        #: (or makes one when all are busy: plans from several threads stay apart)
        self._workspaces: List[SearchWorkspace] = []

    def cspace(self, emap: ElevationMap) -> LatticeCSpace:
        """The lattice C-space of ``emap`` (kept for the next task on the same map)."""
        if self._cache[0] is not emap:
            self._cache = (emap, build_cspace(emap, self.geom, self.cfg.step_m,
                                              self.cfg.yaw_bins))
        return self._cache[1]  # type: ignore[return-value]

    def move_costs(self, cs: LatticeCSpace, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """The move cost table [B, 2, len(MOVES)] of ``cs`` (``compute()`` once per C-space:
        it depends on the lattice's origin, step and yaw bins, not on the task)."""
        if self._costs[0] is not cs:
            self._costs = (cs, compute())
        return self._costs[1]  # type: ignore[return-value]

    # ------------------------------------------------------------------ API
    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        return timed_plan(self.clock, lambda deadline: self._plan(emap, task, deadline),
                          time_budget_s)

    def _plan(self, emap: ElevationMap, task: Task, deadline: float):
        geom = self.geom
        # The task's robots stand where the closed chain puts them (SPEC 3).
        start_xy = closed_chain_robots(emap, geom, np.array([task.start[:2]]),
                                       np.array([task.start[2]]))
        start_yaw = np.array([task.start_headings], dtype=np.float64)
        first = evaluate_states(emap, geom, start_xy, start_yaw)
        if first.violations[0]:
            raise PlanningFailure("start %s" % describe_start(emap, geom, start_xy[0], start_yaw[0],
                                                             int(first.violations[0])))
        if not emap.contains(task.goal[0], task.goal[1]):
            raise PlanningFailure("goal (%.2f, %.2f) is off the map" % task.goal[:2])
        cs = self.cspace(emap)
        search = _Search(self, emap, cs, task, start_xy[0], start_yaw[0], deadline)
        blocked: Set[Tuple[int, int]] = set()
        for attempt in range(self.cfg.max_repairs + 1):
            chain = search.run(blocked)
            xy, yaw, edges = search.path(chain)
            masks = check_segments(emap, geom, xy[:-1], yaw[:-1], xy[1:], yaw[1:]).violations
            bad = [edges[i] for i in np.nonzero(masks)[0]]
            if not bad:
                xy, yaw = shortcut_translations(emap, geom, xy, yaw)
                xy, yaw = self._snap_to_goal(emap, task, xy, yaw)
                times = parametrise(xy, yaw, geom.velocity_limits)
                return Plan(times, xy, yaw), {"expansions": search.expansions,
                                               "repairs": attempt, "states": len(times)}
            if any(e is None for e in bad):
                # A start connector failed: forbid that start vertex and search again.
                search.forbid_start(chain[0][0])
            blocked.update(e for e in bad if e is not None)
        raise PlanningFailure("no valid path after %d repairs" % self.cfg.max_repairs,
                              {"expansions": search.expansions})

    def _snap_to_goal(self, emap, task, xy, yaw):
        """Append one last segment onto the exact goal pose when it is valid."""
        gx, gy, gyaw = task.goal
        d = xy[-1, 1] - xy[-1, 0]
        cur_yaw = math.atan2(d[1], d[0])
        dyaw = float(angle_diff(gyaw, cur_yaw)) if task.goal_has_yaw else 0.0
        c = xy[-1].mean(axis=0)
        if math.hypot(gx - c[0], gy - c[1]) < 1e-6 and abs(dyaw) < 1e-9:
            return xy, yaw
        goal_xy = closed_chain_robots(emap, self.geom, np.array([[gx, gy]]),
                                      np.array([cur_yaw + dyaw]))
        goal_yaw = (yaw[-1] + dyaw)[None]
        if check_segments(emap, self.geom, xy[-1:], yaw[-1:], goal_xy, goal_yaw).violations[0]:
            return xy, yaw
        return np.concatenate([xy, goal_xy]), np.concatenate([yaw, goal_yaw])


class _Search:
    """One task's weighted A* over a ``LatticeCSpace``; states are flat vertex indices."""

    def __init__(self, planner: AStarPlanner, emap: ElevationMap, cs: LatticeCSpace,
                 task: Task, start_xy: np.ndarray, start_yaw: np.ndarray, deadline: float):
        self.p, self.emap, self.cs, self.task = planner, emap, cs, task
        self.geom, self.cfg = planner.geom, planner.cfg
        self.deadline = deadline
        self.start_xy, self.start_yaw = start_xy, start_yaw
        B, _, ny, nx = cs.valid.shape
        self.B, self.ny, self.nx = B, ny, nx
        self.plane = ny * nx
        self.valid = cs.valid.reshape(-1)
        self.expansions = 0
        self._forbidden: Set[int] = set()
        self._goal_dist: Optional[np.ndarray] = None
        self._problem: Optional[LatticeProblem] = None
        self._move_cost = planner.move_costs(cs, self._move_costs)
        self._starts = self._start_vertices()
        if not self._starts:
            raise PlanningFailure("no lattice vertex near the start can be reached: the start "
                                  "is too close to obstacles, or on a slope along the payload "
                                  "axis steeper than the lattice's planar mount span allows "
                                  "(about 13 deg)")

    # state = ((b * 2 + m) * ny + jy) * nx + jx
    def decode(self, s: int) -> Tuple[int, int, int, int]:
        bm, rest = divmod(s, self.plane)
        jy, jx = divmod(rest, self.nx)
        b, m = divmod(bm, 2)
        return b, m, jy, jx

    def encode(self, b: int, m: int, jy: int, jx: int) -> int:
        return ((b * 2 + m) * self.ny + jy) * self.nx + jx

    def robots(self, b: int, m: int, jy: int, jx: int):
        """Robots' xy [2, 2] and canonical headings [2] at a vertex."""
        cx, cy = self.cs.center(jx, jy)
        psi = float(self.cs.yaw(b))
        xy = mounts_from_payload(np.array([[cx, cy]]), np.array([psi]),
                                 self.geom.mount_distance)[0]
        h = psi + FORMATION_OFFSET[m]
        return xy, np.array([h, h])

    def _move_costs(self) -> np.ndarray:
        """Cost [B, 2, len(MOVES)] of each move from each yaw bin and formation (all moves at
        once: the same float operations per move as one by one)."""
        cs, geom = self.cs, self.geom
        B, M = self.B, len(MOVES)
        mv = np.array(MOVES, dtype=np.int64)                     # [M, 4]
        b = np.repeat(np.arange(B), 2 * M)                        # [B * 2 * M], (b, m, k) order
        m = np.tile(np.repeat(np.arange(2), M), B)
        k = np.tile(np.arange(M), 2 * B)
        dx, dy, db, q = mv[k, 0], mv[k, 1], mv[k, 2], mv[k, 3]
        c0x, c0y = cs.center(0, 0)
        xy0 = mounts_from_payload(np.stack([np.full(len(b), c0x), np.full(len(b), c0y)], 1),
                                  cs.yaw(b), geom.mount_distance)
        h0 = cs.yaw(b) + np.array(FORMATION_OFFSET)[m]
        yaw0 = np.stack([h0, h0], axis=1)
        c1x, c1y = cs.center(dx, dy)
        xy1 = mounts_from_payload(np.stack([c1x, c1y], 1), cs.yaw(b + db), geom.mount_distance)
        yaw1 = yaw0 + cs.yaw(db)[:, None] + (0.5 * math.pi * q)[:, None]
        tau = segment_min_times(xy0, yaw0, xy1, yaw1, geom.velocity_limits)
        extra = np.array([self.cfg.length_weight * cs.step_m * math.hypot(ddx, ddy)
                          for ddx, ddy, _, _ in MOVES])
        return (tau + extra[k]).reshape(B, 2, M)

    def _start_vertices(self) -> Dict[int, Tuple[float, List[np.ndarray], List[np.ndarray]]]:
        """Vertices joined to the exact start: (cost, connector xys, connector yaws)."""
        cs, geom, task = self.cs, self.geom, self.task
        fx = (task.start[0] - cs.origin[0]) / cs.step_m
        fy = (task.start[1] - cs.origin[1]) / cs.step_m
        fb = task.start[2] / (2.0 * math.pi / self.B)
        candidates = []
        for jx in (math.floor(fx), math.floor(fx) + 1):
            for jy in (math.floor(fy), math.floor(fy) + 1):
                for b in (math.floor(fb), math.floor(fb) + 1):
                    if not (0 <= jx < self.nx and 0 <= jy < self.ny):
                        continue
                    bb = b % self.B
                    for m in (0, 1):
                        s = self.encode(bb, m, jy, jx)
                        if not self.valid[s]:
                            continue
                        xy_v, _ = self.robots(bb, m, jy, jx)
                        dpsi = float(angle_diff(cs.yaw(bb), task.start[2]))
                        # 1) move the payload onto the vertex, headings carried along;
                        # 2) turn both robots onto the formation's line.
                        yaw_a = self.start_yaw + dpsi
                        line = float(cs.yaw(bb)) + FORMATION_OFFSET[m]
                        yaw_b = _nearest_line(yaw_a, line)
                        candidates.append((s, [self.start_xy, xy_v, xy_v],
                                           [self.start_yaw, yaw_a, yaw_b]))
        out: Dict[int, Tuple[float, List[np.ndarray], List[np.ndarray]]] = {}
        if not candidates:
            return out
        # Both connector segments of every candidate in one check (per-segment results do
        # not depend on what else is checked with them).
        arr_xy = np.array([xys for _, xys, _ in candidates])      # [C, 3, 2, 2]
        arr_yaw = np.array([yaws for _, _, yaws in candidates])   # [C, 3, 2]
        masks = check_segments(self.emap, geom, arr_xy[:, :-1], arr_yaw[:, :-1],
                               arr_xy[:, 1:], arr_yaw[:, 1:]).violations.reshape(-1, 2)
        for (s, xys, yaws), mask, cxy, cyaw in zip(candidates, masks, arr_xy, arr_yaw):
            if mask.any():
                continue
            cost = float(parametrise(cxy, cyaw, geom.velocity_limits)[-1])
            if s not in out or cost < out[s][0]:
                out[s] = (cost, xys, yaws)
        return out

    def goal_distances(self) -> np.ndarray:
        """Shortest 2-D path length (m) [ny, nx] from each vertex to the goal region over the
        lattice cells where some yaw and formation is valid, with the search's translations.

        It relaxes the team problem (any yaw, no turning cost), so it never overestimates the
        payload's travel and makes an admissible heuristic that knows about walls; cells that
        cannot reach the goal get inf and are never expanded."""
        if self._goal_dist is not None:
            return self._goal_dist
        cs, task = self.cs, self.task
        free = cs.valid.any(axis=(0, 1))
        ny, nx = free.shape
        jy, jx = np.mgrid[0:ny, 0:nx]
        cx, cy = cs.center(jx, jy)
        goal = free & (np.hypot(cx - task.goal[0], cy - task.goal[1])
                       <= self.cfg.goal_tolerance_m)
        weights = np.array([cs.step_m * math.hypot(dx, dy) for dx, dy in _TRANSLATIONS])
        dist = lattice_goal_distances(free, goal, np.array(_TRANSLATIONS, dtype=np.int64),
                                      weights)
        self._goal_dist = dist
        return dist

    def forbid_start(self, s: int) -> None:
        self._forbidden.add(s)

    def problem(self) -> LatticeProblem:
        """The search's arrays for ``lattice_astar`` (built once per task)."""
        if self._problem is not None:
            return self._problem
        cs, cfg, task = self.cs, self.cfg, self.task
        gx, gy, gyaw = task.goal
        has_yaw = task.goal_has_yaw
        B = self.B
        bin_yaw = 2.0 * math.pi / B
        rot_time = bin_yaw / float(np.min(self.geom.velocity_limits[:, 2]))
        tol, yaw_tol = cfg.goal_tolerance_m, math.radians(cfg.goal_yaw_tolerance_deg)
        heading_cost = np.zeros(B)
        goal_bin = np.ones(B, dtype=bool)
        if has_yaw:
            for b in range(B):
                off = abs(float(angle_diff(b * bin_yaw, gyaw)))
                heading_cost[b] = math.floor(off / bin_yaw) * rot_time
                goal_bin[b] = off <= yaw_tol
        self._problem = LatticeProblem(
            valid=cs.valid.reshape(-1), turnable=cs.turnable.reshape(-1), costs=self._move_cost,
            moves=np.array(MOVES, dtype=np.int64), dist=self.goal_distances(),
            heading_cost=heading_cost, goal_cell=self._goal_cells(gx, gy, tol),
            goal_bin=goal_bin, vmax=self.geom.max_speed, length_weight=cfg.length_weight,
            weight=cfg.heuristic_weight, has_yaw=has_yaw)
        return self._problem

    def _goal_cells(self, gx: float, gy: float, tol: float) -> np.ndarray:
        """bool [ny, nx]: lattice cells whose centre is within ``tol`` of (gx, gy), by the
        very float expression the search tested each expanded vertex with."""
        cs = self.cs
        step = cs.step_m
        ox, oy = cs.origin
        out = np.zeros((self.ny, self.nx), dtype=bool)
        lo_x = max(0, int(math.floor((gx - tol - ox) / step)) - 1)
        hi_x = min(self.nx - 1, int(math.ceil((gx + tol - ox) / step)) + 1)
        lo_y = max(0, int(math.floor((gy - tol - oy) / step)) - 1)
        hi_y = min(self.ny - 1, int(math.ceil((gy + tol - oy) / step)) + 1)
        for jy in range(lo_y, hi_y + 1):
            for jx in range(lo_x, hi_x + 1):
                cx, cy = ox + jx * step, oy + jy * step
                out[jy, jx] = math.hypot(cx - gx, cy - gy) <= tol
        return out

    def run(self, blocked: Set[Tuple[int, int]]) -> List[Tuple[int, int]]:
        """Weighted A* from the start vertices: the chain of (vertex, move into it; -1 for
        the first) to the goal (``lattice_search.lattice_astar``)."""
        starts = [(s, c) for s, (c, _, _) in self._starts.items() if s not in self._forbidden]
        idle = self.p._workspaces
        try:
            workspace = idle.pop()              # atomic: one search per workspace
        except IndexError:
            workspace = SearchWorkspace()
        try:
            chain, self.expansions = lattice_astar(self.problem(), starts, blocked,
                                                   self.p.clock, self.deadline,
                                                   self.expansions, workspace=workspace)
        except SearchTimeout as stop:
            self.expansions = stop.expansions
            raise PlanningFailure("time budget exceeded after %d expansions"
                                  % self.expansions, {"expansions": self.expansions}) from None
        except SearchExhausted as stop:
            self.expansions = stop.expansions
            raise PlanningFailure("no path: the search lattice was exhausted (%d expansions)"
                                  % self.expansions,
                                  {"expansions": self.expansions, "exhausted": True}) from None
        finally:
            idle.append(workspace)
        return chain

    def path(self, chain: List[Tuple[int, int]]):
        """Robots' xy [L, 2, 2], actual headings [L, 2], and the (state, move) of each segment
        (None for the start connector's segments)."""
        _, xys, yaws = self._starts[chain[0][0]]
        cs = self.cs
        states = np.array([s for s, _ in chain[1:]], dtype=np.int64)
        bm, rest = np.divmod(states, self.plane)
        jy, jx = np.divmod(rest, self.nx)
        cx, cy = cs.center(jx, jy)
        verts = mounts_from_payload(np.stack([cx, cy], axis=1).reshape(-1, 2),
                                    cs.yaw(bm // 2), self.geom.mount_distance)
        xy = list(xys) + list(verts)
        yaw = list(yaws)
        edges: List[Optional[Tuple[int, int]]] = [None] * (len(xys) - 1)
        head = yaws[-1].copy()
        for (prev, _), (s, k) in zip(chain[:-1], chain[1:]):
            _, _, db, q = MOVES[k]
            head = head + db * (2.0 * math.pi / self.B) + 0.5 * math.pi * q
            yaw.append(head.copy())
            edges.append((prev, k))
        xy_a, yaw_a = np.array(xy), np.array(yaw)
        # Drop repeated states (a connector of zero length).
        moved = ((np.abs(np.diff(xy_a, axis=0)).reshape(len(xy_a) - 1, -1).max(axis=1) > 1e-12)
                 | (np.abs(np.diff(yaw_a, axis=0)).max(axis=1) > 1e-12))
        keep = [0] + [i + 1 for i in np.flatnonzero(moved)]
        return xy_a[keep], yaw_a[keep], [edges[i - 1] for i in keep[1:]]


def shortcut_translations(emap: ElevationMap, geom: TeamGeometry, xy: np.ndarray,
                          yaw: np.ndarray):
    """Replace runs of pure translations (headings fixed) by the longest straight segments
    that pass ``check_segments``. A merged translation is never slower nor longer than the
    moves it replaces (body-frame displacements add up), so this only removes lattice
    zig-zags. Returns the new (xy [L', 2, 2], yaw [L', 2])."""
    keep = [0]
    i, n = 0, len(xy)
    while i < n - 1:
        j = i
        while j + 1 < n and np.abs(yaw[j + 1] - yaw[i]).max() < 1e-12:
            j += 1
        if j == i:                      # not a translation: keep the next state as it is
            i += 1
            keep.append(i)
            continue
        while i < j:                    # farthest valid straight segment from i within the run
            lo, hi = i + 1, j
            ok: Dict[int, bool] = {}
            while lo < hi:
                mid = (lo + hi + 1) // 2
                if mid not in ok:       # this probe and the next levels' in one check
                    probes = _bisection_probes(lo, hi, _PROBE_LEVELS)
                    masks = check_segments(emap, geom, xy[[i] * len(probes)],
                                           yaw[[i] * len(probes)], xy[probes],
                                           yaw[probes]).violations
                    ok.update(zip(probes, (masks == 0).tolist()))
                lo, hi = (mid, hi) if ok[mid] else (lo, mid - 1)
            i = lo
            keep.append(i)
    return xy[keep], yaw[keep]


#: Levels of the bisection in ``shortcut_translations`` checked per call (up to 2^n - 1
#: segments: fewer calls; each segment's verdict does not depend on the others checked).
_PROBE_LEVELS = 3


def _bisection_probes(lo: int, hi: int, levels: int) -> List[int]:
    """The midpoints the bisection over (lo, hi] may test in its next ``levels`` steps."""
    if levels == 0 or lo >= hi:
        return []
    mid = (lo + hi + 1) // 2
    return ([mid] + _bisection_probes(mid, hi, levels - 1)
            + _bisection_probes(lo, mid - 1, levels - 1))


def _nearest_line(headings: np.ndarray, line_yaw: float) -> np.ndarray:
    """Each heading turned the short way onto the line at ``line_yaw`` (facing either way)."""
    headings = np.asarray(headings, dtype=np.float64)
    d = angle_diff(line_yaw, headings)
    d = (d + 0.5 * math.pi) % math.pi - 0.5 * math.pi
    return headings + d
