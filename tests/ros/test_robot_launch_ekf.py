"""robot.launch's EKF lines (issue 19): the pose EKF starts from the first pose with the mock
(which publishes one), from odometry in the field, at a given pose with ekf_start:=param; the
shipped ekf.yaml is loaded under them. Checked on the parameters roslaunch resolves
(``roslaunch --dump-params``), without starting anything."""

import os
import subprocess

import pytest
import yaml

from ros_harness import REPO

LAUNCH = os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "launch")


def dump(launch: str, *args: str) -> dict:
    out = subprocess.run(["roslaunch", "--dump-params", os.path.join(LAUNCH, launch)] + list(args),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True,
                         timeout=60, check=True).stdout
    return yaml.safe_load(out)


def test_the_mock_starts_the_ekf_from_the_absolute_pose_the_field_from_odometry():
    sim = dump("robot.launch", "mock:=true")
    assert sim["/go1_a/pose_ekf/filter/initial_pose/source"] == "absolute"
    field = dump("robot.launch")
    assert field["/go1_a/pose_ekf/filter/initial_pose/source"] == "odometry"
    assert field["/go1_a/pose_ekf/filter/odom/fuse"] == ["vx", "vy", "yaw_rate"]
    assert field["/go1_a/pose_ekf/filter/imu/fuse"] == ["yaw_rate"]


def test_a_placed_robot_starts_at_its_param_pose():
    p = dump("robot.launch", "robot:=go1_b", "robot_index:=1", "ekf_start:=param",
             "initial_x:=1.5", "initial_y:=-2", "initial_yaw:=0.5")
    assert p["/go1_b/pose_ekf/filter/initial_pose/source"] == "param"
    assert p["/go1_b/pose_ekf/filter/initial_pose/x"] == pytest.approx(1.5)
    assert p["/go1_b/pose_ekf/filter/initial_pose/y"] == pytest.approx(-2.0)
    assert isinstance(p["/go1_b/pose_ekf/filter/initial_pose/y"], float)
    assert p["/go1_b/pose_ekf/filter/initial_pose/yaw"] == pytest.approx(0.5)


def test_two_filter_runs_an_odom_instance_beside_the_map_instance():
    one = dump("robot.launch")
    assert one["/go1_a/pose_ekf/instance"] == "single"
    assert not any(k.startswith("/go1_a/pose_ekf_odom/") for k in one)
    two = dump("robot.launch", "two_filter:=true")
    assert two["/go1_a/pose_ekf/instance"] == "map"
    assert two["/go1_a/pose_ekf/filter/pose/fuse"] == ["x", "y", "yaw"]
    assert two["/go1_a/pose_ekf_odom/instance"] == "odom"
    assert two["/go1_a/pose_ekf_odom/filter/pose/fuse"] == []
    assert two["/go1_a/pose_ekf_odom/filter/initial_pose/source"] == "odometry"
