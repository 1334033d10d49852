"""The command mux (cqtd.command.mux): priorities, deadman, safety, SLOW scaling, stale and NaN input."""


import pytest
import yaml
from pydantic import ValidationError

from cqtd.command.mux import CommandMux, MuxConfig, MuxInput
from cqtd.safety.monitor import SafetyLevel

from repo_paths import ROOT

AUTO = (0.3, 0.0, 0.1)
TELEOP = (-0.2, 0.1, 0.0)


@pytest.fixture
def mux():
    m = CommandMux(MuxConfig())
    m.safety(0.0, SafetyLevel.OK)
    return m


def test_nothing_offered_is_idle_zero(mux):
    assert mux.update(0.0) == ((0.0, 0.0, 0.0), "idle")


def test_auto_passes_when_safe(mux):
    mux.offer("auto", 0.0, AUTO)
    assert mux.update(0.1) == (AUTO, "auto")


def test_teleop_without_deadman_is_ignored(mux):
    mux.offer("auto", 0.0, AUTO)
    mux.offer("teleop", 0.0, TELEOP)
    assert mux.update(0.1) == (AUTO, "auto")
    mux.enable_heartbeat(0.0, False)
    assert mux.update(0.1) == (AUTO, "auto")


def test_teleop_with_deadman_overrides_auto_and_hands_back(mux):
    mux.offer("auto", 0.0, AUTO)
    mux.offer("teleop", 0.0, TELEOP)
    mux.enable_heartbeat(0.0, True)
    assert mux.update(0.1) == (TELEOP, "teleop")
    # deadman released explicitly: back to auto at once
    mux.safety(0.15, SafetyLevel.OK)
    mux.offer("auto", 0.15, AUTO)
    mux.enable_heartbeat(0.15, False)
    assert mux.update(0.2) == (AUTO, "auto")
    # deadman held again, then its heartbeat times out: back to auto
    mux.enable_heartbeat(0.2, True)
    mux.offer("teleop", 0.2, TELEOP)
    assert mux.update(0.25)[1] == "teleop"
    mux.safety(0.5, SafetyLevel.OK)
    mux.offer("auto", 0.5, AUTO)
    assert mux.update(0.55) == (AUTO, "auto")


def test_deadman_held_with_stale_teleop_command_gives_zero_not_auto(mux):
    mux.offer("teleop", 0.0, TELEOP)
    mux.enable_heartbeat(0.4, True)
    mux.offer("auto", 0.4, AUTO)
    mux.safety(0.4, SafetyLevel.OK)
    assert mux.update(0.45) == ((0.0, 0.0, 0.0), "teleop")


def test_stale_winning_input_gives_zero(mux):
    mux.offer("auto", 0.0, AUTO)
    mux.safety(0.3, SafetyLevel.OK)
    assert mux.update(0.29) == (AUTO, "auto")
    assert mux.update(0.31) == ((0.0, 0.0, 0.0), "idle")


def test_stop_and_stale_safety_zero_everything(mux):
    mux.offer("auto", 0.0, AUTO)
    mux.offer("teleop", 0.0, TELEOP)
    mux.enable_heartbeat(0.0, True)
    mux.safety(0.0, SafetyLevel.STOP)
    assert mux.update(0.05) == ((0.0, 0.0, 0.0), "stop")
    mux.safety(0.1, SafetyLevel.OK)
    assert mux.update(0.15)[1] == "teleop"
    assert mux.update(0.41) == ((0.0, 0.0, 0.0), "stop")   # safety older than 0.3 s
    never = CommandMux(MuxConfig())
    never.offer("auto", 0.0, AUTO)
    assert never.update(0.0) == ((0.0, 0.0, 0.0), "stop")  # no verdict yet
    mux.safety(0.5, 7)                                       # unknown level: STOP
    assert mux.update(0.5)[1] == "stop"


def test_slow_scales_the_output(mux):
    mux.safety(0.0, SafetyLevel.SLOW)
    mux.offer("auto", 0.0, AUTO)
    v, src = mux.update(0.1)
    assert src == "auto"
    assert v == pytest.approx(tuple(0.5 * a for a in AUTO))


def test_nan_input_is_rejected_and_last_good_kept_until_stale(mux):
    mux.offer("auto", 0.0, AUTO)
    assert not mux.offer("auto", 0.1, (float("nan"), 0.0, 0.0))
    assert not mux.offer("auto", 0.1, (0.0, float("inf"), 0.0))
    assert mux.rejected == 2
    assert mux.update(0.2) == (AUTO, "auto")
    assert mux.update(0.31)[0] == (0.0, 0.0, 0.0)
    with pytest.raises(KeyError):
        mux.offer("joystick", 0.0, AUTO)


def test_config_validation():
    with pytest.raises(ValidationError):
        MuxConfig(inputs={"a": MuxInput(priority=1), "b": MuxInput(priority=1)})
    with pytest.raises(ValidationError):
        MuxConfig(inputs={"stop": MuxInput(priority=1)})
    with pytest.raises(ValidationError):
        MuxConfig(slow_scale=1.5)
    cfg = MuxConfig.model_validate({"inputs": {"auto": {"priority": 1, "timeout": 1}}})
    assert cfg.inputs["auto"].timeout == 1.0


def test_shipped_yaml_parses_to_the_documented_defaults():
    path = (ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config"
            / "mux.yaml")
    assert MuxConfig.model_validate(yaml.safe_load(path.read_text())) == MuxConfig()
