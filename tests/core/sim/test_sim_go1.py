"""cqtd.sim.go1: the simulated Go1 (response, slip, noise, drift, heights, determinism)."""

import math

import numpy as np
import pytest

from cqtd.io.task_file import Task, TaskSet
from cqtd.sim.go1 import (MockChampConfig, SimConfig, SimGo1, mount_distance,
                          start_pose_from_task)
from cqtd.terrain.elevation_map import ElevationMap

from repo_paths import ROOT

AMAX = (1.0, 1.0, 2.0)
QUIET = SimConfig(slip=0.0, velocity_noise_xy=0.0, velocity_noise_yaw=0.0, odom_yaw_bias=0.0,
                  gyro_noise=0.0, gyro_bias=0.0, pose_noise_xy=0.0, pose_noise_yaw=0.0)


def drive(sim, cmd, seconds, dt=0.02, t0=0.0):
    states = []
    n = int(round(seconds / dt))
    for i in range(n + 1):
        states.append(sim.step(t0 + i * dt, cmd))
    return states


def test_first_order_response_reaches_the_commanded_velocity():
    sim = SimGo1(QUIET, AMAX)
    states = drive(sim, (0.4, 0.0, 0.3), 3.0)
    vx = np.array([s.leg_twist[0] for s in states])
    assert vx[-1] == pytest.approx(0.4, abs=1e-3)
    assert (np.diff(vx) >= -1e-12).all()                       # monotone, no overshoot
    assert (np.abs(np.diff(vx)) <= AMAX[0] * 0.02 + 1e-9).all()  # CHAMP's acceleration limit
    # after the acceleration-limited start, the lag is first-order: about 1 - e^-1 of the
    # remaining gap closes per time constant; in any case well past halfway within 0.5 s
    i = int(0.5 / 0.02)
    assert 0.2 < vx[i] < 0.4
    # without slip or noise the true pose follows the legs: a circular arc of radius v / w
    x, y, yaw = states[-1].pose
    assert yaw == pytest.approx(states[-1].odom_pose[2], abs=1e-9)
    assert math.hypot(x - states[-1].odom_pose[0], y - states[-1].odom_pose[1]) < 1e-9


def test_deterministic_from_seed():
    a = drive(SimGo1(SimConfig(seed=7), AMAX, (1.0, 2.0, 0.5)), (0.3, 0.1, 0.2), 2.0)
    b = drive(SimGo1(SimConfig(seed=7), AMAX, (1.0, 2.0, 0.5)), (0.3, 0.1, 0.2), 2.0)
    c = drive(SimGo1(SimConfig(seed=8), AMAX, (1.0, 2.0, 0.5)), (0.3, 0.1, 0.2), 2.0)
    assert a == b
    assert a[-1].pose != c[-1].pose


def test_start_pose_and_slip():
    cfg = SimConfig(slip=0.1, velocity_noise_xy=0.0, velocity_noise_yaw=0.0, odom_yaw_bias=0.0)
    sim = SimGo1(cfg, AMAX, (2.0, -1.0, math.pi / 2))
    states = drive(sim, (0.5, 0.0, 0.0), 4.0)
    x, y, yaw = states[-1].pose
    assert x == pytest.approx(2.0, abs=1e-9) and yaw == pytest.approx(math.pi / 2)
    travelled = y + 1.0
    odom = states[-1].odom_pose[0]           # odom starts at the identity, walks along its x
    assert travelled == pytest.approx(0.9 * odom, rel=1e-6)


def test_noise_statistics_roughly_as_configured():
    cfg = SimConfig(gyro_noise=0.02, gyro_bias=0.01, pose_noise_xy=0.05, pose_noise_yaw=0.03,
                    pose_rate=50.0, odom_yaw_bias=0.02, seed=3)
    sim = SimGo1(cfg, AMAX)
    states = drive(sim, (0.2, 0.0, 0.1), 40.0)[1:]
    gyro_err = np.array([s.imu_rate - s.twist[2] for s in states])
    assert gyro_err.mean() == pytest.approx(0.01, abs=0.003)
    assert gyro_err.std() == pytest.approx(0.02, rel=0.1)
    meas = [(s.pose_measurement, s.pose) for s in states if s.pose_measurement is not None]
    assert len(meas) == pytest.approx(len(states), rel=0.05)   # 50 Hz pose at 50 Hz steps
    ex = np.array([m[0] - p[0] for m, p in meas])
    eyaw = np.array([(m[2] - p[2] + math.pi) % (2 * math.pi) - math.pi for m, p in meas])
    assert ex.std() == pytest.approx(0.05, rel=0.1) and abs(ex.mean()) < 0.01
    assert eyaw.std() == pytest.approx(0.03, rel=0.1)
    odom_rate_err = np.array([s.odom_twist[2] - s.leg_twist[2] for s in states])
    np.testing.assert_allclose(odom_rate_err, 0.02)
    cov = sim.pose_covariance().reshape(6, 6)
    assert cov[0, 0] == pytest.approx(0.05 ** 2) and cov[5, 5] == pytest.approx(0.03 ** 2)


