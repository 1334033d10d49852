"""ProcessPlanner: a planner in a persistent worker process that cannot crash or stall its
caller. A scripted planner (planner_worker_helpers.py; each task's ``scenario`` picks what it
does: crash, hang, raise, plan) stands in where the machinery is the point; one module of tests
runs the shipped ``cqtd`` planner through the worker."""

import math
import os
import select
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from cqtd.checking.checker import check_plan
from cqtd.planning.base import Planner
from cqtd.planning.registry import UnknownPlannerError
from cqtd.planning import worker as worker_module
from cqtd.planning.worker import PlannerWorkerError, ProcessPlanner, describe_exit
from cqtd.terrain.elevation_map import ElevationMap

from planner_worker_helpers import FailingStart, ModelFileError, Scripted
from team_maps import build_map, cell_centres, straight_task
from repo_paths import HELPERS

PSI = -0.5 * math.pi
TASK = straight_task((2.0, 4.0), (6.0, 4.0), PSI)
GRACE_S = 0.2
RESTART_BUDGET_S = 60.0   # s: room for a fresh worker to start on a loaded machine


def task(scenario=""):
    return replace(TASK, scenario=scenario)


def flat_map():
    return build_map((8.0, 8.0), 0.1, origin=(0.05, 0.05))


def garbage_map(value=1e30):
    """A map whose heights skipped validation (as a buggy decoder or a bypass would make it):
    a band of ``value`` m across the path."""
    emap = flat_map()
    elev = np.array(emap.elevation)
    elev[:, 38:42] = value
    object.__setattr__(emap, "elevation", elev)
    return emap


