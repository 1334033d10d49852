"""cqtd.io.task_file: SPEC section 3 task files, written and read back; malformed files."""

import math

import numpy as np
import pytest

from cqtd.io.task_file import (Task, TaskFileError, default_start_headings, load_tasks,
                               save_tasks)
from cqtd.terrain.elevation_map import ElevationMap

NAN = float("nan")


@pytest.fixture(scope="module")
def emap():
    rng = np.random.default_rng(9)
    elev = rng.normal(scale=0.2, size=(30, 40)).astype(np.float32)
    elev[5, 7] = np.nan
    return ElevationMap(elev, 0.07, (-1.5, 2.25))


TASKS = [
    Task((0.5, 3.0, 0.3), (1.5, 3.5, NAN), (1.0, -2.0), scenario="alley"),
    Task((0.2, 3.1, -2.9), (1.1, 3.2, 1.2), default_start_headings(-2.9), scenario="open"),
]


def arrays(emap, **changes):
    """The SPEC 3 keys of a two-task file, with ``changes`` (None removes a key)."""
    out = {"elevation": emap.elevation, "resolution": np.float64(emap.resolution),
           "origin": emap.origin, "starts": np.array([t.start for t in TASKS]),
           "goals": np.array([t.goal for t in TASKS])}
    for key, value in changes.items():
        if value is None:
            out.pop(key, None)
        else:
            out[key] = value
    return out


def write(tmp_path, **keys):
    path = tmp_path / "tasks.npz"
    np.savez(str(path), **keys)
    return str(path)


def test_round_trip(tmp_path, emap):
    path = str(tmp_path / "deep" / "tasks.npz")
    save_tasks(path, emap, TASKS)
    ts = load_tasks(path)
    np.testing.assert_array_equal(ts.map.elevation, emap.elevation)      # NaN included
    assert ts.map.resolution == emap.resolution
    np.testing.assert_array_equal(ts.map.origin, emap.origin)
    assert len(ts.tasks) == 2
    for i, (got, want) in enumerate(zip(ts.tasks, TASKS)):
        assert got.index == i
        assert got.start == want.start
        np.testing.assert_array_equal(got.goal, want.goal)
        assert got.start_headings == want.start_headings
        assert got.scenario == want.scenario
    assert not ts.tasks[0].goal_has_yaw and ts.tasks[1].goal_has_yaw


def test_file_holds_spec_3_keys(tmp_path, emap):
    path = str(tmp_path / "tasks.npz")
    save_tasks(path, emap, TASKS)
    with np.load(path) as data:
        assert data["elevation"].dtype == np.float32
        assert data["elevation"].shape == (30, 40)
        assert data["starts"].shape == (2, 3) and data["goals"].shape == (2, 3)
        assert data["start_headings"].shape == (2, 2)
        np.testing.assert_allclose(data["origin"], (-1.5, 2.25))


def test_default_start_headings_are_psi_plus_half_pi(tmp_path, emap):
    ts = load_tasks(write(tmp_path, **arrays(emap)))      # no start_headings key
    for task, src in zip(ts.tasks, TASKS):
        h = src.start[2] + 0.5 * math.pi
        for got in task.start_headings:
            assert math.cos(got - h) == pytest.approx(1.0)
            assert -math.pi <= got < math.pi
    assert ts.tasks[0].start_headings == pytest.approx((0.3 + 0.5 * math.pi,) * 2)
    assert ts.tasks[1].start_headings == pytest.approx((-2.9 + 0.5 * math.pi,) * 2)
    assert [t.scenario for t in ts.tasks] == ["", ""]


def test_a_single_task_may_be_one_row(tmp_path, emap):
    ts = load_tasks(write(tmp_path, **arrays(emap, starts=np.array([0.5, 3.0, 0.3]),
                                             goals=np.array([1.5, 3.5, NAN]))))
    assert len(ts.tasks) == 1 and ts.tasks[0].start == (0.5, 3.0, 0.3)


