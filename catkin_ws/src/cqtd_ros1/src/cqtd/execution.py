"""Execution success (SPEC section 6): one plan run closed-loop on two simulated Go1s, ROS-free.

``execute_plan`` wires the very core pieces the ROS graph of ``sim.launch`` wires, at the rates
its configs give, on a simulated clock (nothing sleeps, nothing reads a clock):

==================  =====================================================  =========
node                core piece                                             rate
==================  =====================================================  =========
mock_champ_node     ``cqtd.sim.go1.SimGo1`` per robot (lag, slip, noise,    50 Hz
                    drift; seeded)
pose_ekf_node       the fused pose, see *Estimator* below                  50 Hz
team_planner_node   ``cqtd.planning.transport.Transport``: the node's goal  20 Hz
                    loop (waits for inputs, plans, the team's one
                    ``ProgressClock`` held on STOP, replans, aborts on a
                    latched STOP, done at the goal)
tracker_node        ``cqtd.tracking.gate.TrackerGate`` per robot (the       30 Hz
                    node's own gate and ``BodyFrameTracker`` on
                    ``reference.sample_plan`` at the extrapolated ``t_ref``)
payload_monitor     ``cqtd.safety.monitor.PayloadMonitor`` (fused poses,    20 Hz
                    CHAMP health, tracking errors, 3-D with the map)
cmd_mux_node        ``cqtd.command.mux.CommandMux`` per robot (STOP: zero;  30 Hz
                    SLOW: scaled)
champ_bridge_node   ``cqtd.command.bridge.CommandBridge`` per robot         50 Hz
                    (clamp, acceleration ramp, watchdog) and
                    ``ChampHealth``
==================  =====================================================  =========

At equal stamps the components run in the order of the table (the simulated robots first, so
a command reaches the legs one bridge period later, as over ROS). Messages arrive instantly.
The goal loop is the node's own (``Transport``): the team plans once the monitor lets it move,
and the plan it gets is the one under test; a replan the node would make (the team strayed
more than ``replan_deviation``) asks ``replanner`` (the benchmark: the planner under test, with
its time budget) from where the team stands, planned at once on the simulated clock; without
a replanner the replan fails and the team holds, as the node does, until no replan is left
and the goal aborts. A latched STOP aborts the goal and is never cleared (no operator).

*Estimator*: by default (``estimator="complementary"``) a robot's fused pose is dead-reckoned
on its leg odometry's motion and pulled by ``pose_gain`` toward each absolute pose measurement
(the sim's noisy pose source, 10 Hz): a constant-gain filter, about as accurate as the EKF here
(~1-2 cm) at a fraction of its cost. ``estimator="ekf"`` runs ``cqtd.estimation.PoseFilter``
on leg odometry, IMU yaw rate and absolute poses as pose_ekf_node does (about twice the CPU
time of a whole run).

The verdict is judged on the TRUE simulated poses (never the estimates): every simulator step's
team state goes through ``cqtd.team.constraints.evaluate_states`` (SPEC 2: footprints, payload
clearance and pitch, leaving the map or NaN cells = collision); the mount-distance error is the
3-D ``| |m_a - m_b| - D |`` with both robots' heights from the terrain (what
``cqtd.sim.go1.mount_distance`` gives on the sim's true poses) and must stay <= 0.05 m; the true
payload must end within the SPEC 5.3 goal tolerances; and the team must finish (the progress
clock done, both at the goal) within ``time_limit_factor x duration + time_limit_extra_s``.
Everything is deterministic per ``seed``.
"""

import dataclasses
import functools
import math
import os
from dataclasses import dataclass
from typing import List, Literal, Optional, Tuple

import numpy as np
from pydantic import Field

