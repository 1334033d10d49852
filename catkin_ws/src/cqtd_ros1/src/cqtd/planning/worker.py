"""A planner run in a separate, persistent worker process, so that it can neither crash nor stall
its caller.

``ProcessPlanner`` keeps the ``Planner`` protocol (``.name``, ``.plan(emap, task,
time_budget_s) -> PlanResult``) and forwards each task over a pipe to one worker process
(multiprocessing's ``spawn`` start method: the worker imports its own torch, nothing is forked
from the caller's threads). The worker builds the planner once (``make_planner``, the model is
loaded once), lowers its own CPU priority (``nice``) so the caller's control loops keep the
CPU, checks every map against ``MAX_ABS_HEIGHT_M`` before a planner sees it, and answers.

What the caller gets back, always within ``time_budget_s + kill_grace_s`` of the call (plus the
time to send the map once, ~10 ms for 2000 x 2000 cells):

* the planner's own ``PlanResult`` (``planning_time_s`` is the caller's wall time for the call;
  ``info["worker_planning_time_s"]`` the planner's own). The planner is given what is left of
  ``time_budget_s`` when its request is sent (all of it, unless a fresh worker was starting);
* a failed result (``success`` False, ``message`` why, like the planners' own failures) when
  the planner overran (the worker is SIGKILLed), the worker died (a segfault: the signal is
  named), the planner raised, the map is garbage, or a fresh worker is not ready yet;
  ``info["worker"]`` says which: ``"overrun"``, ``"died"`` (with ``info["exitcode"]``),
  ``"raised"``, ``"map rejected"``, ``"starting"``, ``"start failed"``, ``"closed"`` or
  ``"bad budget"``. After an overrun or a death a fresh worker starts at once in the
  background, so a call that comes a start-up time later finds it ready.

The worker dies with its parent, SIGKILL included: ``PR_SET_PDEATHSIG`` (Linux, when the worker
is started from the main thread: the kernel ties the signal to the starting thread), a thread
that polls the parent's pid every ``PARENT_POLL_S``, and the end of its pipe while it waits.
It ignores SIGINT (a terminal's Ctrl-C is its parent's to act on). A caller started as a
script (a ROS node) is not re-run in the worker (see ``_main_script_hidden``); a caller started
as a module (``python -m``) is re-imported there as ``__mp_main__``, as ``spawn`` does: its work
belongs under ``if __name__ == "__main__"``.
"""

import atexit
import contextlib
import ctypes
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
import traceback
import weakref
from dataclasses import replace
from typing import Any, Callable, Dict, Iterator, Optional, Tuple

from cqtd.calibration import TeamGeometry
from cqtd.io.task_file import Task
from cqtd.planning.base import Planner, PlanResult
from cqtd.planning.registry import ConfiguredPlanner
from cqtd.terrain.elevation_map import ElevationMap, MapError

#: s, how often a start-up wait asks its ``stop`` callable (a node shutting down).
STOP_POLL_S = 0.2
#: niceness the worker adds to its own (0 = none, 19 = the lowest priority).
DEFAULT_NICE = 10
#: s past the time budget the caller waits for an answer before it kills the worker.
DEFAULT_KILL_GRACE_S = 1.0
#: s the constructor waits for the worker to build its planner (the cqtd planner takes a few s
#: to import torch and load its model; a loaded machine many times that).
DEFAULT_START_TIMEOUT_S = 120.0
#: s between the worker's checks that its parent is alive.
PARENT_POLL_S = 0.2
#: s ``close`` waits for the worker to leave on its own before it kills it.
CLOSE_WAIT_S = 2.0

_PR_SET_PDEATHSIG = 1   # linux/prctl.h


class PlannerWorkerError(OSError):
    """The worker process could not start its planner (it died, or did not answer in time).
    An ``OSError``, so a caller that falls back on a planner it cannot load (``ValueError`` /
    ``OSError`` from ``make_planner``) also falls back here."""


def describe_exit(exitcode: Optional[int]) -> str:
    """A process's exit as words: ``killed by SIGSEGV``, ``exit code 3``."""
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            return "killed by %s" % signal.Signals(-exitcode).name
        except ValueError:
            return "killed by signal %d" % -exitcode
    return "exit code %d" % exitcode


# --------------------------------------------------------------------------- the worker side
def _die_with_parent(parent_pid: int, use_pdeathsig: bool) -> None:
    if use_pdeathsig and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass   # the polling thread below still ends the worker
    if os.getppid() != parent_pid:   # the parent died before the line above took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _portable_error(err: BaseException) -> Tuple[str, str, str, str]:
    """(module, class name, message, traceback) of the nearest class of ``err`` the parent can
    rebuild without importing the planner's modules (builtins and the light core ones)."""
    safe = ("builtins", "cqtd.planning.registry", "cqtd.terrain.elevation_map",
            "cqtd.planning.worker")
    cls = next(c for c in type(err).__mro__ if c.__module__ in safe)
    message = str(err) if cls is type(err) else "%s: %s" % (type(err).__name__, err)
    return cls.__module__, cls.__qualname__, message, traceback.format_exc()


