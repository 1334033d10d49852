"""The per-robot plan tracker (the lower level of CQTD, paper Eqs. 5-6).

The paper's execution-time lower level is "a PID-based local planner that tracks the robot team
states, and individual robot velocities are scaled down to within velocity limits". Per robot,
at every control step:

    e      = (R(theta)^T (r_xy - p_xy), wrap(r_theta - theta))      body-frame error (m, m, rad)
    u_ff   = R(r_theta - theta) v_ff                                feed-forward, re-expressed in
                                                                    the robot's body frame (the
                                                                    caller samples v_ff
                                                                    ``feed_forward_preview`` ahead)
    u      = u_ff + K_p e + k_i I + k_d (u_ff' - v_meas)            PID (Eq. 5: track the plan)
    cmd    = u / max(1, max_j |u_j| / u_max_j)                      Eq. 6: anisotropic limits,
                                                                    direction kept

``I`` is the integral of ``e`` (clamped per axis to ``integral_limit``, and frozen while the command
saturates unless it unwinds: anti-windup). The derivative is taken on the measurement: the pose is
differenced (``v_meas``) and the reference enters only through its known velocity ``u_ff'`` (the
feed-forward in the body frame, whether or not feed-forward is on), so a jump of the reference (a new
plan, a progress step) kicks nothing. When the reference holds still and the robot is within the
goal tolerance, the command is zero (no dithering at the goal). Time is an argument: ``update``
takes ``now`` (s) and reads no clock.
"""

import math
from typing import ClassVar, Dict, Optional, Sequence, Tuple

import numpy as np
from pydantic import Field

from cqtd.angles import angle_diff
from cqtd.config import StrictModel
from cqtd.team.timing import scale_into_limits


class TrackerConfig(StrictModel):
    """Tracking-law gains (config/tracker.yaml, key ``gains``)."""

    kp_x: float = Field(1.0, ge=0.0, le=20.0, description="1/s, forward error -> v_x")
    kp_y: float = Field(1.0, ge=0.0, le=20.0, description="1/s, lateral error -> v_y")
    kp_yaw: float = Field(1.0, ge=0.0, le=20.0, description="1/s, heading error -> omega")
    ki: float = Field(0.1, ge=0.0, le=10.0, description="1/s^2, integral gain (all axes)")
    kd: float = Field(0.0, ge=0.0, le=5.0,
                      description="1 (dimensionless), gain on the velocity error (all axes)")
    integral_limit: float = Field(0.2, gt=0.0, le=10.0,
                                  description="m s (rad s for yaw), |integral of error| per axis")
    feed_forward: bool = Field(True, description="add the plan's segment velocity")
    feed_forward_preview: float = Field(
        0.15, ge=0.0, le=2.0, description="s, the feed-forward is the plan's velocity this far "
                                        "ahead (times the progress rate): the legs' lag")
    goal_tolerance_xy: float = Field(0.03, ge=0.0, le=0.5,
                                     description="m, zero command within this of a still reference")
    goal_tolerance_yaw: float = Field(0.03, ge=0.0, le=0.5,
                                      description="rad, the same for the heading")
    max_dt: float = Field(0.2, gt=0.0, le=2.0,
                          description="s, a longer gap between updates restarts the I and D terms")


class TrackerNodeConfig(StrictModel):
    """tracker_node's private params (config/tracker.yaml; the launch sets robot and folder)."""

    renamed_keys: ClassVar[Dict[str, str]] = {"pose_timeout": "pose_stale_s"}

    robot: str = Field("", description="the robot (<robot>.yaml, listed in team.yaml, whose "
                                       "order makes it robot 1 or 2); '' = the namespace")
    calibration_dir: str = Field("", description="calibration folder; '' = the repository's")
    rate: float = Field(30.0, ge=20.0, le=200.0, description="Hz, command rate")
    progress_timeout: float = Field(0.3, gt=0.0, le=2.0,
                                    description="s, /team/progress older than this stops the robot")
    pose_stale_s: float = Field(0.3, gt=0.0, le=2.0,
                                description="s, odometry/filtered older than this is too old to "
                                            "track: zero command")
    gains: TrackerConfig = Field(default_factory=TrackerConfig)


def _rotate(angle: float, vx: float, vy: float) -> Tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return c * vx - s * vy, s * vx + c * vy