from cqtd.angles import angle_diff, wrap_angle
from cqtd.calibration import DEFAULT_CALIBRATION_DIR, TeamGeometry, load_robot_calibration
from cqtd.checking.checker import Tolerances
from cqtd.command.bridge import BridgeConfig, ChampHealth, CommandBridge, accel_array
from cqtd.command.mux import CommandMux, MuxConfig
from cqtd.config import StrictModel
from cqtd.estimation import planar
from cqtd.estimation.config import EkfConfig
from cqtd.estimation.ekf import PoseFilter
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan, Planner, PlanResult
from cqtd.planning.executive import payload_pose
from cqtd.planning.transport import ABORTED, DONE, Decision, Transport, TransportConfig
from cqtd.safety.monitor import PayloadMonitor, SafetyConfig
from cqtd.sim.go1 import SimConfig, SimGo1, SimState
from cqtd.team.constraints import Violation, describe, evaluate_states
from cqtd.team.kinematics import closed_chain_robots
from cqtd.terrain.elevation_map import ElevationMap
from cqtd.tracking.controller import TrackerConfig
from cqtd.tracking.gate import Progress, TrackerGate
from cqtd.tracking.progress import ProgressConfig

Pose2 = Tuple[float, float, float]

#: Rules that make a true state a collision (the mount distance is judged on its own limit).
COLLISION_MASK = ~(1 << int(Violation.MOUNT_DISTANCE))
#: True states judged per evaluate_states call.
JUDGE_CHUNK = 1000


class ExecutionConfig(StrictModel):
    """Closed-loop execution settings; the nested models are the nodes' own configs (their
    YAML defaults), the rates those of config/*.yaml."""

    sim: SimConfig = Field(default_factory=SimConfig,
                           description="both simulated robots (seed replaced per robot)")
    sim_rate: float = Field(50.0, ge=5.0, le=500.0, description="Hz, simulator step "
                                                                "(mock.yaml rate)")
    estimator: Literal["complementary", "ekf"] = Field(
        "complementary", description="fused pose: odometry + absolute poses at a fixed gain, "
                                     "or the EKF")
    pose_gain: float = Field(0.2, gt=0.0, le=1.0,
                             description="complementary: weight of each absolute pose; 1 = the "
                                         "last pose carried forward by the odometry")
    ekf: EkfConfig = Field(default_factory=EkfConfig, description="ekf.yaml filter")
    planner_rate: float = Field(20.0, ge=5.0, le=100.0, description="Hz, progress clock "
                                                                    "(planner.yaml rate)")
    progress: ProgressConfig = Field(default_factory=ProgressConfig)
    pose_hold_s: float = Field(0.3, gt=0.0, le=5.0,
                               description="s, older fused poses hold the clock (planner.yaml)")
    pose_stale_s: float = Field(0.3, gt=0.0, le=5.0,
                                description="s, older fused poses stop the trackers "
                                            "(tracker.yaml)")
    tracker_rate: float = Field(30.0, ge=20.0, le=200.0, description="Hz (tracker.yaml rate)")
    progress_timeout: float = Field(0.3, gt=0.0, le=2.0, description="s (tracker.yaml)")
    gains: TrackerConfig = Field(default_factory=TrackerConfig, description="tracker.yaml gains")
    monitor_rate: float = Field(20.0, gt=0.0, le=200.0, description="Hz (safety.yaml rate)")
    tracking_timeout: float = Field(0.5, gt=0.0, le=10.0, description="s (safety.yaml)")
    safety: SafetyConfig = Field(default_factory=SafetyConfig,
                                 description="safety.yaml thresholds")
    safety_timeout: float = Field(0.3, gt=0.0, le=5.0,
                                  description="s, planner: an older verdict holds the clock")
    # the planner's goal loop (planner.yaml: the same keys, bounds and defaults)
    replan_deviation: float = TransportConfig.model_fields["replan_deviation"]
    replan_cooldown: float = TransportConfig.model_fields["replan_cooldown"]
    max_replans: int = TransportConfig.model_fields["max_replans"]
    wait_for_inputs: float = TransportConfig.model_fields["wait_for_inputs"]
    mux: MuxConfig = Field(default_factory=MuxConfig, description="mux.yaml")
    bridge: BridgeConfig = Field(default_factory=BridgeConfig, description="bridge.yaml")
    calibration_dir: str = Field("", description="folder with <robot>.yaml (acceleration "
                                                 "limits); '' = the shipped calibration/")
    max_mount_error_m: float = Field(0.05, gt=0.0, le=0.5,
                                     description="m, SPEC 6 limit on the true mount-distance error")
    time_limit_factor: float = Field(2.0, ge=1.0, le=100.0,
                                     description="the run must finish within factor x duration")
    time_limit_extra_s: float = Field(20.0, ge=0.0, le=600.0, description="... + this, s")
    settle_s: float = Field(1.0, ge=0.0, le=10.0,
                            description="s simulated after the finish (or a STOP) before judging")

    def transport_config(self, tol: Tolerances) -> TransportConfig:
        """The planner node's config for this run: its goal loop's settings from here, the
        goal tolerances SPEC 5.3's."""
        return TransportConfig(goal_tolerance=tol.goal_xy_m,
                               goal_yaw_tolerance_deg=math.degrees(tol.goal_yaw_rad),
                               progress=self.progress, rate=self.planner_rate,
                               pose_hold_s=self.pose_hold_s, safety_timeout=self.safety_timeout,
                               replan_deviation=self.replan_deviation,
                               replan_cooldown=self.replan_cooldown,
                               max_replans=self.max_replans,
                               wait_for_inputs=self.wait_for_inputs)


