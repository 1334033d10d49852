"""The compiled ``astar`` search plans exactly what the plain-Python search planned.

``fixtures/expert_plans.npz`` holds 20 tasks on 7 maps (default maps, one whose every task
exhausts the lattice, a 0.05 m and a 0.2 m map, one 2 km from the origin; goals with and
without yaw) and, for the true team and the team widened by 0.1 m (the dataset's
``--expert-margin``), what ``AStarPlanner`` returned at revision 977404d, before its search
loop was compiled: success, message, expansion and repair counts, and the plan's stamps,
robots' xy and headings. ``fixtures/make_expert_plans.py`` wrote it. Here the current planner
plans the same tasks and must match every field bit for bit; one task also runs against a
counting clock and must time out at the same expansion count as before.
"""

import json
import math
import os

import numpy as np
import pytest

from cqtd.calibration import DEFAULT_CALIBRATION_DIR, TeamGeometry
from cqtd.io.task_file import Task
from cqtd.planning.astar import AStarPlanner
from cqtd.terrain.elevation_map import ElevationMap

from repo_paths import FIXTURES

FIXTURE = os.path.join(FIXTURES, "expert_plans.npz")
BUDGET_S = 600.0   # no task comes near it (the old code's slowest took 6 s)


class CountingClock:
    """A clock that advances one second per read (as the fixture's maker used)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


@pytest.fixture(scope="module")
def fixture():
    with np.load(FIXTURE, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays.pop("meta")))
    maps = {}
    for i in sorted({r["map"] for r in meta["rows"]}):
        maps[i] = ElevationMap(arrays["map%d_elevation" % i].astype(np.float32),
                               float(arrays["map%d_resolution" % i]),
                               arrays["map%d_origin" % i])
    return meta, maps, arrays


def _task(row) -> Task:
    goal = tuple(math.nan if v is None else v for v in row["goal"])
    return Task(start=tuple(row["start"]), goal=goal, start_headings=tuple(row["start_headings"]),
                index=row["task"])


def test_fixture_covers_what_the_dataset_meets(fixture):
    meta, maps, _ = fixture
    rows = meta["rows"]
    assert len(rows) == 40 and meta["margin_m"] == 0.1
    assert sum(r["success"] for r in rows) >= 30
    assert any("exhausted" in r["message"] for r in rows)
    assert any("repairs" in r["message"] for r in rows)
    assert any(r["goal"][2] is None for r in rows) and any(r["goal"][2] is not None for r in rows)
    assert {m.resolution for m in maps.values()} == {0.05, 0.1, 0.2}
    assert max(abs(float(m.origin[0])) for m in maps.values()) > 1000.0


def test_plans_match_the_plain_python_search(fixture):
    meta, maps, arrays = fixture
    geom = TeamGeometry.load(DEFAULT_CALIBRATION_DIR)
    geoms = [geom, geom.widened(meta["margin_m"])]
    planners = {}
    offset = 0
    for row in meta["rows"]:
        key = (row["map"], row["geometry"])
        if key not in planners:          # one planner per map and geometry, as the dataset does
            planners[key] = AStarPlanner(geoms[row["geometry"]])
        res = planners[key].plan(maps[row["map"]], _task(row), BUDGET_S)
        where = "map %d task %d geometry %d" % (row["map"], row["task"], row["geometry"])
        assert res.success == row["success"], where
        assert res.message == row["message"], where
        assert int(res.info.get("expansions", -1)) == row["expansions"], where
        assert int(res.info.get("repairs", -1)) == row["repairs"], where
        if not row["success"]:
            continue
        n = row["states"]
        sl = slice(offset, offset + n)
        offset += n
        assert len(res.plan) == n, where
        assert np.array_equal(res.plan.times, arrays["times"][sl]), where
        assert np.array_equal(res.plan.robots_xy, arrays["robots_xy"][sl]), where
        assert np.array_equal(res.plan.robot_yaw, arrays["robot_yaw"][sl]), where
    assert offset == len(arrays["times"])


def test_time_out_at_the_same_expansion_count(fixture):
    meta, maps, _ = fixture
    row = meta["timeout"]
    planner = AStarPlanner(TeamGeometry.load(DEFAULT_CALIBRATION_DIR), clock=CountingClock())
    res = planner.plan(maps[row["map"]], _task(row), float(row["ticks"]))
    assert not res.success
    assert res.message == row["message"] == "time budget exceeded after 1536 expansions"


def _scalar_move_costs(search):
    """The move cost table as the plain-Python planner computed it, one move at a time."""
    from cqtd.planning.astar import MOVES
    from cqtd.team.kinematics import mounts_from_payload
    from cqtd.team.timing import segment_min_times

    cs, geom = search.cs, search.geom
    costs = np.zeros((search.B, 2, len(MOVES)))
    for b in range(search.B):
        for m in (0, 1):
            xy0, yaw0 = search.robots(b, m, 0, 0)
            for k, (dx, dy, db, q) in enumerate(MOVES):
                xy1 = mounts_from_payload(np.array([cs.center(dx, dy)]),
                                          np.array([cs.yaw(b + db)]), geom.mount_distance)[0]
                yaw1 = yaw0 + cs.yaw(db) + 0.5 * math.pi * q
                tau = segment_min_times(xy0[None], yaw0[None], xy1[None], yaw1[None],
                                        geom.velocity_limits)[0]
                costs[b, m, k] = tau + search.cfg.length_weight * cs.step_m * math.hypot(dx, dy)
    return costs


def test_move_costs_and_goal_distances_match_the_plain_computations(fixture):
    """The vectorised move cost table equals the move-by-move one, and the compiled Dijkstra
    the scipy one the planner used, bit for bit, on every fixture map."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from cqtd.planning.astar import _TRANSLATIONS, _Search
    from cqtd.team.kinematics import closed_chain_robots

    meta, maps, _ = fixture
    geom = TeamGeometry.load(DEFAULT_CALIBRATION_DIR)
    seen = set()
    for row in meta["rows"]:
        if row["map"] in seen or not row["success"]:
            continue
        seen.add(row["map"])
        emap, task = maps[row["map"]], _task(row)
        planner = AStarPlanner(geom)
        res = planner.plan(emap, task, BUDGET_S)
        assert res.success
        start_xy = closed_chain_robots(emap, geom, np.array([task.start[:2]]),
                                       np.array([task.start[2]]))[0]
        search = _Search(planner, emap, planner.cspace(emap), task, start_xy,
                         np.array(task.start_headings), math.inf)
        assert np.array_equal(search._move_cost, _scalar_move_costs(search))
        cs = search.cs
        free = cs.valid.any(axis=(0, 1))
        ny, nx = free.shape
        jy, jx = np.mgrid[0:ny, 0:nx]
        cx, cy = cs.center(jx, jy)
        goal = free & (np.hypot(cx - task.goal[0], cy - task.goal[1])
                       <= planner.cfg.goal_tolerance_m)
        src, dst, w = [], [], []
        for dx, dy in _TRANSLATIONS:
            a = free[max(0, -dy):ny - max(0, dy), max(0, -dx):nx - max(0, dx)]
            b = free[max(0, dy):ny - max(0, -dy) or None, max(0, dx):nx - max(0, -dx) or None]
            iy, ix = np.nonzero(a & b)
            iy, ix = iy + max(0, -dy), ix + max(0, -dx)
            src.append(iy * nx + ix)
            dst.append((iy + dy) * nx + ix + dx)
            w.append(np.full(len(iy), cs.step_m * math.hypot(dx, dy)))
        graph = csr_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))),
                           shape=(ny * nx, ny * nx))
        expect = dijkstra(graph, directed=True, indices=np.flatnonzero(goal),
                          min_only=True).reshape(ny, nx)
        got = search.goal_distances()
        assert np.isfinite(got).sum() > 1000
        assert np.array_equal(got, expect)
    assert len(seen) == 6


