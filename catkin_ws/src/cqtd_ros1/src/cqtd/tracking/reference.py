"""A team plan sampled at a reference time: what each robot should be doing now (paper Eq. 5).

Between consecutive states the robots' xy move linearly and their headings turn along the
shorter arc, both at a constant rate over the segment (SPEC 5.1), so the reference is exact at
the states and linear between them. The feed-forward velocity of a robot is its segment's
constant world-frame velocity (displacement / dt, heading change / dt) expressed in the body
frame of its *reference heading* at ``t``; at a segment's start that is exactly the body-frame
velocity of SPEC 5.2 (``cqtd.team.timing.segment_velocities``). At and after the plan's end the
reference holds the last state and the feed-forward is zero.

The feed-forward may *preview* the plan: ``sample_plan(plan, t, preview)`` takes the world-frame
velocity of the segment at ``t + preview`` (still expressed in the body frame of the reference
heading at ``t``). The legs follow a command with a lag (CHAMP's smoother and the gait, ~0.15 s);
a feed-forward that far ahead starts each change of direction that much earlier, so the robot
rounds a plan's corner on both sides of it instead of overshooting it on the outside.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from cqtd.angles import angle_diff, wrap_angle
from cqtd.planning.base import Plan


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class Reference:
    """The plan at one reference time.

    Attributes:
        t: s along the plan (clamped to [0, duration]).
        segment: index l of the segment [times[l], times[l + 1]] holding ``t`` (0 for a
            one-state plan; the last segment at the plan's end).
        xy: [2, 2] robots' reference (x, y), m, map frame.
        yaw: [2] robots' reference headings, rad, wrapped into [-pi, pi).
        velocity: [2, 3] feed-forward (v_x m/s, v_y m/s, omega rad/s) per robot, in the body
            frame of its reference heading: the plan's velocity at ``t`` plus the preview;
            zeros from the plan's end on.
    """

    t: float
    segment: int
    xy: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray

    @property
    def stationary(self) -> bool:
        """No robot's reference moves at ``t`` (the plan's end, or a segment that holds still)."""
        return not bool(np.any(self.velocity))


def sample_plan(plan: Plan, t: float, preview: float = 0.0) -> Reference:
    """The reference of both robots at ``t`` s along ``plan`` (``t`` clamped to [0, duration]),
    its feed-forward velocity that of the plan at ``t + preview`` (s of plan time, >= 0; zero
    once that is at or after the plan's end).

    Raises:
        ValueError: the plan has no states, ``t`` is not finite, or ``preview`` is negative or
            not finite.
    """
    times = np.asarray(plan.times, dtype=np.float64)
    if len(times) == 0:
        raise ValueError("cannot sample an empty plan")
    if not math.isfinite(t):
        raise ValueError("reference time %r is not finite" % (t,))
    if not (math.isfinite(preview) and preview >= 0.0):
        raise ValueError("feed-forward preview %r must be finite and >= 0" % (preview,))
    xy = np.asarray(plan.robots_xy, dtype=np.float64)
    yaw = np.asarray(plan.robot_yaw, dtype=np.float64)
    t = min(max(float(t), 0.0), float(times[-1]))
    if len(times) == 1:
        return Reference(t, 0, xy[0].copy(), wrap_angle(yaw[0]), np.zeros((2, 3)))

    seg = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
    dt = float(times[seg + 1] - times[seg])
    s = (t - float(times[seg])) / dt
    xy0, xy1 = xy[seg], xy[seg + 1]
    dyaw = angle_diff(yaw[seg + 1], yaw[seg])                           # [2], shorter arc
    ref_xy = (1.0 - s) * xy0 + s * xy1                                   # exact at s = 0 and 1
    ref_yaw = wrap_angle(yaw[seg + 1] if s >= 1.0 else yaw[seg] + s * dyaw)

    t_ff = t + float(preview)
    if t_ff >= float(times[-1]):
        velocity = np.zeros((2, 3))
    else:
        ff = int(np.searchsorted(times, t_ff, side="right")) - 1         # seg when no preview
        dt_ff = float(times[ff + 1] - times[ff])
        v_world = (xy[ff + 1] - xy[ff]) / dt_ff                          # [2, 2]
        c, sn = np.cos(ref_yaw), np.sin(ref_yaw)
        velocity = np.stack([c * v_world[:, 0] + sn * v_world[:, 1],
                             -sn * v_world[:, 0] + c * v_world[:, 1],
                             angle_diff(yaw[ff + 1], yaw[ff]) / dt_ff], axis=-1)
    return Reference(t, seg, ref_xy, ref_yaw, velocity)


def distance_to_reference(ref: Reference, robot_index: int, x: float, y: float) -> float:
    """Planar distance (m) of a robot at (x, y) from its reference (robot_index 0 or 1)."""
    rx, ry = ref.xy[robot_index]
    return float(math.hypot(x - rx, y - ry))


def extrapolate_t_ref(t_ref: float, rate: float, received: float, now: float,
                      timeout: float) -> Optional[float]:
    """The progress clock's ``t_ref`` at ``now`` from its last message (received at ``received``).

    Between messages the clock runs on at ``rate``: t_ref + rate * elapsed. Returns None once the
    message is older than ``timeout`` s (stale: the tracker must hold still); a message from the
    future (clock skew) is used as is.
    """
    elapsed = float(now) - float(received)
    if elapsed > timeout:
        return None
    return float(t_ref) + max(float(rate), 0.0) * min(max(elapsed, 0.0), timeout)