def _worker_main(conn: Any, factory: Callable[[TeamGeometry], Planner], geometry: TeamGeometry,
                 nice: int, parent_pid: int, use_pdeathsig: bool) -> None:
    """The worker process: build the planner, then answer ("plan", seq, map, task, budget)
    requests with ("result", seq, PlanResult) until "close" or the pipe closes."""
    _die_with_parent(parent_pid, use_pdeathsig)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # a terminal's Ctrl-C is the parent's to act on
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    try:
        planner = factory(geometry)
    except BaseException as err:  # report anything, even SystemExit: the parent decides
        conn.send(("error", _portable_error(err)))
        return
    conn.send(("ready", str(planner.name)))
    emap: Optional[ElevationMap] = None
    map_error = ""
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request[0] != "plan":
            return
        _, seq, new_map, task, budget = request
        t0 = time.monotonic()
        if new_map is not None:
            try:  # rebuilt, so validated here: a bad map never reaches the planner
                emap, map_error = ElevationMap(*new_map), ""
            except MapError as err:
                emap, map_error = None, str(err)
        if emap is None:
            result = PlanResult(False, None, time.monotonic() - t0,
                                "map rejected: %s" % map_error, {"worker": "map rejected"})
        else:
            try:
                result = planner.plan(emap, task, budget)
            except Exception as err:  # the protocol says never; the worker survives it anyway
                result = PlanResult(False, None, time.monotonic() - t0,
                                    "planner %s raised %s: %s"
                                    % (planner.name, type(err).__name__, err),
                                    {"worker": "raised"})
        try:
            conn.send(("result", seq, result))
        except Exception as err:  # e.g. info that does not pickle
            conn.send(("result", seq, PlanResult(
                False, None, result.planning_time_s,
                "the planner's result cannot be sent back (%s: %s)" % (type(err).__name__, err),
                {"worker": "raised"})))


# --------------------------------------------------------------------------- the caller side
def _rebuild_error(module: str, qualname: str, message: str) -> BaseException:
    mod = sys.modules.get(module)
    cls = getattr(mod, qualname, None) if mod is not None else None
    if isinstance(cls, type) and issubclass(cls, BaseException):
        try:
            return cls(message)
        except Exception:
            pass
    return PlannerWorkerError(message)


@contextlib.contextmanager
def _main_script_hidden() -> Iterator[None]:
    """Start a ``spawn`` child without re-running the caller's main *script* in it.

    ``spawn`` re-executes ``__main__`` from its file in the child when the caller was started as
    a script (a ROS node). The worker needs nothing from it (its target and factory live in
    importable modules), and re-running a node script there costs its imports and can fail: a
    catkin devel space puts the package's src folder first on sys.path after the parent's first
    import, so the child finds ``cqtd_ros1`` without its generated ``msg``. Without a
    ``__file__`` on the main module, spawn skips that step (multiprocessing.spawn.
    get_preparation_data); it is put back at once."""
    main = sys.modules.get("__main__")
    hide = main is not None and getattr(main, "__spec__", None) is None \
        and "__file__" in vars(main)
    saved = vars(main).pop("__file__") if hide else None
    try:
        yield
    finally:
        if hide:
            main.__file__ = saved  # type: ignore[union-attr]


#: The workers of this process not yet killed or closed (ended at exit).
_LIVE: "weakref.WeakSet[_Worker]" = weakref.WeakSet()


@atexit.register
def _kill_workers_at_exit() -> None:
    """At interpreter exit, before multiprocessing joins its non-daemonic children (atexit runs
    last-registered first; this module imports multiprocessing before it registers)."""
    for worker in list(_LIVE):
        with contextlib.suppress(Exception):
            worker.kill()


