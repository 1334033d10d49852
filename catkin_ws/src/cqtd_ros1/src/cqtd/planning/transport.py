"""One transport goal's loop, ROS-free: ``team_planner_node`` runs it on the team, and
``cqtd.execution`` (the benchmark's closed-loop runs) runs the same code.

``Transport`` holds the goal loop's decisions and nothing else: no threads, no clock of its own,
no planner calls. Its driver (the node: subscribers, action server, the planner's worker
process, publishing; or the simulated closed loop) feeds it inputs, each with the time it
arrived, and acts on what it asks:

- ``on_pose`` (a robot's fused pose), ``on_map`` / ``reject_map``, ``on_safety`` (the payload
  monitor's verdict), ``on_mux`` (which source drives a robot: teleop or not),
  ``request_replan`` (a person asks), ``start`` (a new goal), ``preempt``;
- ``tick(now)``: the shared progress clock, at the node's rate; it returns what
  ``/team/progress`` says and takes the time-driven decisions;
- ``request``: the plan it wants (a ``PlanRequest``: the task from where the team stands, the
  map, the time budget, why); the driver plans it and hands back ``on_plan_result``.

States (``state``), each change logged in ``decisions`` with its time and reason:

``idle`` no goal; ``waiting for inputs`` a goal waits (up to ``wait_for_inputs`` s) for a map,
fresh poses of both robots and a team that is not STOPped (start-up settling): then
``planning`` (the first plan; its failure aborts the goal), ``following`` (the clock runs; the
team holds while a person drives, and on the hand-back replans from where it stands before it
moves), ``replanning`` (the team strayed more than ``replan_deviation``, the map changed under
the remaining path, teleop handed back, or someone asked; cooldown and ``max_replans`` gate
the first two), ``holding`` (a replan failed: the team holds the old plan's clock and the replan
is retried after ``replan_cooldown`` while replans are left), ``done`` (the clock completed the
plan with the payload at the goal), ``aborted`` (``reason``: a NaN goal, an input missing past
the wait, the first plan failed, no replan left, a latched STOP with the monitor's reasons, or
no safety verdict within ``safety_timeout``), ``preempted``.
"""

import math
from dataclasses import dataclass
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple

import numpy as np
from pydantic import Field

from cqtd.calibration import TeamGeometry
from cqtd.io.task_file import Task
from cqtd.planning.base import Planner, PlanResult
from cqtd.planning.executive import ExecutiveConfig, StepResult, TransportExecutive
from cqtd.planning.worker import DEFAULT_KILL_GRACE_S
from cqtd.terrain.elevation_map import ElevationMap

IDLE = "idle"
WAITING = "waiting for inputs"
PLANNING = "planning"
FOLLOWING = "following"
REPLANNING = "replanning"
HOLDING = "holding"
DONE = "done"
ABORTED = "aborted"
PREEMPTED = "preempted"
#: The states in which a goal is over.
ENDED = (IDLE, DONE, ABORTED, PREEMPTED)

STOP_LEVEL = 2   # cqtd.safety.monitor.SafetyLevel.STOP, cqtd_ros1/SafetyStatus.STOP


class TransportConfig(ExecutiveConfig):
    """config/planner.yaml: the executive's settings, the goal loop's, and the node's plumbing
    (robots, map source, worker) -- the one schema of team_planner_node."""

    renamed_keys: ClassVar[Dict[str, str]] = {"pose_timeout": "pose_hold_s"}

    robots: List[str] = Field(["go1_a", "go1_b"], min_length=2, max_length=2,
                              description="robot 1 and robot 2 namespaces (relative: beside "
                                          "this node's namespace)")
    calibration_dir: str = Field("", description="'' = the repository's calibration/")
    map_file: str = Field("", description="SPEC 3 .npz; '' = use map_topic")
    map_topic: str = Field("/elevation_map", description="grid_map_msgs/GridMap topic")
    map_layer: str = Field("elevation", min_length=1)
    rate: float = Field(20.0, ge=5.0, le=100.0, description="Hz, progress clock and state")
    pose_hold_s: float = Field(0.3, gt=0.0, le=5.0, description="s: older fused poses hold "
                                                                 "the clock")
    safety_timeout: float = Field(0.3, gt=0.0, le=5.0, description="s")
    wait_for_inputs: float = Field(10.0, ge=0.0, le=60.0,
                                   description="s a goal waits for a map and both poses")
    worker_nice: int = Field(0, ge=0, le=19,
                             description="niceness of the planner's worker process")
    kill_grace: float = Field(DEFAULT_KILL_GRACE_S, gt=0.0, le=30.0,
                              description="s past the time budget before the worker is killed")
    map_min_known: float = Field(0.5, ge=0.0, le=1.0,
                                 description="a map with a smaller share of known cells is "
                                             "used, but the diagnostics WARN")


