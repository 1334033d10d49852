"""Planar (SE(2)) poses and the 6x6 <-> 3x3 covariance layouts of ROS pose/twist messages.

A planar pose is ``(x, y, yaw)``: metres, metres, rad (REP 103). ``compose(a, b)`` is the pose of
frame b's child expressed in a's parent, i.e. T_a * T_b. The 6x6 covariances of ROS messages are
row-major over (x, y, z, rot x, rot y, rot z); the planar 3x3 block is rows/columns (0, 1, 5).
"""

import math
from typing import Sequence, Tuple

import numpy as np

from cqtd.angles import wrap_angle

Pose2 = Tuple[float, float, float]

#: Indices of (x, y, yaw) -- or (v_x, v_y, omega) -- in a ROS 6x6 covariance's rows and columns.
PLANAR_IN_6X6 = (0, 1, 5)


def compose(a: Sequence[float], b: Sequence[float]) -> Pose2:
    """T_a * T_b for planar poses (x m, y m, yaw rad)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
            float(wrap_angle(a[2] + b[2])))


def inverse(a: Sequence[float]) -> Pose2:
    """T_a^-1 for a planar pose."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], float(wrap_angle(-a[2])))


def map_to_odom(map_base: Sequence[float], odom_base: Sequence[float]) -> Pose2:
    """The map -> odom transform that makes map -> odom -> base equal ``map_base``.

    ``map_base``: the filtered pose of base in map; ``odom_base``: the raw odometry pose of base in
    odom. Returns T_map_odom = T_map_base * T_odom_base^-1.
    """
    return compose(map_base, inverse(odom_base))


def planar_block(cov36: Sequence[float]) -> np.ndarray:
    """The planar 3x3 block (rows/cols 0, 1, 5) of a row-major 6x6 ROS covariance; shape [3, 3]."""
    full = np.asarray(cov36, dtype=np.float64).reshape(6, 6)
    return full[np.ix_(PLANAR_IN_6X6, PLANAR_IN_6X6)].copy()


def embed_planar(cov3: np.ndarray, unestimated_variance: float) -> np.ndarray:
    """A row-major 6x6 covariance (flat, length 36) holding ``cov3`` at rows/cols (0, 1, 5) and
    ``unestimated_variance`` on the diagonal of z, roll and pitch (which the planar filter does not
    estimate)."""
    full = np.zeros((6, 6))
    full[2, 2] = full[3, 3] = full[4, 4] = unestimated_variance
    full[np.ix_(PLANAR_IN_6X6, PLANAR_IN_6X6)] = np.asarray(cov3, dtype=np.float64)
    return full.reshape(36)