class _Worker:
    """One started worker process and the caller's end of its pipe."""

    def __init__(self, ctx: Any, factory: Callable[[TeamGeometry], Planner],
                 geometry: TeamGeometry, nice: int):
        self.conn, child = ctx.Pipe(duplex=True)
        main = threading.current_thread() is threading.main_thread()
        # not daemonic, so that its planner may start processes of its own (the cqtd planner's
        # parallel search); it still dies with this process (see _die_with_parent), and
        # _kill_workers_at_exit ends the live ones before multiprocessing joins them
        self.process = ctx.Process(target=_worker_main, name="planner-worker", daemon=False,
                                   args=(child, factory, geometry, nice, os.getpid(), main))
        with _main_script_hidden():
            self.process.start()
        child.close()   # the worker holds the only other end: its death is EOF here
        _LIVE.add(self)
        self.name: Optional[str] = None   # the planner's name, once ready
        self.error: Optional[Tuple[str, str, str, str]] = None  # its start-up failure
        self.sent_map: Optional[ElevationMap] = None  # the map the worker holds

    def wait(self, deadline: float) -> bool:
        """Whether the worker has something to read (or has died) before ``deadline``
        (``time.monotonic()``)."""
        timeout = max(0.0, deadline - time.monotonic())
        return bool(multiprocessing.connection.wait([self.conn, self.process.sentinel],
                                                    timeout))

    def receive(self) -> Optional[Tuple]:
        """The next message, or None when the worker has gone (then it is reaped)."""
        try:
            if self.conn.poll():
                return self.conn.recv()
        except (EOFError, OSError):
            pass
        self.process.join(CLOSE_WAIT_S)
        return None

    def wait_ready(self, deadline: float, stop: Optional[Callable[[], bool]] = None
                   ) -> Optional[bool]:
        """True once ready, False when it failed or died starting (``error`` set), None if
        still starting at ``deadline`` or once ``stop()`` is true (asked every
        ``STOP_POLL_S``)."""
        while self.name is None and self.error is None:
            if stop is not None and stop():
                return None
            until = deadline if stop is None else min(deadline, time.monotonic() + STOP_POLL_S)
            if not self.wait(until):
                if time.monotonic() >= deadline:
                    return None
                continue
            msg = self.receive()
            if msg is None:
                self.error = ("cqtd.planning.worker", "PlannerWorkerError",
                              "the planner worker died while starting (%s)"
                              % describe_exit(self.process.exitcode), "")
            elif msg[0] == "ready":
                self.name = msg[1]
            elif msg[0] == "error":
                self.error = msg[1]
                self.process.join(CLOSE_WAIT_S)
        return self.name is not None

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(CLOSE_WAIT_S)
        self.conn.close()
        _LIVE.discard(self)

    def close(self) -> None:
        try:
            self.conn.send(("close",))
        except (OSError, ValueError):
            pass
        self.process.join(CLOSE_WAIT_S)
        self.kill()