@dataclass(frozen=True)
class ExecutionResult:
    """The verdict on one executed plan (SPEC 6).

    Attributes:
        success: reached and not collided and max_mount_error_m <= the limit and finished in time.
        reached: the true payload ended within the SPEC 5.3 goal tolerances.
        collided: some true state broke a SPEC 2 rule (robot or payload footprint, pitch,
            leaving the map / NaN cells; the mount distance has its own limit).
        max_mount_error_m: the largest true | |m_a - m_b| - D |, m (inf where heights unknown).
        stopped: the safety monitor's STOP fired (it latches: the run ends there).
        duration_s: simulated time until the team finished (or the run ended), s.
        finished: the progress clock completed the plan with the team at the goal.
        goal_error_m: the true payload's final xy distance from the goal, m.
        message: why it failed ("" on success).
        replans: the replans the planner's goal loop made.
        decisions: its changes of state (``cqtd.planning.transport.Decision``), in order.
    """

    success: bool
    reached: bool
    collided: bool
    max_mount_error_m: float
    stopped: bool
    duration_s: float
    finished: bool = False
    goal_error_m: float = float("nan")
    message: str = ""
    replans: int = 0
    decisions: Tuple[Decision, ...] = ()


class _Complementary:
    """Fused pose: dead reckoning on the leg odometry's motion, pulled by ``gain`` toward each
    absolute pose measurement (a constant-gain filter; gain 1 = the last measurement carried
    forward by the odometry)."""

    def __init__(self, gain: float) -> None:
        self.gain = gain
        self.pose: Optional[Pose2] = None
        self._odom: Optional[Pose2] = None

    def update(self, s: SimState) -> Optional[Pose2]:
        if self.pose is not None and self._odom is not None:
            delta = planar.compose(planar.inverse(self._odom), s.odom_pose)
            self.pose = planar.compose(self.pose, delta)
        self._odom = s.odom_pose
        m = s.pose_measurement
        if m is not None:
            if self.pose is None:
                self.pose = m
            else:
                g, p = self.gain, self.pose
                self.pose = (p[0] + g * (m[0] - p[0]), p[1] + g * (m[1] - p[1]),
                             float(wrap_angle(p[2] + g * float(angle_diff(m[2], p[2])))))
        return self.pose


