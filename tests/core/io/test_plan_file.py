"""cqtd.io.plan_file: SPEC section 4 plan files, written and read back; malformed files."""

import json
import math

import numpy as np
import pytest

from cqtd.io.plan_file import FORMAT, PlanFileError, read_plan_file, write_plan_file
from cqtd.planning.base import Plan, PlanResult

from team_maps import build_map, team_state


@pytest.fixture(scope="module")
def ramp():
    return build_map((6.0, 6.0), 0.1, origin=(0.05, 0.05), terrain=lambda x, y: 0.1 * x)


def random_plan(rng, n):
    xy = np.concatenate([team_state(rng.uniform(2.0, 4.0, 2), rng.uniform(-3, 3))[0]
                         for _ in range(n)])
    yaw = rng.uniform(-math.pi, math.pi, (n, 2))
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.1, 2.0, n - 1))])
    return Plan(t, xy, yaw)


@pytest.fixture
def written(tmp_path, ramp, geom):
    rng = np.random.default_rng(7)
    plans = [random_plan(rng, 5), random_plan(rng, 1)]
    results = [PlanResult(True, plans[0], 0.41, "", {"expansions": 12}),
               PlanResult(True, plans[1], 0.02),
               PlanResult(False, None, 1.5, "time budget exceeded")]
    path = tmp_path / "sub" / "plan.json"
    write_plan_file(str(path), "astar", ramp, geom, results, [3, 0, 7])
    return path, plans


def test_round_trip(written):
    path, plans = written
    entries = read_plan_file(str(path))
    assert sorted(entries) == [0, 3, 7]
    for idx, plan in ((3, plans[0]), (0, plans[1])):
        e = entries[idx]
        assert e.index == idx and e.success and e.message == ""
        np.testing.assert_array_equal(e.plan.times, plan.times)
        np.testing.assert_array_equal(e.plan.robots_xy, plan.robots_xy)
        np.testing.assert_array_equal(e.plan.robot_yaw, plan.robot_yaw)
    assert entries[3].planning_time_s == pytest.approx(0.41)
    failed = entries[7]
    assert not failed.success and failed.plan is None
    assert failed.message == "time budget exceeded"


def test_file_follows_spec_4(written, ramp):
    path, plans = written
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT == "cqtd-plan/1"
    assert doc["planner"] == "astar"
    entry = doc["tasks"][0]
    assert set(entry) >= {"index", "success", "planning_time_s", "message", "states"}
    assert entry["info"] == {"expansions": 12}
    state = entry["states"][1]
    assert set(state) == {"t", "payload", "robots"}
    assert len(state["payload"]) == 5 and len(state["robots"]) == 2
    # Heights and the payload pose are derived on the map (z = 0.1 x on the ramp).
    xy = plans[0].robots_xy[1]
    for i in range(2):
        x, y, z, yaw = state["robots"][i]
        assert (x, y) == pytest.approx(tuple(xy[i]))
        assert z == pytest.approx(0.1 * x, abs=1e-5)
        assert yaw == pytest.approx(plans[0].robot_yaw[1, i])
    px, py, pz, pyaw, pitch = state["payload"]
    assert (px, py) == pytest.approx(tuple(xy.mean(axis=0)))
    assert pz == pytest.approx(0.1 * px + 0.42, abs=1e-5)
    d = xy[1] - xy[0]
    assert pyaw == pytest.approx(math.atan2(d[1], d[0]))
    assert pitch == pytest.approx(math.atan2(0.1 * d[0], np.hypot(*d)), abs=1e-5)
    assert doc["tasks"][2]["states"] == []


def test_off_map_heights_are_null(tmp_path, ramp, geom):
    xy, yaw = team_state((-3.0, 3.0), 0.0)
    path = tmp_path / "p.json"
    write_plan_file(str(path), "x", ramp, geom, [PlanResult(True, Plan(np.zeros(1), xy, yaw), 0.0)],
                    [0])
    doc = json.loads(path.read_text())           # strict JSON: no NaN tokens
    state = doc["tasks"][0]["states"][0]
    assert state["robots"][0][2] is None and state["payload"][2] is None
    assert "NaN" not in path.read_text()
    assert read_plan_file(str(path))[0].plan.robots_xy[0, 0, 0] == pytest.approx(-3.6)


def test_reader_uses_only_t_and_robot_xy_yaw(written):
    path, plans = written
    doc = json.loads(path.read_text())
    for s in doc["tasks"][0]["states"]:
        s["payload"] = [0.0, 0.0, 0.0, 0.0, 0.0]
        for r in s["robots"]:
            r[2] = 99.0
    path.write_text(json.dumps(doc))
    np.testing.assert_array_equal(read_plan_file(str(path))[3].plan.robots_xy, plans[0].robots_xy)


def test_missing_file(tmp_path):
    with pytest.raises(PlanFileError, match="no such plan file"):
        read_plan_file(str(tmp_path / "none.json"))


def test_garbage_bytes(tmp_path):
    path = tmp_path / "plan.json"
    path.write_bytes(bytes(np.random.default_rng(8).integers(0, 256, 300, dtype=np.uint8)))
    with pytest.raises(PlanFileError) as err:
        read_plan_file(str(path))
    assert str(path) in str(err.value)


def test_truncated_file(written):
    path, _ = written
    text = path.read_text()
    path.write_text(text[:len(text) // 2])
    with pytest.raises(PlanFileError, match="not valid JSON"):
        read_plan_file(str(path))


@pytest.mark.parametrize("doc", [
    {"format": "cqtd-plan/2", "planner": "a", "tasks": []},
    {"planner": "a", "tasks": []},
    [1, 2, 3],
])
def test_wrong_format(tmp_path, doc):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="format"):
        read_plan_file(str(path))


def _doc(tasks):
    return {"format": FORMAT, "planner": "a", "tasks": tasks}


STATE = {"t": 0.0, "payload": [0, 0, 0, 0, 0], "robots": [[0, 0, 0, 0], [1.2, 0, 0, 0]]}


@pytest.mark.parametrize("tasks", [
    {"index": 0},                                               # tasks not a list
    [{"success": True, "states": []}],                          # no index
    [{"index": 0, "states": []}],                               # no success
    [{"index": 0, "success": True, "states": [{"payload": [], "robots": STATE["robots"]}]}],
    [{"index": 0, "success": True, "states": [dict(STATE, robots=[[0, 0, 0, 0]])]}],
    [{"index": 0, "success": True, "states": [dict(STATE, robots=[[0, 0], [1, 0]])]}],
    [{"index": 0, "success": True,
      "states": [dict(STATE, robots=[[0, 0, 0, 0], [1, 0, 0, 0], [2, 0, 0, 0]])]}],
    [{"index": "first", "success": True, "states": []}],
    [{"index": 0, "success": True, "states": [dict(STATE, t="soon")]}],
])
def test_malformed_entries(tmp_path, tasks):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(_doc(tasks)))
    with pytest.raises(PlanFileError) as err:
        read_plan_file(str(path))
    assert str(path) in str(err.value)


def test_minimal_valid_entry(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(_doc([{"index": 2, "success": True, "states": [STATE]}])))
    e = read_plan_file(str(path))[2]
    assert e.success and len(e.plan) == 1 and e.message == "" and e.planning_time_s == 0.0
    np.testing.assert_array_equal(e.plan.robots_xy[0], [[0, 0], [1.2, 0]])
