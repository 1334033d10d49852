"""cqtd.sim.go1, what real robots add (issue 19): slip episodes where the leg odometry disagrees
with the gyro, a drifting and jumping gyro bias, an odometry covariance that does not match its
errors, and an IMU mounted rotated in a frame of its own. Off by default: the defaults'
sequences are unchanged."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from cqtd.estimation.frames import Transform, imu_in_base
from cqtd.sim.go1 import (GRAVITY, ImuMount, MockChampConfig, SimConfig, SimGo1, imu_reading,
                          quaternion_from_rpy)

AMAX = (1.0, 1.0, 2.0)
CMD = (0.4, 0.0, 0.1)


def drive(sim, seconds, dt=0.02, cmd=CMD):
    return [sim.step(i * dt, cmd) for i in range(int(round(seconds / dt)) + 1)]


def test_realism_switched_off_leaves_the_default_run_unchanged():
    a = drive(SimGo1(SimConfig(seed=3), AMAX), 3.0)
    b = drive(SimGo1(SimConfig(seed=3, slip_episodes=[], gyro_bias_walk=0.0, gyro_bias_jumps=[],
                               odom_covariance_scale=1.0), AMAX), 3.0)
    assert [s.pose for s in a] == [s.pose for s in b]
    assert [s.imu_rate for s in a] == [s.imu_rate for s in b]
    assert not any(s.slipping for s in a) and all(s.gyro_bias == 0.002 for s in a)


def test_a_slip_episode_makes_the_odometry_turn_where_the_robot_does_not():
    cfg = SimConfig(seed=1, slip=0.0, slip_episodes=[[2.0, 3.0]], slip_episode_speed_loss=0.2,
                    slip_episode_odom_yaw_rate=0.5, gyro_noise=0.0)
    states = drive(SimGo1(cfg, AMAX), 4.0)
    inside = [s for s in states if 2.0 < s.t < 3.0]
    outside = [s for s in states if 1.5 < s.t < 2.0 or 3.1 < s.t]
    assert all(s.slipping for s in inside) and not any(s.slipping for s in outside)
    for s in inside:
        assert s.odom_twist[2] - s.twist[2] == pytest.approx(0.5 + cfg.odom_yaw_bias, abs=0.05)
        assert s.imu_rate - s.twist[2] == pytest.approx(cfg.gyro_bias, abs=1e-9)  # gyro: truth
        assert s.twist[0] == pytest.approx(0.8 * s.leg_twist[0], abs=0.04)       # speed lost
    for s in outside:
        assert abs(s.odom_twist[2] - s.twist[2]) < 0.05


def test_the_gyro_bias_drifts_and_jumps_deterministically():
    cfg = SimConfig(seed=5, gyro_bias_walk=0.01, gyro_bias_jumps=[[2.0, 0.05]])
    a = drive(SimGo1(cfg, AMAX), 4.0)
    b = drive(SimGo1(cfg, AMAX), 4.0)
    assert [s.gyro_bias for s in a] == [s.gyro_bias for s in b]
    before = [s.gyro_bias for s in a if s.t < 2.0]
    assert np.std(before) > 1e-4                               # it walks
    # The same walk without the jump: 0.05 rad/s apart from t = 2 s on, equal before.
    c = drive(SimGo1(SimConfig(seed=5, gyro_bias_walk=0.01), AMAX), 4.0)
    for sa, sc in zip(a, c):
        assert sa.gyro_bias - sc.gyro_bias == pytest.approx(0.05 if sa.t >= 2.0 - 1e-9 else 0.0,
                                                            abs=1e-12)


def test_the_reported_odometry_covariance_can_lie():
    honest = SimGo1(SimConfig(), AMAX).odom_twist_covariance()
    liar = SimGo1(SimConfig(odom_covariance_scale=0.01), AMAX).odom_twist_covariance()
    assert liar[0] == pytest.approx(0.01 * honest[0]) and liar[35] == pytest.approx(0.01 * honest[35])
    assert liar[14] == honest[14] == 1e6                       # unmeasured stays unmeasured


def test_a_mounted_imu_reads_in_its_own_axes_and_its_frame_recovers_the_base():
    state = drive(SimGo1(SimConfig(seed=2), AMAX), 2.0)[-1]
    mount = quaternion_from_rpy(math.pi / 2, 0.0, 0.3)
    r = imu_reading(state, mount)
    assert abs(r.angular_velocity[2]) < 0.5 * abs(state.imu_rate)   # not on its z axis
    back = imu_in_base(r.angular_velocity, np.eye(3) * 1e-4, r.linear_acceleration,
                       np.eye(3) * 1e-2, r.orientation, np.eye(3) * 1e-3,
                       Transform.from_quaternion(mount))
    assert back.yaw_rate == pytest.approx(state.imu_rate, abs=1e-9)
    assert back.yaw == pytest.approx(state.imu_yaw, abs=1e-9)
    assert back.ax == pytest.approx(0.0, abs=1e-9)
    level = imu_reading(state)
    assert level.angular_velocity == (0.0, 0.0, state.imu_rate)
    assert level.linear_acceleration == (0.0, 0.0, GRAVITY)


def test_mount_and_episode_config_is_checked():
    assert MockChampConfig().imu == ImuMount()
    assert MockChampConfig.model_validate({"imu": {"frame": "go1_a/imu_link", "roll": 1.57}})
    for bad in ({"imu": {"roll": 1.0}}, {"sim": {"slip_episodes": [[3.0, 2.0]]}},
                {"sim": {"slip_episodes": [[1.0]]}}, {"sim": {"gyro_bias_jumps": [[1.0, math.nan]]}}):
        with pytest.raises(ValidationError):
            MockChampConfig.model_validate(bad)