class _Ekf:
    """pose_ekf_node's use of ``PoseFilter`` on one simulated robot."""

    def __init__(self, cfg: EkfConfig, sim: SimGo1) -> None:
        self.filter = PoseFilter(cfg)
        self.odom_cov = planar.planar_block(sim.odom_twist_covariance())
        self.pose_cov = planar.planar_block(sim.pose_covariance())
        self.rate_var = float(sim.imu_covariances()[1][8])

    def update(self, s: SimState) -> Optional[Pose2]:
        f = self.filter
        if s.pose_measurement is not None:
            x, y, yaw = s.pose_measurement
            f.update_pose(s.t, x, y, yaw, self.pose_cov, now=s.t)
        f.update_odom(s.t, s.odom_twist, self.odom_cov, now=s.t)
        f.update_imu(s.t, s.imu_rate, self.rate_var, now=s.t)
        if not f.initialised:
            return None
        x = f.estimate(s.t)[0]
        return (float(x[0]), float(x[1]), float(x[2]))


@functools.lru_cache(maxsize=8)
def _acceleration_limits(calibration_dir: str, names: Tuple[str, str]
                         ) -> Tuple[Tuple[float, ...], ...]:
    """Each robot's (a_x m/s^2, a_y m/s^2, alpha rad/s^2) from its calibration file."""
    folder = calibration_dir or DEFAULT_CALIBRATION_DIR
    return tuple(tuple(float(a) for a in accel_array(load_robot_calibration(
        os.path.join(folder, n + ".yaml")).acceleration_limits)) for n in names)


def robot_seeds(seed: int) -> Tuple[int, int]:
    """The two simulated robots' noise seeds (distinct, deterministic) for a run's ``seed``."""
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5EED]).generate_state(2)
    return int(state[0]), int(state[1])


def _period_times(rate: float):
    """Tick times k / rate (s), without drift."""
    k = 0
    while True:
        yield k / rate
        k += 1


