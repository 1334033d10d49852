"""Angle helpers (rad). Yaw follows REP 103: counter-clockwise from +x."""

import numpy as np


def wrap_angle(a):
    """Wrap angles (rad; scalar or array) into [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def angle_diff(a, b):
    """The signed shorter-arc difference a - b (rad), in [-pi, pi)."""
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