class BodyFrameTracker:
    """PID + feed-forward tracking of one robot's reference, in the robot's body frame.

    Holds the integral, the last pose and time (for the derivative) and the last command; call
    ``reset`` on a new plan and whenever the robot is held still. After ``update``: ``error``
    (body-frame e [3], m, m, rad) and ``saturation`` (max_j |u_j| / u_max_j before scaling).
    """

    def __init__(self, config: TrackerConfig = TrackerConfig()):
        self.cfg = config
        self._kp = np.array([config.kp_x, config.kp_y, config.kp_yaw])
        self.reset()

    def reset(self) -> None:
        """Forget the integral and the last pose (a new plan, or after holding still)."""
        self.integral = np.zeros(3)
        self.error = np.zeros(3)
        self.saturation = 0.0
        self._last_now: Optional[float] = None
        self._last_pose: Optional[Tuple[float, float, float]] = None

    def update(self, now: float, ref_xy: Sequence[float], ref_yaw: float,
               v_ff: Sequence[float], pose: Sequence[float], limits: Sequence[float]
               ) -> np.ndarray:
        """The body-frame command (v_x m/s, v_y m/s, omega rad/s) [3] at ``now`` (s).

        Args:
            ref_xy: reference (x, y), m, map frame; ref_yaw: reference heading, rad.
            v_ff: [3] the reference's velocity (v_x, v_y, omega) in the frame of ``ref_yaw``.
            pose: the robot's (x, y, yaw) (m, m, rad), map frame.
            limits: [3] (v_x_max m/s, v_y_max m/s, omega_max rad/s), all > 0.

        Raises:
            ValueError: an input is NaN or infinite, or a limit is not positive.
        """
        cfg = self.cfg
        rx, ry = float(ref_xy[0]), float(ref_xy[1])
        ryaw = float(ref_yaw)
        vff = np.asarray(v_ff, dtype=np.float64).reshape(3)
        x, y, yaw = (float(p) for p in pose)
        lim = np.asarray(limits, dtype=np.float64).reshape(3)
        if not (np.isfinite([now, rx, ry, ryaw, x, y, yaw]).all() and np.isfinite(vff).all()):
            raise ValueError("tracker input is not finite")
        if not (np.isfinite(lim).all() and (lim > 0).all()):
            raise ValueError("velocity limits must be positive, got %s" % (lim,))

        ex, ey = _rotate(-yaw, rx - x, ry - y)
        e = np.array([ex, ey, float(angle_diff(ryaw, yaw))])
        self.error = e
        fx, fy = _rotate(ryaw - yaw, vff[0], vff[1])
        v_ref = np.array([fx, fy, vff[2]])           # the reference's velocity, body frame

        dt = None if self._last_now is None else float(now) - self._last_now
        last_pose = None
        if dt is not None and dt <= 0.0:             # same or older time: no I/D update
            dt_ok = False
        else:
            dt_ok = dt is not None and dt <= cfg.max_dt
            if dt is not None and not dt_ok:         # a gap: restart the I and D terms
                self.integral = np.zeros(3)
            self._last_now = float(now)
            last_pose, self._last_pose = self._last_pose, (x, y, yaw)

        if not vff.any() and math.hypot(ex, ey) <= cfg.goal_tolerance_xy \
                and abs(e[2]) <= cfg.goal_tolerance_yaw:
            self.integral = np.zeros(3)
            self.saturation = 0.0
            return np.zeros(3)

        d_term = np.zeros(3)
        trial = self.integral
        if dt_ok and last_pose is not None:
            mx, my = _rotate(-yaw, (x - last_pose[0]) / dt, (y - last_pose[1]) / dt)
            v_meas = np.array([mx, my, float(angle_diff(yaw, last_pose[2])) / dt])
            d_term = cfg.kd * (v_ref - v_meas)
            trial = np.clip(self.integral + e * dt, -cfg.integral_limit, cfg.integral_limit)

        ff = v_ref if cfg.feed_forward else np.zeros(3)
        base = ff + self._kp * e + d_term
        u = base + cfg.ki * trial
        self.saturation = float(np.max(np.abs(u) / lim))
        if self.saturation > 1.0:                    # anti-windup: only let the integral unwind
            trial = np.where(np.abs(trial) < np.abs(self.integral), trial, self.integral)
            u = base + cfg.ki * trial
        self.integral = trial
        return scale_into_limits(u, lim)
