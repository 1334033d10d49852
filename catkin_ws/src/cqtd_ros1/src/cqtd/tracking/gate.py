"""One robot's tracking decision at the shared clock: in which state it is, where its
reference is, what it commands. ``tracker_node`` runs it on the robots; ``cqtd.execution``
(the benchmark's closed-loop runs) runs the same code.

States, in the order they are judged: ``no plan`` (none yet), ``bad plan`` (the last one was
rejected), ``no progress`` (no clock yet), ``progress stale`` (the clock is older than
``progress_timeout``), ``plan_id mismatch`` (the clock runs another plan), ``done``,
``inactive`` (the clock holds: planning, teleop), ``pose stale`` (no fused pose within
``pose_stale_s``), ``tracking``. Anything but ``tracking`` commands zero and resets the
controller. The tracking error (distance to the reference) is computed whenever the plan and
the clock agree and a pose exists, so a person sees it while the robot holds too.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from cqtd.planning.base import Plan
from cqtd.tracking.controller import BodyFrameTracker, TrackerConfig
from cqtd.tracking.reference import distance_to_reference, extrapolate_t_ref, sample_plan

ZERO = np.zeros(3)
Pose2 = Tuple[float, float, float]


@dataclass(frozen=True)
class Progress:
    """The team's progress clock as a robot received it (``cqtd_ros1/TeamProgress``).

    Attributes:
        plan_id: the plan it runs; t_ref: s along it; rate: d t_ref / dt.
        active: false while the team holds; done: the goal is reached.
        received: s, when it arrived (the receiver's clock).
    """

    plan_id: str
    t_ref: float
    rate: float
    active: bool
    done: bool
    received: float


class TrackerGate:
    """One robot's gate and controller (see the module docstring).

    Args:
        robot_index: 0 for robot 1, 1 for robot 2 (its part of the team plan).
        gains: the controller's gains (``TrackerConfig``, tracker.yaml's ``gains``).
        limits: the robot's (v_x_max, v_y_max, omega_max).
        pose_stale_s, progress_timeout: s, the oldest pose and clock it acts on.
    """

    def __init__(self, robot_index: int, gains: TrackerConfig, limits: np.ndarray,
                 pose_stale_s: float, progress_timeout: float) -> None:
        self.idx = int(robot_index)
        self.gains = gains
        self.limits = np.asarray(limits, dtype=np.float64)
        self.pose_stale_s = float(pose_stale_s)
        self.progress_timeout = float(progress_timeout)
        self.tracker = BodyFrameTracker(gains)
        self.t_ref = float("nan")       # the last reference time, for diagnostics

    def reset(self) -> None:
        self.tracker.reset()

    def compute(self, now: float, plan: Optional[Plan], plan_id: Optional[str],
                progress: Optional[Progress], pose: Optional[Pose2],
                pose_received: Optional[float]) -> Tuple[np.ndarray, float, str]:
        """(command [3], tracking error m or NaN, state) at ``now`` (s). ``plan`` None with a
        ``plan_id``: the last plan was rejected."""
        t_ref = None
        if progress is not None:
            t_ref = extrapolate_t_ref(progress.t_ref, progress.rate, progress.received, now,
                                      self.progress_timeout)
            self.t_ref = progress.t_ref if t_ref is None else t_ref
        pose_ok = pose is not None and pose_received is not None \
            and now - pose_received <= self.pose_stale_s
        same_plan = plan is not None and progress is not None and progress.plan_id == plan_id

        if plan is None:
            state = "no plan" if plan_id is None else "bad plan"
        elif progress is None:
            state = "no progress"
        elif t_ref is None:
            state = "progress stale"
        elif not same_plan:
            state = "plan_id mismatch"
        elif progress.done:
            state = "done"
        elif not progress.active:
            state = "inactive"
        elif not pose_ok:
            state = "pose stale"
        else:
            state = "tracking"

        error = float("nan")
        rate = max(0.0, progress.rate) if progress is not None else 0.0
        ref = sample_plan(plan, self.t_ref, self.gains.feed_forward_preview * rate) \
            if same_plan else None
        if ref is not None and pose is not None:
            error = distance_to_reference(ref, self.idx, pose[0], pose[1])
        if state != "tracking" or ref is None:
            self.tracker.reset()
            return ZERO, error, state
        cmd = self.tracker.update(now, ref.xy[self.idx], ref.yaw[self.idx],
                                  ref.velocity[self.idx] * rate, pose, self.limits)
        return cmd, error, state
