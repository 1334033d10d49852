"""Sensor readings in their own frames, brought into the robot's base frame.

A ``Transform`` is a sensor frame's pose in the base frame (what tf2's
``lookup_transform(base, sensor, ...)`` returns): ``rotation`` R [3, 3] maps sensor axes onto base
axes (v_base = R v_sensor) and ``translation`` t [3] (m) is the sensor's origin in base. The node
looks it up (TF / static TF) and passes it in; nothing here knows ROS.

Conventions (REP 103 / REP 145): angular velocity rad/s and linear acceleration m/s^2 (specific
force: gravity included, +9.81 up at rest) in the sensor frame; an IMU orientation is the sensor
frame's attitude in the IMU's own world frame (x, y, z, w); covariances are row-major [3, 3] or
[6, 6] in the reading's frame. The lever arm of an IMU is ignored (its rotation only is applied);
an odometry twist given in another frame than base is moved to the base origin with the planar
lever arm of its yaw rate (v_base = R v + t x (0, 0, (R w)_z)). Variances of ``UNMEASURED`` or
more (drivers' "not measured", often 1e6) are taken as zero, with their correlations, before a
covariance is rotated, so that they do not leak into measured axes (the filter's floors apply).
"""

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

GRAVITY = 9.80665   # m/s^2
#: A variance at least this large marks a component as not measured.
UNMEASURED = 1.0e3


@dataclass(frozen=True)
class Transform:
    """A sensor frame's pose in base: rotation [3, 3] (sensor -> base axes), translation [3] m."""

    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def identity(cls) -> "Transform":
        """The identity (a shared instance: the readings' fast path)."""
        return IDENTITY

    @classmethod
    def from_quaternion(cls, q: Sequence[float],
                        translation: Sequence[float] = (0.0, 0.0, 0.0)) -> "Transform":
        """From a unit quaternion (x, y, z, w) and a translation (m). Raises ValueError when the
        quaternion is not finite or has (near) zero norm."""
        return cls(rotation_from_quaternion(q), np.asarray(translation, dtype=np.float64).reshape(3))

    @property
    def is_identity(self) -> bool:
        if self is IDENTITY:
            return True
        return bool(np.allclose(self.rotation, np.eye(3), atol=1e-12)
                    and np.allclose(self.translation, 0.0, atol=1e-12))


IDENTITY = Transform(np.eye(3), np.zeros(3))


def rotation_from_quaternion(q: Sequence[float]) -> np.ndarray:
    """The rotation matrix [3, 3] of a quaternion (x, y, z, w), normalised first."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("quaternion %r is not a rotation" % (tuple(q),))
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def yaw_of(rotation: np.ndarray) -> float:
    """Heading (rad) of a rotation matrix: the angle of its x axis projected on the xy plane."""
    return math.atan2(float(rotation[1, 0]), float(rotation[0, 0]))


def _measured_var(cov: Sequence[float], i: int) -> float:
    """Element i of a row-major covariance (flat or square), 0 when it marks "not measured"."""
    v = float(np.asarray(cov, dtype=np.float64).reshape(-1)[i])
    return 0.0 if v >= UNMEASURED else v


def _measured(cov: np.ndarray, n: int) -> np.ndarray:
    """``cov`` [n, n] with the rows and columns of unmeasured components zeroed."""
    c = np.array(cov, dtype=np.float64).reshape(n, n)
    off = np.diag(c) >= UNMEASURED
    c[off, :] = 0.0
    c[:, off] = 0.0
    return c


@dataclass(frozen=True)
class ImuInBase:
    """An IMU reading in the base frame.

    Attributes:
        yaw_rate, yaw_rate_var: rad/s about base z and its variance.
        ax, ax_var: forward acceleration (m/s^2, gravity removed if asked) and its variance.
        yaw, yaw_var: the base's heading in the IMU's world frame (rad) and its variance, or
            None when the reading has no orientation.
    """

    yaw_rate: float
    yaw_rate_var: float
    ax: float
    ax_var: float
    yaw: Optional[float]
    yaw_var: float


def imu_in_base(angular_velocity: Sequence[float], angular_velocity_cov: np.ndarray,
                linear_acceleration: Sequence[float], linear_acceleration_cov: np.ndarray,
                orientation: Optional[Sequence[float]], orientation_cov: np.ndarray,
                transform: Transform, remove_gravity: bool = True) -> ImuInBase:
    """Rotate an IMU reading (sensor frame) into base (see the module docstring).

    ``orientation`` None: no attitude (then gravity is removed as for a level base). The heading
    variance is ``orientation_cov[2, 2]`` (taken about the world's z axis). Raises ValueError for
    an orientation that is not a rotation.
    """
    if transform is IDENTITY and orientation is None:      # the common case, cheaply
        ax = float(linear_acceleration[0])
        return ImuInBase(float(angular_velocity[2]),
                         _measured_var(angular_velocity_cov, 8), ax,
                         _measured_var(linear_acceleration_cov, 0), None, 0.0)
    r = transform.rotation
    w_b = r @ np.asarray(angular_velocity, dtype=np.float64).reshape(3)
    cw = r @ _measured(angular_velocity_cov, 3) @ r.T
    a_b = r @ np.asarray(linear_acceleration, dtype=np.float64).reshape(3)
    ca = r @ _measured(linear_acceleration_cov, 3) @ r.T
    yaw: Optional[float] = None
    yaw_var = 0.0
    up = np.array([0.0, 0.0, 1.0])          # world z in base axes (level base by default)
    if orientation is not None:
        r_ws = rotation_from_quaternion(orientation)
        r_wb = r_ws @ r.T                   # R_ws = R_wb R_bs
        yaw = yaw_of(r_wb)
        yaw_var = float(np.asarray(orientation_cov, dtype=np.float64).reshape(3, 3)[2, 2])
        up = r_wb.T @ up
    if remove_gravity:
        a_b = a_b - GRAVITY * up
    return ImuInBase(float(w_b[2]), float(cw[2, 2]), float(a_b[0]), float(ca[0, 0]), yaw, yaw_var)


def twist_in_base(linear: Sequence[float], angular: Sequence[float], cov: np.ndarray,
                  transform: Transform) -> Tuple[Tuple[float, float, float], np.ndarray]:
    """A rigid-body twist given in a sensor frame (e.g. an odometry message's child_frame_id)
    as the base origin's planar twist: ((v_x m/s, v_y m/s, omega rad/s), covariance [3, 3]).

    ``cov`` is the [6, 6] covariance over (v_x, v_y, v_z, w_x, w_y, w_z) in the sensor frame.
    """
    if transform is IDENTITY:                              # the common case, cheaply
        c = _measured(cov, 6)
        idx = (0, 1, 5)
        return ((float(linear[0]), float(linear[1]), float(angular[2])),
                c[np.ix_(idx, idx)].copy())
    r, t = transform.rotation, transform.translation
    m = np.zeros((6, 6))
    m[:3, :3] = r
    m[3:, 3:] = r
    # Planar lever arm: t x (0, 0, w_z) = (t_y w_z, -t_x w_z, 0), w_z = row 2 of R w.
    m[0, 3:] = t[1] * r[2]
    m[1, 3:] = -t[0] * r[2]
    v = m @ np.concatenate([np.asarray(linear, dtype=np.float64).reshape(3),
                            np.asarray(angular, dtype=np.float64).reshape(3)])
    c = m @ _measured(cov, 6) @ m.T
    idx = (0, 1, 5)
    return (float(v[0]), float(v[1]), float(v[5])), c[np.ix_(idx, idx)].copy()
