"""cqtd.command.bridge: the command ramp, velocity clamp, watchdog, CHAMP health, stamp gate."""

import numpy as np
import pytest
from pydantic import ValidationError

from cqtd.command.bridge import (BridgeConfig, ChampHealth, CommandBridge, CommandMode,
                                 StampGate, StampVerdict, accel_array, limits_array)
from cqtd.calibration import DEFAULT_CALIBRATION_DIR, load_robot_calibration

from repo_paths import ROOT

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


def test_clock_jump_back_makes_an_old_command_stale_not_fresh():
    # the command arrived at 100 s; the clock jumps back to 90 s: its age is unknown, so the
    # output ramps down instead of walking on it until the clock catches up
    b = CommandBridge(BridgeConfig(command_timeout=0.25), VMAX, AMAX)
    run(b, (0.5, 0.0, 0.0), 99.0, 100.0)
    b.update(90.0, (0.5, 0.0, 0.0), 99.98)
    out = b.update(90.1, (0.5, 0.0, 0.0), 99.98)
    assert b.mode == CommandMode.RAMP_DOWN
    assert out[0] == pytest.approx(0.5 - 1.0 * 0.1)
    out = run(b, (0.5, 0.0, 0.0), 90.12, 91.0, stamp=99.98, fresh=False)
    assert out[-1][0] == 0.0


def test_champ_health_after_a_clock_jump_back_is_not_ok():
    h = ChampHealth(0.5)
    h.odom_received(100.0)
    h.imu_received(100.0)
    assert h.ok(99.8)                          # small negative ages (thread races) are fine
    assert not h.ok(90.0)                      # 10 s "in the future": unknown age, not fresh
    h.odom_received(90.0)
    h.imu_received(90.0)
    assert h.ok(90.1)


def test_stamp_gate_drops_old_and_repeated():
    g = StampGate("odom/raw", 0.25)
    assert g.check(1.0, 1.0).accepted and g.check(1.5, 1.5).accepted
    repeated, older = g.check(1.5, 1.52), g.check(1.4, 1.52)
    assert repeated.verdict is StampVerdict.OUT_OF_ORDER
    assert older.verdict is StampVerdict.OUT_OF_ORDER
    assert older.reason == ("odom/raw stamp 0.100 s behind the newest accepted one: dropped "
                            "(out of order)")
    assert g.check(1.6, 1.6).accepted


def test_stamp_jump_ahead_is_named_and_the_next_message_passes():
    g = StampGate("odom/raw", 0.25)
    assert g.check(5.00, 5.00).accepted
    jump = g.check(15.02, 5.02)                # one message stamped +10 s (clock jump)
    assert jump.verdict is StampVerdict.STAMP_JUMP and not jump.accepted
    assert jump.offset == pytest.approx(10.0)
    assert jump.reason == ("odom/raw stamp 10.00 s ahead of the receive time: dropped "
                           "(clock jump?)")
    assert g.newest == 5.00                    # not remembered as the newest stamp
    assert g.check(5.04, 5.04).accepted        # recovery: the very next message
    assert g.recent_jump(5.3, 0.5) == jump.reason
    assert g.recent_jump(5.6, 0.5) == ""


def test_stamp_jump_behind_is_named_and_dropped():
    g = StampGate("imu/data", 0.25)
    assert g.check(20.0, 20.0).accepted
    jump = g.check(10.02, 20.02)
    assert jump.verdict is StampVerdict.STAMP_JUMP
    assert jump.reason == "imu/data stamp 10.00 s behind the receive time: dropped (clock jump?)"
    assert g.check(20.04, 20.04).accepted
    # a stamp within the tolerance (latency, clock sync) is fine
    assert g.check(20.10, 20.30).accepted


def test_receive_clock_jump_back_restarts_the_order_check():
    g = StampGate("odom/raw", 0.25)
    for k in range(5):
        assert g.check(100.0 + 0.02 * k, 100.0 + 0.02 * k).accepted
    # this machine's clock (and CHAMP's stamps with it) jumps back by 10 s: the newest accepted
    # stamp is now 10 s ahead of the receive time; without the reset all would be out of order
    first = g.check(90.10, 90.10)
    assert first.accepted and first.reset and first.reset_lead == pytest.approx(9.98)
    second = g.check(90.12, 90.12)
    assert second.accepted and not second.reset
    # a stamp still on the old clock is now a stamp jump, not the new newest
    assert g.check(100.2, 90.14).verdict is StampVerdict.STAMP_JUMP
    assert g.check(90.16, 90.16).accepted


def test_stamp_tolerance_must_be_below_champ_timeout():
    assert BridgeConfig().stamp_tolerance < BridgeConfig().champ_timeout
    with pytest.raises(ValidationError, match="stamp_tolerance"):
        BridgeConfig(stamp_tolerance=0.5, champ_timeout=0.5)
    with pytest.raises(ValidationError):
        BridgeConfig(stamp_tolerance=0.0)
    with pytest.raises(ValueError):
        StampGate("odom/raw", 0.0)


def test_shipped_bridge_yaml_matches_the_model_defaults():
    import yaml
    from pathlib import Path
    path = ROOT / "catkin_ws/src/go1_champ_bridge/config/bridge.yaml"
    assert BridgeConfig.model_validate(yaml.safe_load(path.read_text())) == BridgeConfig()


def test_champ_whose_odometry_connection_closes_is_gone_at_once():
    from cqtd.command.bridge import ChampHealth

    h = ChampHealth(0.5, require_imu=False)
    h.connection(False)
    h.odom_received(1.0)
    h.connection(True)
    assert h.ok(1.01)
    h.connection(False)             # CHAMP's process died: not ok before the timeout
    assert not h.ok(1.02) and h.gone
    h.connection(True)
    assert not h.ok(1.03)           # connected again, but nothing heard yet
    h.odom_received(1.5)
    assert h.ok(1.5) and not h.gone


def test_a_command_source_that_disconnects_ramps_down_at_once():
    from cqtd.command.bridge import BridgeConfig, CommandBridge, CommandMode

    b = CommandBridge(BridgeConfig(command_timeout=0.25), [0.5, 0.25, 0.5], [1.0, 1.0, 1.0])
    b.source_connection(0.0, True)
    for k in range(30):                          # up to 0.3 m/s
        t = 0.02 * k
        b.update(t, (0.3, 0.0, 0.0), t)
    assert b.mode is CommandMode.ACTIVE and abs(b.output[0] - 0.3) < 1e-9
    b.source_connection(0.6, False)              # the mux died: its last command is stale now
    out = b.update(0.62, (0.3, 0.0, 0.0), 0.58)
    assert b.mode is CommandMode.RAMP_DOWN and abs(out[0] - 0.26) < 1e-9   # 0.04 s at 1 m/s^2
    b.source_connection(0.7, True)               # respawned: its first new command counts
    b.update(0.72, (0.3, 0.0, 0.0), 0.71)
    assert b.mode is CommandMode.ACTIVE