def gone(pid):
    """Whether process ``pid`` has exited (no longer listed, or a zombie)."""
    try:
        with open("/proc/%d/stat" % pid) as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def wait_until(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting for " + what
        time.sleep(0.02)


@pytest.fixture(scope="module")
def scripted(geom):
    """One scripted worker for the tests that leave it alive."""
    with ProcessPlanner("scripted", geom, factory=Scripted(), kill_grace_s=GRACE_S) as planner:
        yield planner


@pytest.fixture
def doomed(geom):
    """A scripted worker of the test's own, for the tests that kill it."""
    with ProcessPlanner("scripted", geom, factory=Scripted(), kill_grace_s=GRACE_S) as planner:
        yield planner


# ------------------------------------------------------------------ normal work
def test_plans_in_its_own_process_and_keeps_the_protocol(scripted):
    assert isinstance(scripted, Planner)
    assert scripted.name == "scripted"   # the worker's planner's name
    emap = flat_map()
    first = scripted.plan(emap, task(), 5.0)
    assert first.success, first.message
    assert first.info["pid"] == scripted.worker_pid != os.getpid()
    assert len(first.plan) == 2
    assert first.info["worker_planning_time_s"] == 0.001, "the planner's own time, kept"
    assert first.planning_time_s > 0.0   # the caller's wall time
    again = scripted.plan(emap, task(), 5.0)
    assert again.info["map_id"] == first.info["map_id"], "the same map is not sent twice"
    other = scripted.plan(flat_map(), task(), 5.0)
    assert other.info["map_id"] != first.info["map_id"], "a new map reaches the worker"
    assert other.info["pid"] == first.info["pid"], "one persistent worker"


def test_the_worker_runs_at_a_lower_cpu_priority(geom):
    own = os.getpriority(os.PRIO_PROCESS, 0)
    with ProcessPlanner("scripted", geom, factory=Scripted(), nice=7) as planner:
        assert os.getpriority(os.PRIO_PROCESS, planner.worker_pid) == min(19, own + 7)


@pytest.mark.parametrize("bad", [{"nice": -1}, {"nice": 20}, {"nice": 2.5},
                                 {"kill_grace_s": -1.0}, {"start_timeout_s": 0.0}])
def test_bad_arguments(geom, bad):
    with pytest.raises(ValueError):
        ProcessPlanner("scripted", geom, factory=Scripted(), **bad)


@pytest.mark.parametrize("budget", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_budget_is_a_failed_result(scripted, budget):
    res = scripted.plan(flat_map(), task(), budget)
    assert not res.success and res.info["worker"] == "bad budget"
    assert "not a positive number" in res.message


# ------------------------------------------------------------------ faults while planning
@pytest.mark.parametrize("scenario, words, exitcode", [
    ("segv", "killed by SIGSEGV", -11), ("abort", "killed by SIGABRT", -6),
    ("exit", "exit code 3", 3)])
def test_a_worker_that_dies_is_a_failed_result_and_the_next_call_works(
        doomed, scenario, words, exitcode):
    old = doomed.worker_pid
    res = doomed.plan(flat_map(), task(scenario), 5.0)
    assert not res.success and res.plan is None
    assert words in res.message and "died while planning" in res.message
    assert res.info == {"worker": "died", "exitcode": exitcode}
    assert res.planning_time_s > 0.0
    assert gone(old)
    after = doomed.plan(flat_map(), task(), RESTART_BUDGET_S)
    assert after.success, after.message
    assert after.info["pid"] == doomed.worker_pid != old


def test_an_overrun_kills_the_worker_and_the_next_call_works(doomed):
    old = doomed.worker_pid
    t0 = time.monotonic()
    res = doomed.plan(flat_map(), task("hang"), 0.3)
    took = time.monotonic() - t0
    assert not res.success and res.info["worker"] == "overrun"
    assert "overran its time budget of 0.30 s" in res.message
    assert 0.3 + GRACE_S <= took < 0.3 + GRACE_S + 3.0, took   # not the hour it sleeps
    assert gone(old), "the overrunning worker is killed (and reaped)"
    after = doomed.plan(flat_map(), task(), RESTART_BUDGET_S)
    assert after.success, after.message
    assert after.info["pid"] != old


def test_abort_from_another_thread_ends_the_call_at_once_and_the_next_call_works(doomed):
    import threading

    old = doomed.worker_pid
    out = {}
    t = threading.Thread(target=lambda: out.update(res=doomed.plan(flat_map(), task("hang"),
                                                                   60.0)))
    t0 = time.monotonic()
    t.start()
    time.sleep(0.3)                      # the worker is sleeping in its "hang"
    doomed.abort()
    t.join(10.0)
    assert not t.is_alive() and time.monotonic() - t0 < 10.0   # not the 60 s budget
    res = out["res"]
    assert not res.success and res.info == {"worker": "aborted"} and "aborted" in res.message
    assert gone(old)
    after = doomed.plan(flat_map(), task(), RESTART_BUDGET_S)
    assert after.success and after.info["pid"] != old


def test_a_real_overrun_on_a_large_map_is_cut_at_the_budget(geom):
    """astar on a 2000 x 2000 map (100 m at 0.05 m) with the goal inside a closed ring: it
    builds its C-space for about a minute whatever the budget; the worker is killed at it."""
    gx, gy = cell_centres((2000, 2000), 0.05, (0.025, 0.025))
    ring = np.abs(np.hypot(gx - 80.0, gy - 50.0) - 3.25) < 0.25
    emap = ElevationMap(np.where(ring, 2.0, 0.0).astype(np.float32), 0.05, (0.025, 0.025))
    unreachable = straight_task((20.0, 50.0), (80.0, 50.0), PSI)
    with ProcessPlanner("astar", geom, kill_grace_s=0.5) as planner:
        old = planner.worker_pid
        t0 = time.monotonic()
        res = planner.plan(emap, unreachable, 1.0)
        took = time.monotonic() - t0
        assert not res.success and res.info["worker"] == "overrun", res.message
        assert "planner astar overran its time budget of 1.00 s" in res.message
        assert took < 1.5 + 5.0, took   # not the minute astar takes
        assert gone(old)


def test_a_planner_that_raises_is_a_failed_result_from_the_same_worker(scripted):
    pid = scripted.worker_pid
    res = scripted.plan(flat_map(), task("raise"), 5.0)
    assert not res.success
    assert "raised RuntimeError: scripted failure" in res.message
    assert scripted.worker_pid == pid and not gone(pid)
    assert scripted.plan(flat_map(), task(), 5.0).info["pid"] == pid


def test_a_fresh_worker_still_starting_fails_the_call_without_being_killed(geom):
    with ProcessPlanner("scripted", geom, factory=Scripted(delay_s=1.5),
                        kill_grace_s=0.1) as planner:
        assert not planner.plan(flat_map(), task("segv"), 5.0).success
        fresh = planner.worker_pid
        res = planner.plan(flat_map(), task(), 0.1)
        assert not res.success and res.info["worker"] == "starting"
        assert "start" in res.message
        after = planner.plan(flat_map(), task(), RESTART_BUDGET_S)
        assert after.success, after.message
        assert after.info["pid"] == fresh, "the starting worker was kept"
        assert after.info["worker_planning_time_s"] < after.planning_time_s


# ------------------------------------------------------------------ garbage maps
@pytest.mark.parametrize("value", [1e30, -2e4, np.inf])
def test_a_garbage_map_is_rejected_in_the_worker_before_the_planner(scripted, value):
    pid = scripted.worker_pid
    res = scripted.plan(garbage_map(value), task(), 5.0)
    assert not res.success and res.info["worker"] == "map rejected"
    assert "map rejected" in res.message and "320 of 6400 cells" in res.message
    assert "%g" % value in res.message
    assert scripted.worker_pid == pid and not gone(pid)
    ok = scripted.plan(flat_map(), task(), 5.0)
    assert ok.success and ok.info["max_height"] == 0.0


# ------------------------------------------------------------------ start-up
@pytest.mark.parametrize("kind, error, words", [
    ("missing", FileNotFoundError, "no such model folder: /models/nowhere"),
    ("model", ValueError, "ModelFileError: weights.pt is corrupt"),
    ("segv", PlannerWorkerError, "died while starting (killed by SIGSEGV)")])
def test_a_planner_that_cannot_start_raises_from_the_constructor(geom, kind, error, words):
    with pytest.raises(error) as err:
        ProcessPlanner("scripted", geom, factory=FailingStart(kind))
    assert words in str(err.value)
    assert not isinstance(err.value, ModelFileError), "a type the caller's process rebuilds"
    assert isinstance(err.value, (ValueError, OSError)), "the node falls back on these"


def test_an_unknown_planner_name_is_the_registry_error(geom):
    with pytest.raises(UnknownPlannerError, match="unknown planner 'nope'"):
        ProcessPlanner("nope", geom)


def test_a_worker_that_does_not_start_in_time(geom):
    t0 = time.monotonic()
    with pytest.raises(PlannerWorkerError, match="did not start within 0.5 s"):
        ProcessPlanner("scripted", geom, factory=Scripted(delay_s=60.0), start_timeout_s=0.5)
    assert time.monotonic() - t0 < 10.0


# ------------------------------------------------------------------ lifetime
def test_a_start_asked_to_stop_is_abandoned_at_once_and_its_worker_killed(geom):
    """A node shut down while its worker starts (rospy.is_shutdown() turns true): the
    constructor gives up within a poll or two, not at the start timeout, and kills the worker."""
    asked = time.monotonic() + 0.5
    others = set(worker_module._LIVE)     # the other tests' workers
    workers = []

    def stop():
        workers.extend(w for w in list(worker_module._LIVE)
                       if w not in others and w not in workers)
        return time.monotonic() >= asked
    with pytest.raises(PlannerWorkerError, match="abandoned"):
        ProcessPlanner("scripted", geom, factory=Scripted(delay_s=60.0), start_timeout_s=60.0,
                       stop=stop)
    took = time.monotonic() - asked
    assert took < 30.0, took     # well before its 60 s start timeout
    assert workers and all(not w.process.is_alive() for w in workers)


def test_close_stops_the_worker(geom):
    with ProcessPlanner("scripted", geom, factory=Scripted()) as planner:
        pid = planner.worker_pid
        assert not gone(pid)
    assert gone(pid) and planner.worker_pid is None
    res = planner.plan(flat_map(), task(), 1.0)
    assert not res.success and res.info["worker"] == "closed"
    planner.close()   # twice is fine


PARENT = r"""
import math, sys, threading, time
from dataclasses import replace
from cqtd.calibration import default_geometry
from cqtd.planning.worker import ProcessPlanner
from planner_worker_helpers import Scripted
from team_maps import build_map, cell_centres, straight_task

def main():
    made = {}
    def start():
        made["planner"] = ProcessPlanner("scripted", default_geometry(), factory=Scripted())
    if sys.argv[1] == "main":
        start()
    else:                     # started from a thread that then ends
        thread = threading.Thread(target=start)
        thread.start()
        thread.join()
    planner = made["planner"]
    task = straight_task((1.0, 2.0), (3.0, 2.0), -0.5 * math.pi)
    emap = build_map((4.0, 4.0), 0.1)
    res = planner.plan(emap, task, 30.0)
    print(planner.worker_pid, res.info.get("pid"), flush=True)
    if sys.argv[2] == "busy":
        planner.plan(emap, replace(task, scenario="hang"), 3600.0)
    time.sleep(3600.0)

if __name__ == "__main__":
    main()
"""


@pytest.mark.parametrize("where, work", [("main", "busy"), ("thread", "idle"),
                                         ("thread", "busy")])
def test_the_worker_dies_with_its_parent(tmp_path, where, work):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    busy = tmp_path / "busy"
    env = dict(os.environ, PLANNER_WORKER_BUSY_FILE=str(busy),
               PYTHONPATH=os.pathsep.join([str(HELPERS)]
                                          + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    parent = subprocess.Popen([sys.executable, str(script), where, work], env=env,
                              stdout=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([parent.stdout], [], [], 60.0)
        assert ready, "the parent did not report its worker"
        worker_pid, answered_by = (int(v) for v in parent.stdout.readline().split())
        assert answered_by == worker_pid, "the worker outlives the thread that started it"
        if work == "busy":
            wait_until(busy.exists, 30.0, "the worker to start planning")
        assert not gone(worker_pid)
        parent.kill()
        parent.wait(10.0)
        wait_until(lambda: gone(worker_pid), 5.0, "the orphaned worker to exit")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10.0)


def test_describe_exit():
    assert describe_exit(-9) == "killed by SIGKILL"
    assert describe_exit(0) == "exit code 0"
    assert describe_exit(None) == "still running"


# ------------------------------------------------------------------ the shipped planner
@pytest.fixture(scope="module")
def cqtd_worker():
    from cqtd.calibration import default_geometry

    with ProcessPlanner("cqtd", default_geometry()) as planner:
        yield planner


def test_the_shipped_cqtd_planner_runs_in_the_worker(cqtd_worker, geom):
    assert cqtd_worker.name == "cqtd"
    emap = flat_map()
    res = cqtd_worker.plan(emap, TASK, 20.0)
    assert res.success, res.message
    check = check_plan(emap, geom, TASK, res.plan)
    assert check.valid, check.reasons


def test_a_1e30_map_fails_clearly_and_the_cqtd_worker_lives(cqtd_worker):
    """In-process, this map kills the cqtd planner's process with SIGSEGV inside
    torch.autograd.grad; through the worker it is rejected before the planner sees it."""
    pid = cqtd_worker.worker_pid
    res = cqtd_worker.plan(garbage_map(1e30), TASK, 20.0)
    assert not res.success
    assert res.info["worker"] == "map rejected", res.message
    assert "outside the physical range" in res.message and "1e+30" in res.message
    assert cqtd_worker.worker_pid == pid and not gone(pid)
    assert cqtd_worker.plan(flat_map(), TASK, 20.0).success


def test_a_missing_cqtd_model_raises_what_make_planner_raises(geom, tmp_path):
    with pytest.raises((ValueError, OSError)) as err:
        ProcessPlanner("cqtd", geom, {"model_dir": str(tmp_path / "no_model")})
    assert "no_model" in str(err.value)
