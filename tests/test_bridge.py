"""cqtd.command.bridge: the command ramp, velocity clamp, watchdog, CHAMP health, stamp order."""

import numpy as np
import pytest
from pydantic import ValidationError

from cqtd.command.bridge import (BridgeConfig, ChampHealth, CommandBridge, CommandMode,
                                 StampOrder, accel_array, limits_array)
from cqtd.calibration import DEFAULT_CALIBRATION_DIR, load_robot_calibration

VMAX = np.array([0.5, 0.25, 0.5])
AMAX = np.array([1.0, 1.0, 2.0])
DT = 0.02


def run(bridge, cmd, t0, t1, stamp=None, fresh=True):
    """Update at 50 Hz from t0 to t1 (exclusive); the command re-stamped each tick if fresh."""
    out = []
    t = t0
    while t < t1 - 1e-9:
        out.append(bridge.update(t, cmd, t if fresh else stamp))
        t += DT
    return np.array(out)


def test_ramp_respects_acceleration_limits_and_reaches_the_command():
    b = CommandBridge(BridgeConfig(), VMAX, AMAX)
    out = run(b, (0.4, -0.2, 0.3), 0.0, 1.0)
    steps = np.abs(np.diff(out, axis=0))
    assert (steps <= AMAX * DT + 1e-12).all()
    assert out[1, 0] == pytest.approx(AMAX[0] * DT)          # the first step is the full a*dt
    np.testing.assert_allclose(out[-1], [0.4, -0.2, 0.3], atol=1e-12)


def test_overfast_command_is_scaled_keeping_its_direction():
    b = CommandBridge(BridgeConfig(), VMAX, AMAX)
    out = run(b, (1.0, 0.25, 0.0), 0.0, 3.0)
    # ratio max(1.0/0.5, 0.25/0.25) = 2: the whole vector halves
    np.testing.assert_allclose(out[-1], [0.5, 0.125, 0.0], atol=1e-12)
    assert (np.abs(out) <= VMAX + 1e-12).all()


def test_stale_command_ramps_down_then_hard_zero():
    cfg = BridgeConfig(command_timeout=0.25)
    b = CommandBridge(cfg, VMAX, AMAX)
    run(b, (0.5, 0.0, 0.5), 0.0, 1.0)
    last_stamp = 0.98
    out = b.update(1.1, (0.5, 0.0, 0.5), last_stamp)          # 0.12 s old: still active
    assert b.mode == CommandMode.ACTIVE and out[0] == pytest.approx(0.5)
    out = b.update(1.3, (0.5, 0.0, 0.5), last_stamp)          # 0.32 s old: ramp toward zero
    assert b.mode == CommandMode.RAMP_DOWN
    assert out[0] == pytest.approx(0.5 - 1.0 * 0.2)
    out = b.update(1.49, (0.5, 0.0, 0.5), last_stamp)         # 0.51 s > 2 x timeout: zero
    assert b.mode == CommandMode.ZERO
    assert (out == 0.0).all()


def test_no_command_is_zero():
    b = CommandBridge(BridgeConfig(), VMAX, AMAX)
    assert (b.update(0.0, None, None) == 0).all()
    assert (b.update(1.0, None, None) == 0).all()
    assert b.mode == CommandMode.ZERO


def test_time_going_backwards_is_no_step():
    b = CommandBridge(BridgeConfig(), VMAX, AMAX)
    b.update(10.0, (0.5, 0, 0), 10.0)
    out = b.update(5.0, (0.5, 0, 0), 5.0)
    assert out[0] == 0.0


def test_limits_from_the_shipped_calibration():
    cal = load_robot_calibration(DEFAULT_CALIBRATION_DIR + "/go1_a.yaml")
    np.testing.assert_allclose(limits_array(cal.velocity_limits), VMAX)
    np.testing.assert_allclose(accel_array(cal.acceleration_limits), AMAX)


def test_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(ValidationError):
        BridgeConfig.model_validate({"command_timeout": 0.25, "bogus": 1})
    with pytest.raises(ValidationError):
        BridgeConfig.model_validate({"command_timeout": -1.0})
    assert BridgeConfig.model_validate({"command_timeout": 1}).command_timeout == 1.0


def test_champ_health_needs_fresh_odom_and_imu():
    h = ChampHealth(0.5)
    assert not h.ok(0.0)
    h.odom_received(1.0)
    assert not h.ok(1.0)                       # no IMU yet
    h.imu_received(1.0)
    assert h.ok(1.4)
    assert not h.ok(1.6)
    h2 = ChampHealth(0.5, require_imu=False)
    h2.odom_received(1.0)
    assert h2.ok(1.2) and not h2.ok(1.51)


def test_stamp_order_drops_old_and_repeated():
    s = StampOrder()
    assert s.accept(1.0) and s.accept(1.5)
    assert not s.accept(1.5) and not s.accept(1.2)
    assert s.accept(1.6)


def test_shipped_bridge_yaml_matches_the_model_defaults():
    import yaml
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "catkin_ws/src/go1_champ_bridge/config/bridge.yaml"
    assert BridgeConfig.model_validate(yaml.safe_load(path.read_text())) == BridgeConfig()