@dataclass(frozen=True)
class PlanRequest:
    """A plan the transport wants: plan ``task`` on ``map`` within ``time_budget`` s.

    Attributes:
        replan: False for a goal's first plan; note: why ("" for the first plan).
        requested_at: s, when it was asked for (the replan cooldown counts from here).
    """

    task: Task
    map: ElevationMap
    goal: Tuple[float, float, float]
    time_budget: float
    replan: bool
    note: str
    requested_at: float


@dataclass(frozen=True)
class Tick:
    """What the shared clock says at one tick (``cqtd_ros1/TeamProgress``).

    Attributes:
        plan_id, t_ref (s along the plan), rate (its rate; 0 held); active: the team may move
        (false while planning, held by a person or after the goal); done: this tick completed
        the goal. xy, yaw: the fresh fused poses ([2, 2], [2]) or None.
    """

    plan_id: str
    t_ref: float
    rate: float
    active: bool
    done: bool
    xy: Optional[np.ndarray]
    yaw: Optional[np.ndarray]


@dataclass(frozen=True)
class Verdict:
    """The payload monitor's last verdict as the planner received it."""

    level: int
    latched: bool
    reasons: Tuple[str, ...]
    received: float


@dataclass(frozen=True)
class Decision:
    """One change of state: at ``t`` (s) the transport went to ``state`` because ``reason``."""

    t: float
    state: str
    reason: str