def execute_plan(emap: ElevationMap, geom: TeamGeometry, task: Task, plan: Plan, seed: int,
                 config: Optional[ExecutionConfig] = None, replanner: Optional[Planner] = None,
                 time_budget: Optional[float] = None) -> ExecutionResult:
    """Run ``plan`` for ``task`` closed-loop on ``emap`` (see the module docstring).

    The robots start where the task puts them (closed chain under the start payload pose, the
    task's start headings), at rest, at simulated time 0; the goal is sent then. Replans, if
    the goal loop asks, go to ``replanner`` with ``time_budget`` s (None: planner.yaml's).

    Raises:
        ValueError: the plan has no states.
    """
    cfg = config or ExecutionConfig()
    if plan is None or len(plan) == 0:
        raise ValueError("execute_plan: the plan has no states")
    tol = Tolerances()
    start_xy = closed_chain_robots(emap, geom, np.array([task.start[:2]]),
                                   np.array([task.start[2]]))[0]
    accel = _acceleration_limits(cfg.calibration_dir, tuple(geom.robot_names))
    limits = [np.asarray(geom.velocity_limits[i], dtype=np.float64) for i in range(2)]
    sims, estimators, trackers, muxes, bridges, healths = [], [], [], [], [], []
    for i, robot_seed in enumerate(robot_seeds(seed)):
        start = (float(start_xy[i, 0]), float(start_xy[i, 1]), float(task.start_headings[i]))
        sim = SimGo1(cfg.sim.model_copy(update={"seed": robot_seed}), accel[i], start, emap)
        sims.append(sim)
        estimators.append(_Ekf(cfg.ekf, sim) if cfg.estimator == "ekf"
                          else _Complementary(cfg.pose_gain))
        trackers.append(TrackerGate(i, cfg.gains, limits[i], cfg.pose_stale_s,
                                    cfg.progress_timeout))
        muxes.append(CommandMux(cfg.mux))
        bridges.append(CommandBridge(cfg.bridge, limits[i], accel[i]))
        healths.append(ChampHealth(cfg.bridge.champ_timeout, cfg.bridge.require_imu))
    monitor = PayloadMonitor(cfg.safety, geom, emap)
    transport = Transport(cfg.transport_config(tol), geom, None)
    transport.on_map(0.0, emap)
    transport.start(0.0, task.goal, time_budget, any_yaw=not task.goal_has_yaw)
    plans = 0

    # Messages in flight (latest value and when it arrived, s).
    cmd_to_sim = [np.zeros(3), np.zeros(3)]            # bridge -> CHAMP cmd_vel
    fused: List[Optional[Pose2]] = [None, None]        # odometry/filtered
    fused_at: List[Optional[float]] = [None, None]
    progress: Optional[Progress] = None                # /team/progress at the trackers
    track_err: List[Optional[Tuple[float, float]]] = [None, None]   # tracker/error
    mux_out: List[Optional[Tuple[Tuple[float, float, float], float]]] = [None, None]
    truth_xy: List[np.ndarray] = []
    truth_yaw: List[np.ndarray] = []

    limit = cfg.time_limit_factor * plan.duration + cfg.time_limit_extra_s
    end = limit
    finished_at: Optional[float] = None
    stopped_at: Optional[float] = None
    aborted_at: Optional[float] = None
    clocks = [_period_times(r) for r in (cfg.sim_rate, cfg.planner_rate, cfg.tracker_rate,
                                         cfg.monitor_rate, cfg.mux.rate, cfg.bridge.rate)]
    due = [next(c) for c in clocks]
    now = last = 0.0
    while True:
        now = min(due)
        if now > end + 1e-9:
            break
        last = now
        fire = [abs(d - now) <= 1e-9 for d in due]
        for k, f in enumerate(fire):
            if f:
                due[k] = next(clocks[k])

        if fire[0]:                                    # mock CHAMP + EKF
            for i in range(2):
                s = sims[i].step(now, cmd_to_sim[i])
                healths[i].odom_received(now)
                healths[i].imu_received(now)
                pose = estimators[i].update(s)
                if pose is not None:
                    fused[i], fused_at[i] = pose, now
                    transport.on_pose(i, now, *pose)      # odometry/filtered at the planner
            truth_xy.append(np.array([sims[0].pose[:2], sims[1].pose[:2]]))
            truth_yaw.append(np.array([sims[0].pose[2], sims[1].pose[2]]))

        if fire[1]:                                    # team planner: the goal loop
            tick = transport.tick(now)
            progress = Progress(tick.plan_id, tick.t_ref, tick.rate, tick.active, tick.done, now)
            request = transport.request
            if request is not None:       # planned at once (the node: in its worker)
                if not request.replan:
                    res = PlanResult(True, plan, 0.0)            # the plan under test
                elif replanner is not None:
                    res = replanner.plan(request.map, request.task, request.time_budget)
                else:
                    res = PlanResult(False, None, 0.0, "no replanner")
                if res.success:
                    plans += 1
                transport.on_plan_result(now, request, res, "plan-%d" % plans)
            if transport.state == DONE and finished_at is None:
                finished_at = now
                end = min(end, now + cfg.settle_s)
            elif transport.state == ABORTED and aborted_at is None:
                aborted_at = now
                end = min(end, now + cfg.settle_s)

        if fire[2]:                                    # both trackers (tracker_node's gate)
            # the planner node's /team/plan (the last published) and /team/progress
            current = transport.executive.plan
            pid = transport.plan_id if current is not None else None
            for i in range(2):
                cmd, err, _ = trackers[i].compute(now, current, pid, progress, fused[i],
                                                  fused_at[i])
                if math.isfinite(err):
                    track_err[i] = (err, now)
                muxes[i].offer("auto", now, cmd)

        if fire[3]:                                    # payload monitor
            errs = [e[0] if e is not None and now - e[1] <= cfg.tracking_timeout else None
                    for e in track_err]
            status = monitor.update(now, fused, fused_at, [h.ok(now) for h in healths],
                                    [now, now], errs)
            transport.on_safety(now, int(status.level), status.latched, status.reasons)
            for m in muxes:
                m.safety(now, status.level)
            if status.latched and stopped_at is None:
                stopped_at = now
                end = min(end, now + cfg.settle_s)

        if fire[4]:                                    # command muxes
            for i in range(2):
                v, source = muxes[i].update(now)
                mux_out[i] = (v, now)
                transport.on_mux(i, source)                 # mux/active at the planner

        if fire[5]:                                    # CHAMP bridges
            for i in range(2):
                out = mux_out[i]
                cmd_to_sim[i] = bridges[i].update(now, None if out is None else out[0],
                                                  None if out is None else out[1])

    verdict = _judge(emap, geom, task, cfg, tol, np.array(truth_xy), np.array(truth_yaw),
                     finished_at, stopped_at, limit, last)
    extra = {"replans": transport.executive.replans, "decisions": tuple(transport.decisions)}
    if aborted_at is not None and stopped_at is None:   # a STOP is named by the verdict
        extra["message"] = "; ".join(m for m in ("transport aborted at %.2f s: %s"
                                                 % (aborted_at, transport.reason),
                                                 verdict.message) if m)
    return dataclasses.replace(verdict, **extra)


