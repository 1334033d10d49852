"""Sensor readings brought into the base frame (cqtd.estimation.frames): a rotated IMU's yaw rate,
heading and acceleration, an odometry twist given in an offset frame, and unmeasured variances."""

import math

import numpy as np
import pytest

from cqtd.estimation.frames import (GRAVITY, Transform, imu_in_base, rotation_from_quaternion,
                                    twist_in_base, yaw_of)


def quat(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    s = math.sin(angle / 2)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2))


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def test_rotation_from_quaternion_and_yaw():
    r = rotation_from_quaternion(quat((0, 0, 1), 0.7))
    assert yaw_of(r) == pytest.approx(0.7)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError):
        rotation_from_quaternion((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        rotation_from_quaternion((math.nan, 0.0, 0.0, 1.0))


def test_an_imu_mounted_on_its_side_reports_the_base_yaw_rate():
    # IMU rolled +90 deg about base x: its y axis is the base's z axis. A base yaw rate of
    # 0.3 rad/s is the IMU's rotation about its own y axis; its z axis sees none of it (the
    # frame_id-ignoring node read 0 here, or a roll rate as yaw rate).
    mount = quat((1, 0, 0), math.pi / 2)
    t = Transform.from_quaternion(mount, (0.1, 0.0, 0.2))
    r_sb = t.rotation.T                                    # base -> sensor axes
    w_s = r_sb @ np.array([0.0, 0.0, 0.3])
    a_s = r_sb @ np.array([0.2, 0.0, GRAVITY])             # accelerating forward, level
    assert abs(w_s[2]) < 1e-12 and w_s[1] == pytest.approx(0.3)
    # The base heads 1.0 rad in the IMU's world: the IMU's attitude is that composed with the mount.
    q_ws = quat_mul(quat((0, 0, 1), 1.0), mount)
    cov = np.diag([1e-4, 4e-4, 9e-4])
    got = imu_in_base(w_s, cov, a_s, np.eye(3) * 1e-2, q_ws, np.diag([1e-3, 1e-3, 2e-3]), t)
    assert got.yaw_rate == pytest.approx(0.3)
    assert got.yaw_rate_var == pytest.approx(4e-4)         # the sensor's y variance
    assert got.yaw == pytest.approx(1.0)
    assert got.yaw_var == pytest.approx(2e-3)
    assert got.ax == pytest.approx(0.2)


def test_gravity_is_removed_through_the_orientation_on_a_slope():
    # Base pitched nose-up by 0.2 rad, standing still: gravity shows on the accelerometer's x.
    q_wb = quat((0, 1, 0), -0.2)
    r_wb = rotation_from_quaternion(q_wb)
    a_b = r_wb.T @ np.array([0.0, 0.0, GRAVITY])
    assert abs(a_b[0]) > 1.0
    got = imu_in_base((0, 0, 0), np.eye(3) * 1e-4, a_b, np.eye(3) * 1e-2, q_wb,
                      np.eye(3) * 1e-3, Transform.identity())
    assert got.ax == pytest.approx(0.0, abs=1e-9)
    level = imu_in_base((0, 0, 0), np.eye(3) * 1e-4, a_b, np.eye(3) * 1e-2, None,
                        np.eye(3), Transform.identity())
    assert level.yaw is None and level.ax == pytest.approx(a_b[0])   # no attitude: level assumed
    raw = imu_in_base((0, 0, 0), np.eye(3) * 1e-4, a_b, np.eye(3) * 1e-2, q_wb,
                      np.eye(3) * 1e-3, Transform.identity(), remove_gravity=False)
    assert raw.ax == pytest.approx(a_b[0])


def test_an_odometry_twist_in_an_offset_rotated_frame_is_moved_to_the_base_origin():
    # The twist's frame sits 0.5 m ahead of base, turned 90 deg left. The base moves forward at
    # 0.2 m/s and turns at 0.4 rad/s: that frame's origin moves (0.2, 0.2) in base axes.
    t = Transform.from_quaternion(quat((0, 0, 1), math.pi / 2), (0.5, 0.0, 0.0))
    v_point_base = np.array([0.2, 0.5 * 0.4, 0.0])
    r_sb = t.rotation.T
    lin_s, ang_s = r_sb @ v_point_base, r_sb @ np.array([0.0, 0.0, 0.4])
    cov = np.diag([1e-4, 4e-4, 1e6, 1e6, 1e6, 9e-4])      # vz, roll, pitch rates unmeasured
    (vx, vy, wz), c = twist_in_base(lin_s, ang_s, cov, t)
    assert (vx, vy, wz) == pytest.approx((0.2, 0.0, 0.4), abs=1e-12)
    assert c[0, 0] == pytest.approx(4e-4)                   # base x was the frame's -y
    assert np.all(np.abs(c) < 1.0)                          # no 1e6 leaked in
    (vx, vy, wz), c = twist_in_base((0.3, 0.1, 0.0), (0.0, 0.0, 0.2), cov, Transform.identity())
    assert (vx, vy, wz) == (0.3, 0.1, 0.2)
    np.testing.assert_allclose(c, np.diag([1e-4, 4e-4, 9e-4]))
