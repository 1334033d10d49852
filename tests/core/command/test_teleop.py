"""Team teleop (cqtd.command.teleop): rigid payload kinematics, common scaling, gating, keys."""

import math

import numpy as np
import pytest
import yaml

from cqtd.command.teleop import (KeyboardConfig, KeyTeleop, TeamTeleop, TeamTeleopConfig,
                                 key_to_payload_twist, team_twist_to_robot_twists)

from repo_paths import ROOT

LIMITS = np.array([[0.5, 0.25, 0.5], [0.5, 0.25, 0.5]])


def team(psi, headings, cx=1.0, cy=-2.0, span=1.2):
    u = 0.5 * span * np.array([math.cos(psi), math.sin(psi)])
    return [(cx - u[0], cy - u[1], headings[0]), (cx + u[0], cy + u[1], headings[1])]


def to_map(pose, cmd):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([c * cmd[0] - s * cmd[1], s * cmd[0] + c * cmd[1]])


def test_side_by_side_forward_is_forward_for_both():
    poses = team(0.0, (0.5 * math.pi, 0.5 * math.pi))
    out = team_twist_to_robot_twists((0.3, 0.0, 0.0), poses, LIMITS)
    np.testing.assert_allclose(out, [[0.3, 0.0, 0.0], [0.3, 0.0, 0.0]], atol=1e-12)
    # along the axis (towards robot 2) is the robots' right (-y in their body frame)
    out = team_twist_to_robot_twists((0.0, 0.1, 0.0), poses, LIMITS)
    np.testing.assert_allclose(out, [[0.0, -0.1, 0.0], [0.0, -0.1, 0.0]], atol=1e-12)


def test_turning_in_place_side_by_side():
    poses = team(0.0, (0.5 * math.pi, 0.5 * math.pi))
    out = team_twist_to_robot_twists((0.0, 0.0, 0.2), poses, LIMITS)
    # robot 1 (at -0.6 along the axis) walks backwards, robot 2 forwards, both turn at 0.2
    np.testing.assert_allclose(out, [[-0.12, 0.0, 0.2], [0.12, 0.0, 0.2]], atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_mount_velocities_are_rigid_and_within_limits(seed):
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-math.pi, math.pi)
    poses = team(psi, rng.uniform(-math.pi, math.pi, 2), cx=rng.normal(), cy=rng.normal())
    cmd = rng.normal(0.0, 1.0, 3)   # often far beyond the limits
    out = team_twist_to_robot_twists(cmd, poses, LIMITS)
    assert (np.abs(out) <= LIMITS + 1e-12).all()
    # one common factor: both turn at the same rate, and that rate is the scaled command's
    assert out[0, 2] == pytest.approx(out[1, 2])
    k = out[0, 2] / cmd[2]
    assert 0.0 < k <= 1.0 + 1e-12
    va, vb = to_map(poses[0], out[0]), to_map(poses[1], out[1])
    r = np.array(poses[1][:2]) - np.array(poses[0][:2])
    # rigid: the mounts' distance does not change, and v_b - v_a = omega x r
    assert np.dot(vb - va, r) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(vb - va, out[0, 2] * np.array([-r[1], r[0]]), atol=1e-9)
    # the centre moves as asked (scaled by the same factor)
    axis = np.array([math.cos(psi), math.sin(psi)])
    normal = np.array([-axis[1], axis[0]])
    np.testing.assert_allclose(0.5 * (va + vb), k * (cmd[0] * normal + cmd[1] * axis), atol=1e-9)
    # the binding limit is reached exactly when scaling was needed
    if k < 1.0 - 1e-9:
        assert np.max(np.abs(out) / LIMITS) == pytest.approx(1.0)


def test_team_teleop_gating():
    tt = TeamTeleop(TeamTeleopConfig(), LIMITS)
    poses = team(0.0, (0.5 * math.pi, 0.5 * math.pi))
    tt.pose(0, 0.0, poses[0])
    tt.pose(1, 0.0, poses[1])
    tt.offer(0.0, (0.2, 0.0, 0.0))
    alive, out = tt.update(0.1)
    assert not alive and not out.any()           # no heartbeat: nothing
    tt.enable_heartbeat(0.1, True)
    alive, out = tt.update(0.15)
    assert alive and out[:, 0] == pytest.approx([0.2, 0.2])
    tt.enable_heartbeat(0.4, True)
    alive, out = tt.update(0.45)                 # command stale (0.45 s old): zero, still held
    assert alive and not out.any()
    tt.offer(0.45, (0.2, 0.0, 0.0))
    tt.pose(0, 0.45, poses[0])
    alive, out = tt.update(0.6)                  # robot 2's pose is 0.6 s old: zero
    assert alive and not out.any()
    assert not tt.update(0.8)[0]                 # heartbeat timed out
    assert not tt.pose(0, 0.1, poses[0])         # out of order
    assert not tt.offer(0.9, (float("nan"), 0.0, 0.0))
    assert tt.rejected == 2


def test_key_mapping():
    cfg = KeyboardConfig()
    assert key_to_payload_twist("w", cfg) == (cfg.speed_normal, 0.0, 0.0)
    assert key_to_payload_twist("s", cfg) == (-cfg.speed_normal, 0.0, 0.0)
    assert key_to_payload_twist("d", cfg) == (0.0, cfg.speed_axis, 0.0)
    assert key_to_payload_twist("a", cfg) == (0.0, -cfg.speed_axis, 0.0)
    assert key_to_payload_twist("q", cfg) == (0.0, 0.0, cfg.yaw_rate)
    assert key_to_payload_twist("E", cfg) == (0.0, 0.0, -cfg.yaw_rate)
    assert key_to_payload_twist(" ", cfg) == (0.0, 0.0, 0.0)
    assert key_to_payload_twist("x", cfg) is None
    assert key_to_payload_twist("\x1b[A", cfg) is None


def test_key_state_holds_then_releases():
    kt = KeyTeleop(KeyboardConfig(key_timeout=0.5))
    assert kt.command(0.0) is None
    kt.press(0.0, "w")
    assert kt.command(0.4) == (0.2, 0.0, 0.0)
    kt.press(0.4, "x")                      # unknown keys change nothing
    assert kt.command(0.45) == (0.2, 0.0, 0.0)
    assert kt.command(0.6) is None          # released after key_timeout
    kt.press(1.0, "q")
    kt.press(1.1, " ")                      # space stops at once
    assert kt.command(1.1) is None
    kt.press(1.2, "\x03")
    assert kt.quit and kt.command(1.2) is None


def test_shipped_yaml_parses_to_the_documented_defaults():
    path = (ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config"
            / "teleop.yaml")
    data = yaml.safe_load(path.read_text())
    assert set(data) == {"team_teleop", "teleop_keyboard"}
    assert TeamTeleopConfig.model_validate(data["team_teleop"]) == TeamTeleopConfig()
    assert KeyboardConfig.model_validate(data["teleop_keyboard"]) == KeyboardConfig()
