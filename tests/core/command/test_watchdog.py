"""cqtd.command.watchdog: quiet while the bridge lives, a ramp to zero when it dies, zero before."""


import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from cqtd.calibration import DEFAULT_CALIBRATION_DIR, load_robot_calibration
from cqtd.command.bridge import accel_array, limits_array
from cqtd.command.watchdog import CommandWatchdog, WatchdogConfig, WatchdogMode

from repo_paths import ROOT

VMAX = np.array([0.5, 0.25, 0.5])
AMAX = np.array([1.0, 1.0, 2.0])
DT = 0.02                                   # the default rate, 50 Hz
CONFIG = (ROOT / "catkin_ws" / "src" / "go1_champ_bridge"
          / "config" / "watchdog.yaml")


def watchdog(start=0.0, **cfg):
    return CommandWatchdog(WatchdogConfig(**cfg), VMAX, AMAX, start)


def ticks(w, t0, t1, bridge=None):
    """Update at 50 Hz from t0 to t1 (exclusive); ``bridge``: the command the bridge sends just
    before each tick (None: the bridge is silent). Returns [(t, output or None)]."""
    out = []
    t = t0
    while t < t1 - 1e-9:
        if bridge is not None:
            w.bridge_command(t - 0.001, bridge)
        out.append((t, w.update(t)))
        t += DT
    return out


def test_quiet_while_the_bridge_is_alive():
    w = watchdog()
    out = ticks(w, 0.0, 2.0, bridge=(0.4, 0.1, 0.3))
    assert all(o is None for _, o in out)
    assert w.mode == WatchdogMode.QUIET
    # a bridge message every 0.15 s (< bridge_timeout 0.2 s) still counts as alive
    t = 2.0
    for _ in range(20):
        w.bridge_command(t, (0.4, 0.0, 0.0))
        assert w.update(t + 0.15) is None
        t += 0.15


def test_bridge_silence_ramps_its_last_command_to_zero_at_the_acceleration_limits():
    w = watchdog(bridge_timeout=0.2)
    ticks(w, 0.0, 1.0, bridge=(0.5, -0.2, 0.4))       # last bridge message at 0.979
    out = ticks(w, 1.0, 2.0)
    quiet = [t for t, o in out if o is None]
    sent = [(t, o) for t, o in out if o is not None]
    assert max(quiet) <= 0.979 + 0.2 + 1e-9            # silent up to bridge_timeout ...
    assert sent[0][0] - 0.979 <= 0.2 + DT + 1e-9       # ... and not one tick more
    first = sent[0][1]
    np.testing.assert_allclose(first, [0.5 - 1.0 * DT, -0.2 + 1.0 * DT, 0.4 - 2.0 * DT])
    values = np.array([[0.5, -0.2, 0.4]] + [o for _, o in sent])   # from the last command
    steps = np.abs(np.diff(values, axis=0))
    assert (steps <= AMAX * DT + 1e-12).all()          # never faster than the robot decelerates
    assert (np.abs(values[1:]) <= np.abs(values[:-1]) + 1e-12).all()   # only toward zero
    # SPEC 9: below 0.05 m/s within 0.8 s of the last bridge message
    below = next(t for t, o in sent if np.hypot(o[0], o[1]) < 0.05)
    assert below - 0.979 < 0.8
    # then exactly zero, held
    assert (sent[-1][1] == 0.0).all() and w.mode == WatchdogMode.ZERO
    zero_from = next(i for i, (_, o) in enumerate(sent) if not o.any())
    assert all(not o.any() for _, o in sent[zero_from:])


def test_mode_is_ramp_down_then_zero():
    w = watchdog()
    ticks(w, 0.0, 0.5, bridge=(0.3, 0.0, 0.0))
    ticks(w, 0.5, 0.72)
    assert w.mode == WatchdogMode.RAMP_DOWN
    ticks(w, 0.72, 1.2)
    assert w.mode == WatchdogMode.ZERO


def test_quiet_again_at_once_when_the_bridge_returns():
    w = watchdog()
    ticks(w, 0.0, 0.5, bridge=(0.4, 0.0, 0.0))
    ticks(w, 0.5, 0.8)
    assert w.mode == WatchdogMode.RAMP_DOWN
    w.bridge_command(0.805, (0.2, 0.0, 0.0))
    assert w.update(0.81) is None and w.mode == WatchdogMode.QUIET
    # a second silence ramps from the bridge's new last command, not from the old ramp
    out = [o for _, o in ticks(w, 0.83, 1.2) if o is not None]
    assert out[0][0] == pytest.approx(0.2 - DT)


def test_zero_before_any_bridge_message_after_the_start_grace():
    w = watchdog(start=10.0, bridge_timeout=0.2)
    assert w.update(10.0) is None and w.mode == WatchdogMode.STARTING
    assert w.update(10.18) is None
    out = w.update(10.22)
    assert out is not None and not out.any() and w.mode == WatchdogMode.ZERO
    assert all(not o.any() for _, o in ticks(w, 10.24, 12.0))


