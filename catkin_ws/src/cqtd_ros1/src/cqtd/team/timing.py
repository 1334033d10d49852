"""Anisotropic velocity limits and minimum-time parametrisation (paper Eqs. 5-6, 9, 12).

A segment between two team states is driven at constant body-frame velocity; its duration
tau is the least that keeps every robot's |v_x|, |v_y| and |omega| within its limits. The
body frame is that of the robot's heading at the segment's start (SPEC section 5.2). The sum
of the taus is the lower level's time term, sum_l tau_l of Eq. 5.
"""

import numpy as np

from cqtd.angles import angle_diff


def body_frame_motion(xy0: np.ndarray, yaw0: np.ndarray, xy1: np.ndarray, yaw1: np.ndarray
                      ) -> np.ndarray:
    """Per robot and segment (dx_body, dy_body, dyaw) [M, 2, 3] (m, m, rad).

    Args: robots' xy [M, 2, 2] (m) and headings [M, 2] (rad) at the segments' ends.
    """
    d = np.asarray(xy1, dtype=np.float64) - np.asarray(xy0, dtype=np.float64)
    c, s = np.cos(yaw0), np.sin(yaw0)
    bx = c * d[..., 0] + s * d[..., 1]
    by = -s * d[..., 0] + c * d[..., 1]
    return np.stack([bx, by, angle_diff(yaw1, yaw0)], axis=-1)


def segment_min_times(xy0: np.ndarray, yaw0: np.ndarray, xy1: np.ndarray, yaw1: np.ndarray,
                      limits: np.ndarray) -> np.ndarray:
    """The least duration [M] (s) of each segment under the robots' limits.

    Args:
        limits: [2, 3] per robot (v_x_max m/s, v_y_max m/s, omega_max rad/s).
    """
    motion = np.abs(body_frame_motion(xy0, yaw0, xy1, yaw1))
    return (motion / np.asarray(limits)[None, :, :]).max(axis=(1, 2))


def segment_velocities(xy0, yaw0, xy1, yaw1, dt: np.ndarray) -> np.ndarray:
    """Body-frame (v_x, v_y, omega) [M, 2, 3] of each robot when segment m takes dt[m] s."""
    dt = np.asarray(dt, dtype=np.float64)
    return body_frame_motion(xy0, yaw0, xy1, yaw1) / dt[:, None, None]


def parametrise(robots_xy: np.ndarray, robot_yaw: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Minimum-time stamps [L] (s, from 0) of a path of L team states.

    Args:
        robots_xy: [L, 2, 2] m; robot_yaw: [L, 2] rad; limits: [2, 3] as in segment_min_times.
    """
    robots_xy = np.asarray(robots_xy, dtype=np.float64)
    robot_yaw = np.asarray(robot_yaw, dtype=np.float64)
    if len(robots_xy) < 2:
        return np.zeros(len(robots_xy))
    tau = segment_min_times(robots_xy[:-1], robot_yaw[:-1], robots_xy[1:], robot_yaw[1:], limits)
    return np.concatenate([[0.0], np.cumsum(tau)])


def scale_into_limits(v: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Scale body-frame commands (v_x, v_y, omega) [..., 3] into the limits [3], keeping direction.

    The whole vector is shrunk by one factor (the paper's lower level keeps the direction the
    plan asks for), so an over-fast command slows down instead of turning.
    """
    v = np.asarray(v, dtype=np.float64)
    ratio = np.max(np.abs(v) / np.asarray(limits), axis=-1, keepdims=True)
    return v / np.maximum(ratio, 1.0)
