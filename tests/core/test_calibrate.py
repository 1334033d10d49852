"""cqtd calibrate: the fit on made-up series with known parameters, and on a bag the mock
recorded (a real mock_champ_node, a real calibration run, rosbag's recorder): it recovers the
mock's known lag, slip and gyro bias."""

import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from cqtd.calibration import load_robot_calibration
from cqtd.calibration_fit import Run, fit_run, simulate, with_dynamics
from cqtd.cli import main as cli_main

from repo_paths import ROOT

A_MAX = (1.0, 1.0, 2.0)


def synthetic(tau=0.2, scale=(0.9, 0.95, 0.8), bias=0.003, seed=0):
    rng = np.random.default_rng(seed)
    cmd_t = np.arange(0.0, 30.0, 0.02)
    cmd = np.zeros((len(cmd_t), 3))
    cmd[(cmd_t > 3) & (cmd_t < 6), 0] = 0.3
    cmd[(cmd_t > 9) & (cmd_t < 12), 1] = -0.15
    cmd[(cmd_t > 15) & (cmd_t < 18), 2] = 0.4
    meas_t = cmd_t + 0.01
    v = simulate(cmd_t, cmd, meas_t, [tau], A_MAX)[0] * np.asarray(scale)
    meas = v + rng.normal(0.0, 0.005, v.shape)
    gyro = v[:, 2] + bias + rng.normal(0.0, 0.005, len(meas_t))
    return Run(cmd_t, cmd, meas_t, meas, meas_t, gyro, "made up")


def test_the_fit_recovers_known_parameters():
    fit = fit_run(synthetic(), A_MAX)
    assert fit.time_constant == pytest.approx(0.2, abs=0.015)
    for k, s in zip(("vx", "vy", "wz"), (0.9, 0.95, 0.8)):
        assert fit.velocity_scale[k] == pytest.approx(s, abs=0.02)
    assert fit.yaw_rate_bias == pytest.approx(0.003, abs=0.001) and fit.rest_samples > 500


def test_the_dynamics_block_replaces_an_older_one_and_keeps_the_rest(tmp_path):
    text = "# head\nname: go1_a\n# old fit\ndynamics:\n  time_constant: 9\nmount_height: 0.4\n"
    out = with_dynamics(text, "# new\ndynamics:\n  time_constant: 0.1\n")
    assert out.count("dynamics:") == 1 and "# old fit" not in out and "time_constant: 0.1" in out
    assert out.startswith("# head\nname: go1_a\n# new\n") and "mount_height: 0.4" in out


def test_a_bag_without_a_run_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "x.bag"
    bad.write_bytes(b"not a bag")
    assert cli_main(["calibrate", str(bad), "--robot", "go1_a"]) == 2
    assert "not a readable bag" in capsys.readouterr().out


def test_recovers_the_mocks_parameters_from_a_recorded_run(ros_master, tmp_path):
    import rospy

    cfg = yaml.safe_load(open(os.path.join(ROOT, "catkin_ws", "src",
                                           "go1_champ_bridge", "config", "mock.yaml")))
    sim = dict(cfg.get("sim", {}), time_constant=0.25, slip=0.05, gyro_bias=0.004,
               odom_yaw_bias=0.0)
    cfg.update(sim=sim, robot="go1_a")
    rospy.set_param("/go1_a/mock_champ_node", cfg)
    mock = ros_master.start_node("go1_champ_bridge", "mock_champ_node", "mock_champ_node",
                                 "/go1_a")
    bag = str(tmp_path / "run.bag")
    try:
        run = subprocess.run([sys.executable, "-m", "cqtd_ros1.calibration_run", "--robot",
                              "go1_a", "--out", bag], env=ros_master.env, timeout=180,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             universal_newlines=True)
        assert run.returncode == 0, run.stdout
    finally:
        ros_master.stop_node(mock)
    out = str(tmp_path / "go1_a.yaml")
    assert cli_main(["calibrate", bag, "--robot", "go1_a", "--out", out]) == 0
    dyn = load_robot_calibration(out).dynamics
    assert dyn.time_constant == pytest.approx(0.25, abs=0.04)
    for k in ("vx", "vy", "wz"):
        assert getattr(dyn.velocity_scale, k) == pytest.approx(0.95, abs=0.03), k
    assert dyn.yaw_rate_bias == pytest.approx(0.004, abs=0.0015)
    assert dyn.fitted.bag == os.path.abspath(bag) and os.path.exists(out[:-5] + ".png")
    # leg odometry over-reports the slip: against it the legs read ~1
    odom = str(tmp_path / "odom.yaml")
    assert cli_main(["calibrate", bag, "--robot", "go1_a", "--measured", "odom/raw",
                     "--out", odom]) == 0
    assert load_robot_calibration(odom).dynamics.velocity_scale.vx == pytest.approx(1.0, abs=0.03)
    # the absolute pose (10 Hz, 2 cm noise), differentiated, measures the true motion too
    pose = str(tmp_path / "pose.yaml")
    assert cli_main(["calibrate", bag, "--robot", "go1_a", "--measured", "pose",
                     "--out", pose]) == 0
    dyn = load_robot_calibration(pose).dynamics
    assert dyn.velocity_scale.vx == pytest.approx(0.95, abs=0.05)
    assert dyn.yaw_rate_bias == pytest.approx(0.004, abs=0.0015)