def test_building_a_planner_compiles_its_loops():
    """No numba compile lands inside a timed plan: building the planner (or any registry
    planner) compiles, or loads from the cache, every loop the search runs."""
    from cqtd.planning import cspace, lattice_search
    from cqtd.planning.registry import make_planner
    from cqtd.team import cell_scan

    make_planner("rrtstar", TeamGeometry.load(DEFAULT_CALIBRATION_DIR))
    assert cell_scan.robot_steps.signatures and cell_scan.payload_gaps.signatures
    AStarPlanner(TeamGeometry.load(DEFAULT_CALIBRATION_DIR))
    for kernel in (lattice_search._search, lattice_search._dijkstra, lattice_search._push,
                   cspace._step_ok_kernel, cspace._payload_ok_kernel):
        assert kernel.signatures, kernel


def test_one_planner_plans_from_two_threads_alike(fixture):
    """Searches from several threads on one planner take separate search arrays."""
    import threading

    meta, maps, arrays = fixture
    rows = [r for r in meta["rows"] if r["map"] == 1 and r["geometry"] == 0]
    planner = AStarPlanner(TeamGeometry.load(DEFAULT_CALIBRATION_DIR))
    planner.plan(maps[1], _task(rows[0]), BUDGET_S)       # C-space built once, before
    results = {}

    def plan(row):
        results[row["task"]] = planner.plan(maps[1], _task(row), BUDGET_S)

    threads = [threading.Thread(target=plan, args=(row,)) for row in rows]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for row in rows:
        assert results[row["task"]].success == row["success"]
        assert int(results[row["task"]].info["expansions"]) == row["expansions"]