def test_any_resolution_is_accepted(tmp_path, emap):
    ts = load_tasks(write(tmp_path, **arrays(emap, resolution=np.array([0.013]))))
    assert ts.map.resolution == pytest.approx(0.013)


def test_missing_file(tmp_path):
    with pytest.raises(TaskFileError, match="no such task file"):
        load_tasks(str(tmp_path / "none.npz"))


@pytest.mark.parametrize("key", ["elevation", "resolution", "origin", "starts", "goals"])
def test_missing_key(tmp_path, emap, key):
    with pytest.raises(TaskFileError) as err:
        load_tasks(write(tmp_path, **arrays(emap, **{key: None})))
    assert "missing key '%s'" % key in str(err.value)


@pytest.mark.parametrize("key, row", [("starts", 0), ("starts", 1)])
@pytest.mark.parametrize("value", [NAN, math.inf])
def test_non_finite_starts(tmp_path, emap, key, row, value):
    starts = np.array([t.start for t in TASKS])
    starts[row, 2 if row else 0] = value
    with pytest.raises(TaskFileError) as err:
        load_tasks(write(tmp_path, **arrays(emap, starts=starts)))
    assert "'starts'" in str(err.value) and "task %d" % row in str(err.value)


@pytest.mark.parametrize("col, value", [(0, NAN), (1, math.inf), (2, math.inf)])
def test_bad_goals(tmp_path, emap, col, value):
    goals = np.array([t.goal for t in TASKS])
    goals[1, col] = value
    with pytest.raises(TaskFileError, match="'goals'"):
        load_tasks(write(tmp_path, **arrays(emap, goals=goals)))


@pytest.mark.parametrize("changes, words", [
    ({"starts": np.zeros((2, 2))}, "'starts' must have shape"),
    ({"goals": np.zeros((2, 4))}, "'goals' must have shape"),
    ({"starts": np.zeros((2, 3, 1))}, "'starts' must have shape"),
    ({"goals": np.zeros((3, 3))}, "2 starts but 3 goals"),
    ({"start_headings": np.zeros((2, 3))}, "'start_headings' must have shape"),
    ({"start_headings": np.zeros((1, 2))}, "'start_headings' has 1 rows"),
    ({"start_headings": np.array([[0.0, NAN], [0.0, 0.0]])}, "'start_headings' holds NaN"),
    ({"starts": np.array([["a", "b", "c"]] * 2)}, "'starts' is not numeric"),
    ({"elevation": np.zeros(5)}, "bad map"),
    ({"resolution": np.float64(0.0)}, "bad map"),
    ({"resolution": np.zeros(0)}, "bad map"),
    ({"origin": np.zeros(3)}, "bad map"),
])
def test_bad_shapes_and_values(tmp_path, emap, changes, words):
    with pytest.raises(TaskFileError) as err:
        load_tasks(write(tmp_path, **arrays(emap, **changes)))
    assert words in str(err.value)
    assert "tasks.npz" in str(err.value)


def test_infinite_elevation_is_a_bad_map(tmp_path, emap):
    elev = emap.elevation.copy()
    elev[0, 0] = np.inf
    with pytest.raises(TaskFileError, match="bad map"):
        load_tasks(write(tmp_path, **arrays(emap, elevation=elev)))


def test_garbage_bytes(tmp_path):
    path = tmp_path / "tasks.npz"
    path.write_bytes(bytes(np.random.default_rng(10).integers(0, 256, 500, dtype=np.uint8)))
    with pytest.raises(TaskFileError, match="not a readable"):
        load_tasks(str(path))


def test_truncated_npz(tmp_path, emap):
    path = tmp_path / "tasks.npz"
    save_tasks(str(path), emap, TASKS)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(TaskFileError, match="not a readable"):
        load_tasks(str(path))


def test_pickled_object_array_is_refused(tmp_path, emap):
    path = write(tmp_path, **arrays(emap, starts=np.array([{"x": 1}, {"x": 2}], dtype=object)))
    with pytest.raises(TaskFileError):
        load_tasks(path)
