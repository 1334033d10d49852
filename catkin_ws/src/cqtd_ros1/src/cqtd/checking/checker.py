"""The plan checker of SPEC section 5, independent of any planner.

It re-derives everything from the robots' (x, y, yaw), the stamps and the map, trusting no
other field of a plan: the closed chain (heights, mounts, payload pose) from the map, every
segment sampled at <= 0.05 m / <= 2 deg under the SPEC section 2 rules, the body-frame
velocities against the limits x 1.05, and the start and goal conditions.
"""

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from cqtd.angles import angle_diff
from cqtd.calibration import TeamGeometry
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan
from cqtd.team.constraints import check_segments, describe, evaluate_states
from cqtd.team.kinematics import team_pose
from cqtd.team.timing import segment_velocities
from cqtd.terrain.elevation_map import ElevationMap


@dataclass(frozen=True)
class Tolerances:
    """SPEC section 5's acceptance numbers."""

    velocity_factor: float = 1.05               # limits x this
    start_xy_m: float = 0.05                    # payload xy at the first state
    start_yaw_rad: float = math.radians(3.0)    # payload psi and each robot heading at the start
    goal_xy_m: float = 0.20                     # payload xy at the last state
    goal_yaw_rad: float = math.radians(15.0)    # payload psi at the last state, when given
    time_eps_s: float = 1e-6                    # first stamp == 0 within this


@dataclass(frozen=True)
class CheckResult:
    """The verdict on one task's plan.

    Attributes:
        valid: every rule holds.
        reasons: one line per broken rule (empty when valid).
        path_length_m: sum of the payload centre's 3-D displacements, m (NaN if unknown).
        duration_s: the plan's last stamp, s.
        max_distance_error_m: the largest | |m_a - m_b| - D | over the samples, m.
    """

    valid: bool
    reasons: List[str] = field(default_factory=list)
    path_length_m: float = float("nan")
    duration_s: float = float("nan")
    max_distance_error_m: float = float("nan")


def path_length(emap: ElevationMap, geom: TeamGeometry, plan: Plan) -> float:
    """Sum of the payload centre's 3-D displacements between states, m."""
    centers = team_pose(emap, geom, plan.robots_xy, plan.robot_yaw).payload[:, :3]
    return float(np.linalg.norm(np.diff(centers, axis=0), axis=1).sum())


def check_plan(emap: ElevationMap, geom: TeamGeometry, task: Task, plan: Optional[Plan],
               tol: Tolerances = Tolerances()) -> CheckResult:
    """Apply SPEC section 5 to one plan for one task."""
    if plan is None or len(plan) == 0:
        return CheckResult(False, ["the plan has no states"])
    t = np.asarray(plan.times, dtype=np.float64)
    xy = np.asarray(plan.robots_xy, dtype=np.float64)
    yaw = np.asarray(plan.robot_yaw, dtype=np.float64)
    if not (np.isfinite(t).all() and np.isfinite(xy).all() and np.isfinite(yaw).all()):
        return CheckResult(False, ["the plan holds NaN or infinite values"])
    reasons: List[str] = []

    # 3. Start and goal.
    if abs(t[0]) > tol.time_eps_s:
        reasons.append("first state at t = %.3f s, not 0" % t[0])
    pose = team_pose(emap, geom, xy, yaw)
    c0 = pose.payload[0]
    if math.hypot(c0[0] - task.start[0], c0[1] - task.start[1]) > tol.start_xy_m:
        reasons.append("first state's payload is %.3f m from the start"
                       % math.hypot(c0[0] - task.start[0], c0[1] - task.start[1]))
    if abs(float(angle_diff(c0[3], task.start[2]))) > tol.start_yaw_rad:
        reasons.append("first state's payload yaw is %.1f deg off the start"
                       % math.degrees(abs(float(angle_diff(c0[3], task.start[2])))))
    for i in range(2):
        off = abs(float(angle_diff(yaw[0, i], task.start_headings[i])))
        if off > tol.start_yaw_rad:
            reasons.append("robot %d's first heading is %.1f deg off its start heading"
                           % (i + 1, math.degrees(off)))
    c1 = pose.payload[-1]
    goal_dist = math.hypot(c1[0] - task.goal[0], c1[1] - task.goal[1])
    if goal_dist > tol.goal_xy_m:
        reasons.append("last state's payload is %.3f m from the goal" % goal_dist)
    if task.goal_has_yaw and abs(float(angle_diff(c1[3], task.goal[2]))) > tol.goal_yaw_rad:
        reasons.append("last state's payload yaw is %.1f deg off the goal"
                       % math.degrees(abs(float(angle_diff(c1[3], task.goal[2])))))

    # 1 and 4. The rules of SPEC section 2 at the first state and along every segment.
    first = evaluate_states(emap, geom, xy[:1], yaw[:1])
    max_err = float(np.abs(first.distance_error[0]))
    if first.violations[0]:
        reasons.append("state 0: %s" % describe(int(first.violations[0])))
    if len(t) > 1:
        dt = np.diff(t)
        if not (dt > 0).all():
            k = int(np.nonzero(dt <= 0)[0][0])
            reasons.append("stamps not strictly increasing at state %d" % (k + 1))
        segs = check_segments(emap, geom, xy[:-1], yaw[:-1], xy[1:], yaw[1:])
        masks = segs.violations
        bad = np.nonzero(masks)[0]
        if bad.size:
            reasons.append("%d segment(s) break SPEC 2, first %d->%d: %s"
                           % (bad.size, bad[0], bad[0] + 1, describe(int(masks[bad[0]]))))
        max_err = max(max_err, float(segs.max_distance_error.max()))
        # 2. Velocities in the body frame of the heading at each segment's start.
        if (dt > 0).all():
            v = np.abs(segment_velocities(xy[:-1], yaw[:-1], xy[1:], yaw[1:], dt))
            ratio = v / geom.velocity_limits[None, :, :]
            worst = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            if ratio[worst] > tol.velocity_factor:
                names = ("v_x", "v_y", "omega")
                reasons.append("segment %d->%d: robot %d %s is %.2f x its limit"
                               % (worst[0], worst[0] + 1, worst[1] + 1, names[worst[2]],
                                  ratio[worst]))
    length = float(np.linalg.norm(np.diff(pose.payload[:, :3], axis=0), axis=1).sum())
    return CheckResult(not reasons, reasons, length, float(t[-1]), max_err)

