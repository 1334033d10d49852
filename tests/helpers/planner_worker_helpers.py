"""Picklable planner factories for test_planner_worker.py: a planner whose behaviour each task
chooses by its ``scenario`` label, and factories that fail to build one. They live in their own
module so the spawned worker imports only this (not pytest and the test module)."""

import os
import resource
import signal
import time

import numpy as np

from cqtd.planning.base import Plan, PlanResult


class ModelFileError(ValueError):
    """Stands in for a model-loading error type the caller's process has not imported."""


class ScriptedPlanner:
    """Answers by ``task.scenario``: "segv" / "abort" / "exit" end the process that way,
    "hang" sleeps an hour (after creating the file ``$PLANNER_WORKER_BUSY_FILE``, if set),
    "raise" raises; anything else is a two-state plan from the start
    whose ``info`` holds the worker's pid, the map object's id and its highest cell."""

    name = "scripted"

    def plan(self, emap, task, time_budget_s):
        kind = task.scenario
        if kind in ("segv", "abort"):
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))   # no core file from the test
            if kind == "segv":
                os.kill(os.getpid(), signal.SIGSEGV)
            os.abort()
        if kind == "exit":
            os._exit(3)
        if kind == "hang":
            busy = os.environ.get("PLANNER_WORKER_BUSY_FILE")
            if busy:
                open(busy, "w").close()
            time.sleep(3600.0)
        if kind == "raise":
            raise RuntimeError("scripted failure")
        x, y, psi = task.start
        u = 0.6 * np.array([np.cos(psi), np.sin(psi)])
        xy = np.array([[[x, y] - u, [x, y] + u]] * 2)
        yaw = np.array([task.start_headings] * 2)
        return PlanResult(True, Plan(np.array([0.0, 1.0]), xy, yaw), 0.001, "",
                          {"pid": os.getpid(), "map_id": id(emap),
                           "max_height": float(np.nanmax(emap.elevation))})


class Scripted:
    """factory(geometry) -> ScriptedPlanner, after ``delay_s`` (a slow model load)."""

    def __init__(self, delay_s: float = 0.0):
        self.delay_s = delay_s

    def __call__(self, geometry):
        if self.delay_s:
            time.sleep(self.delay_s)
        return ScriptedPlanner()


class FailingStart:
    """factory(geometry) that raises ``kind`` ("missing": FileNotFoundError, "model":
    ModelFileError, "segv": the process dies) instead of building a planner."""

    def __init__(self, kind: str):
        self.kind = kind

    def __call__(self, geometry):
        if self.kind == "missing":
            raise FileNotFoundError("no such model folder: /models/nowhere")
        if self.kind == "model":
            raise ModelFileError("weights.pt is corrupt")
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        os.kill(os.getpid(), signal.SIGSEGV)
        raise AssertionError("unreachable")