def test_pose_rate():
    sim = SimGo1(SimConfig(pose_rate=10.0), AMAX)
    states = drive(sim, (0.0, 0.0, 0.0), 5.0)
    n = sum(s.pose_measurement is not None for s in states)
    assert n == pytest.approx(50, abs=2)


def test_imu_yaw_drifts_with_the_gyro_bias():
    cfg = QUIET.model_copy(update={"gyro_bias": 0.01})
    sim = SimGo1(cfg, AMAX, (0.0, 0.0, 0.3))
    s = drive(sim, (0.0, 0.0, 0.0), 10.0)[-1]
    assert s.pose[2] == pytest.approx(0.3)
    assert s.imu_yaw == pytest.approx(0.3 + 0.1, abs=1e-6)


def sloped_map():
    # z = 0.1 * x on a 10 m x 4 m map at 0.5 m
    xs = np.arange(21) * 0.5
    elev = np.tile(0.1 * xs, (9, 1))
    return ElevationMap(elev, 0.5, (0.0, 0.0))


def test_heights_from_a_sloped_map():
    sim = SimGo1(QUIET, AMAX, (1.0, 2.0, 0.0), sloped_map())
    states = drive(sim, (0.5, 0.0, 0.0), 6.0)
    for s in states[::25]:
        assert s.z == pytest.approx(0.1 * s.pose[0], abs=1e-6)
    assert states[-1].z > 0.35


def test_start_pose_from_task_uses_the_closed_chain(geom):
    emap = ElevationMap(np.zeros((40, 40)), 0.1, (0.0, 0.0))
    task = Task(start=(2.0, 2.0, 0.0), goal=(3.0, 3.0, float("nan")),
                start_headings=(1.5, 1.6), index=0)
    ts = TaskSet(map=emap, tasks=[task])
    a = start_pose_from_task(ts, geom, 0, 0)
    b = start_pose_from_task(ts, geom, 0, 1)
    assert a == pytest.approx((2.0 - 0.6, 2.0, 1.5))
    assert b == pytest.approx((2.0 + 0.6, 2.0, 1.6))
    with pytest.raises(ValueError):
        start_pose_from_task(ts, geom, 1, 0)


def test_mount_distance_includes_heights():
    d = mount_distance((0.0, 0.0, 0.0), (1.2, 0.0, 0.5), (0.42, 0.42))
    assert d == pytest.approx(math.hypot(1.2, 0.5))
    assert mount_distance((0, 0, 0), (1.2, 0, 0), (0.42, 0.52)) == pytest.approx(math.hypot(1.2, 0.1))


def test_nan_command_rejected_and_mock_config_nested_dict():
    sim = SimGo1(QUIET, AMAX)
    with pytest.raises(ValueError):
        sim.step(0.0, (float("nan"), 0.0, 0.0))
    cfg = MockChampConfig.model_validate({"sim": {"seed": 4, "slip": 0.05}, "start_x": 1})
    assert cfg.sim.seed == 4 and cfg.start_x == 1.0 and cfg.mode == "sim"


def test_joint_positions_stand_and_trot():
    from cqtd.sim.go1 import GO1_JOINTS, joint_positions
    assert len(GO1_JOINTS) == 12 and GO1_JOINTS[0] == "FL_hip_joint"
    assert joint_positions(0.3, False) == joint_positions(0.7, False)
    a, b = joint_positions(0.125, True), joint_positions(0.375, True)
    assert a != b
    assert a[1] == pytest.approx(-a[4] + 2 * 0.67)   # FL and FR thighs in anti-phase


def test_standing_robot_does_not_drift():
    sim = SimGo1(SimConfig(velocity_noise_xy=0.1, velocity_noise_yaw=0.1), AMAX, (1.0, 2.0, 0.5))
    s = drive(sim, (0.0, 0.0, 0.0), 5.0)[-1]
    assert s.pose == (1.0, 2.0, 0.5)


def test_shipped_mock_yaml_matches_the_model_defaults():
    import yaml
    from pathlib import Path
    from cqtd.sim.go1 import SimPayloadConfig
    cfg = ROOT / "catkin_ws/src/go1_champ_bridge/config"
    assert MockChampConfig.model_validate(yaml.safe_load((cfg / "mock.yaml").read_text())) \
        == MockChampConfig()
    assert SimPayloadConfig.model_validate(
        yaml.safe_load((cfg / "sim_payload.yaml").read_text())) == SimPayloadConfig()