class Transport:
    """One transport goal at a time (see the module docstring).

    Args:
        config: planner.yaml (``TransportConfig``).
        geometry: the team.
        planner: the executive's planner (named in diagnostics; the driver runs the plans).
    """

    def __init__(self, config: TransportConfig, geometry: TeamGeometry,
                 planner: Optional[Planner]) -> None:
        self.cfg = config
        self.executive = TransportExecutive(config, geometry, planner)  # type: ignore[arg-type]
        self.map: Optional[ElevationMap] = None
        self.map_error = ""
        self.poses: List[Optional[Tuple[float, float, float, float]]] = [None, None]
        self.safety: Optional[Verdict] = None
        self.mux_active = ["", ""]
        self.handback_pending = False   # teleop handed back: replan before moving again
        self.state = IDLE
        self.reason = ""
        self.plan_id = ""
        self.last_step: Optional[StepResult] = None
        self.last_failure = ""          # why the last plan failed ("" after a success)
        self.decisions: List[Decision] = []
        self.request: Optional[PlanRequest] = None
        self._goal: Optional[Tuple[float, float, float]] = None
        self._budget = config.time_budget
        self._deadline = 0.0
        self._last_request_at = -math.inf

    # ----------------------------------------------------------------- inputs
    def on_pose(self, i: int, now: float, x: float, y: float, yaw: float) -> bool:
        """Robot ``i``'s fused pose, received at ``now``; False (dropped) if not finite."""
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            return False
        self.poses[i] = (float(now), float(x), float(y), float(yaw))
        return True

    def on_map(self, now: float, emap: ElevationMap) -> str:
        """A new map: "" when it is taken, else why it is rejected (the last map stays). Taken
        while following, it asks for a replan when it blocks the rest of the plan."""
        if not np.isfinite(emap.elevation).any():
            return self.reject_map("map is entirely unknown (all NaN)")
        self.map, self.map_error = emap, ""
        if self.state == FOLLOWING and self.executive.map_blocks_remaining_path(emap):
            self.executive.request_replan("the map changed under the remaining path")
        return ""

    def reject_map(self, reason: str) -> str:
        """A map that could not be used (the driver could not decode it, or ``on_map``)."""
        self.map_error = reason
        return reason

    def on_safety(self, now: float, level: int, latched: bool,
                  reasons: Sequence[str] = ()) -> None:
        self.safety = Verdict(int(level), bool(latched), tuple(reasons), float(now))

    def on_mux(self, i: int, active: str) -> None:
        """Which source drives robot ``i`` (``cmd_mux``'s active input)."""
        prev, self.mux_active[i] = self.mux_active[i], active
        if prev == "teleop" and active != "teleop" and self.executive.plan is not None:
            # Handing back to autonomy continues from where the team is, not where it was:
            # the clock stays inactive until the replan.
            self.handback_pending = True

    def request_replan(self, reason: str = "requested") -> Tuple[bool, str]:
        """Someone asks for a replan: (taken, message)."""
        if self.state != FOLLOWING:
            return False, "no transport in progress"
        self.executive.request_replan(reason)
        return True, "replan requested"

    def start(self, now: float, goal: Tuple[float, float, float],
              time_budget: Optional[float] = None, any_yaw: bool = False) -> None:
        """A new goal: the payload at (x, y, psi); ``any_yaw`` (or psi NaN with it) = any
        yaw. ``time_budget`` s per planning call (None or <= 0: the config's)."""
        x, y, psi = (float(v) for v in goal)
        self._goal = (x, y, float("nan") if any_yaw else psi)
        self._budget = time_budget if time_budget is not None and time_budget > 0 \
            else self.cfg.time_budget
        self.request = None
        if not (math.isfinite(x) and math.isfinite(y)) or (not any_yaw
                                                             and not math.isfinite(psi)):
            self._set(now, ABORTED, "goal holds NaN or infinite values")
            return
        self._deadline = now + self.cfg.wait_for_inputs
        self._set(now, WAITING, "")
        self._wait(now)

    def preempt(self, now: float) -> None:
        self.request = None
        self._set(now, PREEMPTED, "preempted")

    def on_plan_result(self, now: float, request: PlanRequest, result: PlanResult,
                       plan_id: str = "") -> bool:
        """The driver's result for ``request`` (finished at ``now``); False when it no longer
        counts (the goal ended or changed meanwhile). On success the plan becomes current as
        ``plan_id`` and the clock restarts at ``now``."""
        if request is not self.request:
            return False
        self.request = None
        self.executive.adopt(request.requested_at, now, request.goal, result,
                             replan=request.replan)
        self.last_failure = "" if result.success else result.message
        if result.success and result.plan is not None:
            self.handback_pending = False
            self.plan_id = plan_id
            self._set(now, FOLLOWING, request.note)
        elif not request.replan:
            self._set(now, ABORTED, "planning failed: %s" % result.message)
        else:
            self._set(now, HOLDING, "replan failed: %s" % result.message)
        return True

    def wants(self, request: Optional[PlanRequest]) -> bool:
        """Whether ``request`` is still the one asked for (its plan would be taken)."""
        return request is not None and request is self.request

    # ------------------------------------------------------------------ state
    @property
    def teleop(self) -> bool:
        return "teleop" in self.mux_active

    @property
    def active(self) -> bool:
        """Following a plan (the trackers may move)."""
        return self.state == FOLLOWING

    @property
    def planning(self) -> bool:
        return self.request is not None

    @property
    def goal(self) -> Optional[Tuple[float, float, float]]:
        return self._goal

    def fresh_robots(self, now: float) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """Both robots' fused xy [2, 2] and yaw [2], or (None, None) when either is older than
        ``pose_hold_s``."""
        poses = self.poses
        if any(p is None or now - p[0] > self.cfg.pose_hold_s for p in poses):
            return None, None
        return (np.array([[p[1], p[2]] for p in poses]),  # type: ignore[index]
                np.array([p[3] for p in poses]))  # type: ignore[index]

    def safety_stop(self, now: float) -> bool:
        """No verdict, an old one, or STOP: the clock holds."""
        s = self.safety
        return s is None or now - s.received > self.cfg.safety_timeout or s.level == STOP_LEVEL

    def stop_reason(self, now: float) -> str:
        """Why the goal must end: a latched STOP (with the monitor's reasons) or no safety
        verdict; "" while the team may go on (an unlatched start-up STOP only holds)."""
        s = self.safety
        if s is None:
            return ""
        age = now - s.received
        if age > self.cfg.safety_timeout:
            return "no safety verdict for %.2f s (payload_monitor dead?)" % age
        if s.level == STOP_LEVEL and s.latched:
            causes = [r[len("STOP: "):] for r in s.reasons if r.startswith("STOP: ")]
            return "team STOP: " + ("; ".join(causes) or "; ".join(s.reasons))
        return ""

    def missing_input(self, now: float) -> str:
        """What a goal still waits for ("" = nothing): a map, both fresh poses, a team that is
        not stopped (start-up settling, or a cause that keeps it STOP)."""
        if self.map is None:
            return "map (%s)" % (self.map_error or "none received")
        if self.fresh_robots(now)[0] is None:
            return "fresh poses of both robots"
        if self.safety_stop(now):
            s = self.safety
            return "team ready to move (%s)" % ("no safety verdict" if s is None
                                                else "; ".join(s.reasons) or "STOP")
        return ""

    # ------------------------------------------------------------------ clock
    def tick(self, now: float) -> Tick:
        """The shared clock at ``now`` and the decisions due: start planning once the inputs
        are there, end the goal on a latched STOP, complete it, replan, retry a failed replan."""
        xy, yaw = self.fresh_robots(now)
        if self.state == WAITING:
            self._wait(now)
        elif self.state in (PLANNING, FOLLOWING, REPLANNING, HOLDING):
            stop = self.stop_reason(now)
            if stop:
                self.request = None
                self._set(now, ABORTED, stop + " (clear_stop, then send the goal again: it "
                                               "plans from where the team stands)")
        ex = self.executive
        held_by_person = self.teleop or self.handback_pending
        if self.state == FOLLOWING and ex.plan is not None:
            step = ex.step(now, xy, hold=self.safety_stop(now) or held_by_person)
            self.last_step = step
            out = Tick(self.plan_id, step.t_ref, step.rate, not step.done and not held_by_person,
                       step.done, xy, yaw)
            why = "teleop handed back" if self.handback_pending and not self.teleop \
                else step.replan
            if step.done:
                self._set(now, DONE, "goal reached")
            elif why and xy is not None:
                self._ask(now, xy, yaw, REPLANNING, why)
            return out
        if self.state == HOLDING and xy is not None \
                and now - self._last_request_at >= self.cfg.replan_cooldown:
            if ex.replans >= self.cfg.max_replans:
                self._set(now, ABORTED, "%s; no replan left (max_replans %d)"
                          % (self.reason, self.cfg.max_replans))
            else:
                self._ask(now, xy, yaw, REPLANNING, "retry after " + self.reason)
        return Tick(self.plan_id, ex.clock.t_ref if ex.plan is not None else 0.0, 0.0, False,
                    False, xy, yaw)

    # -------------------------------------------------------------- internals
    def _wait(self, now: float) -> None:
        missing = self.missing_input(now)
        if not missing:
            self.executive.clear()
            self.last_step = None
            xy, yaw = self.fresh_robots(now)
            self._ask(now, xy, yaw, PLANNING, "")
        elif now > self._deadline:
            self._set(now, ABORTED, "no %s within %.1f s" % (missing, self.cfg.wait_for_inputs))

    def _ask(self, now: float, xy: np.ndarray, yaw: np.ndarray, state: str, note: str) -> None:
        assert self._goal is not None and self.map is not None
        goal = self._goal
        self.request = PlanRequest(self.executive.task_from(xy, yaw, goal), self.map, goal,
                                   self._budget, state != PLANNING, note, now)
        self._last_request_at = now
        self._set(now, state, note)

    def _set(self, now: float, state: str, reason: str) -> None:
        self.state, self.reason = state, reason
        self.decisions.append(Decision(float(now), state, reason))