def test_timing_comes_from_the_arguments():
    # the same ramp at 10 Hz with slow ticks: steps are a_max x the elapsed time, not per tick
    w = watchdog(rate=10.0, bridge_timeout=1.0)
    w.bridge_command(0.0, (0.5, 0.0, 0.0))
    assert w.update(0.9) is None
    assert w.update(1.0) is None                        # exactly bridge_timeout old: alive
    assert w.update(1.1)[0] == pytest.approx(0.5 - 0.1)
    assert w.update(1.4)[0] == pytest.approx(0.4 - 0.3)
    assert w.update(1.6)[0] == 0.0
    assert w.bridge_age(1.6) == pytest.approx(1.6)


def test_clock_jump_back_counts_the_bridge_as_silent_and_never_steps():
    w = watchdog()
    ticks(w, 100.0, 101.0, bridge=(0.4, 0.0, 0.0))
    first = w.update(90.0)          # the clock jumped back 11 s: the bridge's last message is
    assert first is not None        # of unknown age -> silent; no time elapsed -> no step yet
    assert first[0] == pytest.approx(0.4)
    assert w.update(90.02)[0] == pytest.approx(0.4 - DT)
    w.bridge_command(90.03, (0.4, 0.0, 0.0))         # the bridge on the new clock: alive
    assert w.update(90.04) is None


def test_garbage_commands_are_clamped_into_the_limits_before_the_ramp():
    w = watchdog()
    w.bridge_command(0.0, (50.0, 0.0, 0.0))
    w.update(0.0)
    out = w.update(0.22)
    assert out[0] == pytest.approx(0.5 - 1.0 * 0.22)


def test_limits_must_be_positive():
    with pytest.raises(ValueError):
        CommandWatchdog(WatchdogConfig(), VMAX, [1.0, 0.0, 2.0], 0.0)


def test_config_is_strict_and_the_shipped_yaml_is_the_defaults():
    with pytest.raises(ValidationError):
        WatchdogConfig.model_validate({"bridge_timeout": 0.2, "bogus": 1})
    with pytest.raises(ValidationError):
        WatchdogConfig.model_validate({"bridge_timeout": 0.0})
    with pytest.raises(ValidationError):
        WatchdogConfig.model_validate({"rate": 1.0})
    assert WatchdogConfig.model_validate(yaml.safe_load(CONFIG.read_text())) == WatchdogConfig()
    cfg = WatchdogConfig()
    assert (cfg.rate, cfg.bridge_timeout) == (20.0, 0.2)
    for name, field in WatchdogConfig.model_fields.items():
        assert field.description, name


def test_default_worst_case_meets_the_safety_contract():
    # from the shipped calibration's fastest forward speed down to 0.05 m/s (SPEC 9: 0.8 s)
    cal = load_robot_calibration(DEFAULT_CALIBRATION_DIR + "/go1_a.yaml")
    vmax, amax = limits_array(cal.velocity_limits), accel_array(cal.acceleration_limits)
    w = CommandWatchdog(WatchdogConfig(), vmax, amax, 0.0)
    w.bridge_command(0.0, tuple(vmax))
    t = 0.0
    while True:
        out = w.update(t)
        if out is not None and np.hypot(out[0], out[1]) < 0.05:
            break
        t += DT
    assert t < 0.8


def test_a_closed_bridge_connection_starts_the_ramp_at_once():
    from cqtd.command.watchdog import CommandWatchdog, WatchdogConfig, WatchdogMode

    wd = CommandWatchdog(WatchdogConfig(bridge_timeout=0.2), [0.5, 0.25, 0.5], [1.0, 1.0, 1.0],
                         0.0)
    wd.bridge_connection(True)
    wd.bridge_command(1.0, (0.4, 0.0, 0.0))
    assert wd.update(1.0) is None and wd.mode is WatchdogMode.QUIET
    wd.bridge_connection(False)                  # its process died: no 0.2 s wait
    out = wd.update(1.02)
    assert wd.mode is WatchdogMode.RAMP_DOWN and abs(out[0] - 0.38) < 1e-9
    wd.bridge_connection(True)                   # respawned: quiet again with its first command
    wd.bridge_command(1.5, (0.0, 0.0, 0.0))
    assert wd.update(1.5) is None and wd.mode is WatchdogMode.QUIET
    # a watchdog that never saw the bridge connected waits for silence, as before
    wd2 = CommandWatchdog(WatchdogConfig(bridge_timeout=0.2), [0.5, 0.25, 0.5], [1.0] * 3, 0.0)
    wd2.bridge_command(1.0, (0.4, 0.0, 0.0))
    wd2.bridge_connection(False)
    assert wd2.update(1.02) is None