def _judge(emap: ElevationMap, geom: TeamGeometry, task: Task, cfg: ExecutionConfig,
           tol: Tolerances, xy: np.ndarray, yaw: np.ndarray, finished_at: Optional[float],
           stopped_at: Optional[float], limit: float, last: float) -> ExecutionResult:
    """The verdict from the true states [N, 2, 2] / [N, 2] of every simulator step."""
    chunks = [evaluate_states(emap, geom, xy[k:k + JUDGE_CHUNK], yaw[k:k + JUDGE_CHUNK])
              for k in range(0, len(xy), JUDGE_CHUNK)]      # bounded memory on long runs
    violations = np.concatenate([c.violations for c in chunks])
    bad = np.nonzero(violations & COLLISION_MASK)[0]
    collided = bool(bad.size)
    err = np.abs(np.concatenate([c.distance_error for c in chunks]))
    max_err = float(np.max(np.where(np.isfinite(err), err, np.inf))) if err.size else 0.0
    x, y, psi = payload_pose(xy[-1])
    goal_err = math.hypot(x - task.goal[0], y - task.goal[1])
    reached = goal_err <= tol.goal_xy_m and (
        not task.goal_has_yaw or abs(float(angle_diff(psi, task.goal[2]))) <= tol.goal_yaw_rad)
    finished = finished_at is not None and finished_at <= limit
    reasons = []
    if stopped_at is not None:
        reasons.append("safety STOP at %.2f s" % stopped_at)
    if collided:
        k = int(bad[0])
        reasons.append("collision at %.2f s (%s)" % (k / cfg.sim_rate,
                                                    describe(int(violations[k])
                                                             & COLLISION_MASK)))
    if max_err > cfg.max_mount_error_m:
        reasons.append("true mount-distance error %.3f m > %.3f m" % (max_err,
                                                                      cfg.max_mount_error_m))
    if goal_err > tol.goal_xy_m:
        reasons.append("payload ended %.3f m from the goal" % goal_err)
    elif not reached:
        reasons.append("payload ended %.1f deg off the goal yaw"
                       % math.degrees(abs(float(angle_diff(psi, task.goal[2])))))
    if not finished:
        reasons.append("not finished within %.1f s" % limit)
    success = reached and not collided and max_err <= cfg.max_mount_error_m and finished
    return ExecutionResult(success=success, reached=bool(reached), collided=collided,
                           max_mount_error_m=max_err, stopped=stopped_at is not None,
                           duration_s=float(finished_at if finished_at is not None else last),
                           finished=finished, goal_error_m=goal_err,
                           message="; ".join(reasons))