class ProcessPlanner:
    """A registry planner run in a persistent worker process (see the module docstring).

    Args:
        name: the registry name of the planner (``make_planner(name, geometry, settings)``
            builds it, in the worker).
        geometry: the team geometry.
        settings: the planner's config overrides, as for ``make_planner``.
        nice: niceness the worker adds to its own, 0..19 (default ``DEFAULT_NICE`` = 10).
        kill_grace_s: s past a call's time budget before the worker is killed (default 1.0).
        start_timeout_s: s the constructor waits for the worker's planner (default 120).
        factory: a picklable ``factory(geometry) -> Planner`` that replaces
            ``ConfiguredPlanner(name, settings)`` (for tests).
        stop: asked while the constructor waits (every ``STOP_POLL_S``): once it is true the
            worker is killed and ``PlannerWorkerError`` raised (a node shutting down mid-start:
            rospy's SIGINT sets ``rospy.is_shutdown``, which the wait did not see).

    Raises (from the constructor, which waits until the worker's planner is built): the
    exception ``make_planner`` raised in the worker, with its message (``UnknownPlannerError``,
    ``PlannerSettingsError``, ``ValueError`` for a model that does not load, ``OSError`` for a
    missing file; a type defined in a module the caller has not imported, such as
    ``CheckpointError``, arrives as its nearest builtin base, ``ValueError``, with the type's
    name in the message), or ``PlannerWorkerError`` when the worker died or did not answer
    within ``start_timeout_s``.

    Calls are serialised; ``close()`` (or leaving a ``with`` block) stops the worker.
    """

    def __init__(self, name: str, geometry: TeamGeometry,
                 settings: Optional[Dict[str, Any]] = None, *, nice: int = DEFAULT_NICE,
                 kill_grace_s: float = DEFAULT_KILL_GRACE_S,
                 start_timeout_s: float = DEFAULT_START_TIMEOUT_S,
                 factory: Optional[Callable[[TeamGeometry], Planner]] = None,
                 stop: Optional[Callable[[], bool]] = None):
        if not (isinstance(nice, int) and 0 <= nice <= 19):
            raise ValueError("nice must be an integer in 0..19, got %r" % (nice,))
        if not (kill_grace_s >= 0.0 and start_timeout_s > 0.0):
            raise ValueError("kill_grace_s must be >= 0 and start_timeout_s > 0 (s), got %r, %r"
                             % (kill_grace_s, start_timeout_s))
        self.name = name
        self.geometry = geometry
        self.nice = nice
        self.kill_grace_s = float(kill_grace_s)
        self._factory = factory if factory is not None else ConfiguredPlanner(
            name, dict(settings or {}))
        self._ctx = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        self._seq = 0
        self._aborting = False
        self._worker: Optional[_Worker] = _Worker(self._ctx, self._factory, geometry, nice)
        ready = self._worker.wait_ready(time.monotonic() + float(start_timeout_s), stop)
        if not ready:
            worker, self._worker = self._worker, None
            worker.kill()
            if ready is None and stop is not None and stop():
                raise PlannerWorkerError("planner %s: its start was abandoned (asked to stop)"
                                         % name)
            if ready is None:
                raise PlannerWorkerError("planner %s: its worker did not start within %g s"
                                         % (name, start_timeout_s))
            module, qualname, message, trace = worker.error  # type: ignore[misc]
            cause = PlannerWorkerError("in the planner worker:\n" + trace) if trace else None
            raise _rebuild_error(module, qualname, message) from cause
        self.name = self._worker.name or name

    # ------------------------------------------------------------------ lifecycle
    @property
    def worker_pid(self) -> Optional[int]:
        """The current worker's pid (None once closed)."""
        worker = self._worker
        return worker.process.pid if worker is not None else None

    def close(self) -> None:
        """Stop the worker (it is killed if it does not leave within ``CLOSE_WAIT_S``)."""
        with self._lock:
            worker, self._worker = self._worker, None
            if worker is not None:
                worker.close()

    def __enter__(self) -> "ProcessPlanner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _restart(self) -> None:
        """Kill the current worker, start a fresh one (it gets ready in the background)."""
        if self._worker is not None:
            self._worker.kill()
        self._aborting = False
        self._worker = _Worker(self._ctx, self._factory, self.geometry, self.nice)

    def abort(self) -> None:
        """From any thread: kill the worker now. A call in flight returns at once, failed
        (``info["worker"]`` ``"aborted"``); the next call starts a fresh worker. For a caller
        that no longer wants the answer (another planner won the race)."""
        worker = self._worker
        if worker is not None and worker.process.is_alive():
            self._aborting = True
            worker.process.kill()

    # ------------------------------------------------------------------ planning
    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        """Plan ``task`` on ``emap`` in the worker; returns within ``time_budget_s +
        kill_grace_s`` s (see the module docstring for the failed results)."""
        with self._lock:
            t0 = time.monotonic()

            def failed(message: str, kind: str, **info: Any) -> PlanResult:
                return PlanResult(False, None, time.monotonic() - t0, message,
                                  dict(info, worker=kind))

            if not (math.isfinite(time_budget_s) and time_budget_s > 0.0):
                return failed("time budget %r s is not a positive number" % (time_budget_s,),
                              "bad budget")
            budget = float(time_budget_s)
            deadline = t0 + budget + self.kill_grace_s
            if self._worker is None:
                return failed("planner %s is closed" % self.name, "closed")
            if self._worker.error is not None or not self._worker.process.is_alive():
                self._restart()   # it failed to restart, or died while idle: try again
            worker = self._worker
            ready = worker.wait_ready(deadline)
            if ready is None:
                return failed("planner %s: its fresh worker is still starting (waited %.1f s)"
                              % (self.name, time.monotonic() - t0), "starting")
            if not ready:
                return failed("planner %s: its worker failed to start: %s"
                              % (self.name, worker.error[2]), "start failed")  # type: ignore
            budget_left = t0 + budget - time.monotonic()  # after a fresh start
            if budget_left <= 0.0:
                return failed("planner %s: its fresh worker took the whole time budget of "
                              "%.2f s to start" % (self.name, time_budget_s), "starting")
            self._seq += 1
            new_map = None if emap is worker.sent_map else (emap.elevation, emap.resolution,
                                                           emap.origin)
            try:
                worker.conn.send(("plan", self._seq, new_map, task, budget_left))
            except (OSError, ValueError):
                pass   # it died: seen below
            worker.sent_map = emap
            while True:
                if not worker.wait(deadline):
                    self._restart()
                    return failed("planner %s overran its time budget of %.2f s (no answer "
                                  "after %.2f s): its worker was killed and a fresh one is "
                                  "starting" % (self.name, time_budget_s,
                                                time.monotonic() - t0), "overrun")
                msg = worker.receive()
                if msg is None and self._aborting:
                    self._restart()
                    return failed("planner %s: aborted by its caller" % self.name, "aborted")
                if msg is None:
                    exitcode = worker.process.exitcode
                    self._restart()
                    return failed("planner %s: its worker died while planning (%s); a fresh "
                                  "one is starting" % (self.name, describe_exit(exitcode)),
                                  "died", exitcode=exitcode)
                if msg[0] == "result" and msg[1] == self._seq:
                    result: PlanResult = msg[2]
                    info = dict(result.info, worker_planning_time_s=result.planning_time_s)
                    return replace(result, planning_time_s=time.monotonic() - t0, info=info)
