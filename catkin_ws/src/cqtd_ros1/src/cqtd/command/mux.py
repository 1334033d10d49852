"""The per-robot command multiplexer: which velocity command reaches the robot.

Order of precedence: **stop** (a STOP, or a stale team safety verdict) > the inputs by
priority (default teleop > auto). An input counts while its last command is younger than its
timeout; an input with ``deadman`` counts only while the deadman heartbeat is alive (enabled
and younger than ``deadman_timeout``), and while it is alive it *owns* the robot: a stale
teleop command then gives zero, never the auto command underneath. A SLOW verdict scales the
chosen command by ``slow_scale``. Nothing valid gives zero ("idle"). Commands are body-frame
(v_x m/s, v_y m/s, omega rad/s); NaN or infinite commands are rejected. Time is an argument.
"""

import math
from typing import Dict, Optional, Sequence, Tuple

from pydantic import Field, model_validator

from cqtd.config import StrictModel
from cqtd.safety.monitor import SafetyLevel

Twist3 = Tuple[float, float, float]
ZERO: Twist3 = (0.0, 0.0, 0.0)
#: Source names mux/active reports besides the inputs' own names.
STOP, IDLE = "stop", "idle"


class MuxInput(StrictModel):
    """One command input (subscribed as ``cmd_vel/<name>``)."""

    priority: int = Field(ge=0, le=1000, description="higher wins")
    timeout: float = Field(0.3, gt=0.0, le=10.0, description="s, a command older than this is stale")
    deadman: bool = Field(False, description="counts only while teleop/enable is alive")


def _default_inputs() -> Dict[str, MuxInput]:
    return {"teleop": MuxInput(priority=20, timeout=0.3, deadman=True),
            "auto": MuxInput(priority=10, timeout=0.3, deadman=False)}


class MuxConfig(StrictModel):
    """cmd_mux_node's private params (config/mux.yaml)."""

    inputs: Dict[str, MuxInput] = Field(default_factory=_default_inputs,
                                        description="input name -> priority, timeout, deadman")
    deadman_timeout: float = Field(0.3, gt=0.0, le=10.0, description="s, heartbeat lifetime")
    safety_timeout: float = Field(0.3, gt=0.0, le=10.0,
                                  description="s, an older /team/safety counts as STOP")
    slow_scale: float = Field(0.5, gt=0.0, le=1.0, description="factor applied under SLOW")
    rate: float = Field(30.0, ge=20.0, le=200.0, description="Hz, cmd_vel/mux publish rate")

    @model_validator(mode="after")
    def _check_inputs(self) -> "MuxConfig":
        if not self.inputs:
            raise ValueError("inputs: at least one input is needed")
        for name in self.inputs:
            if name in (STOP, IDLE) or not name.isidentifier():
                raise ValueError("inputs: %r is not a valid input name" % name)
        prios = [i.priority for i in self.inputs.values()]
        if len(set(prios)) != len(prios):
            raise ValueError("inputs: priorities must differ, got %s"
                             % {k: v.priority for k, v in self.inputs.items()})
        return self


class CommandMux:
    """Chooses the command to send (call ``offer``/``enable_heartbeat``/``safety``, then ``update``)."""

    def __init__(self, config: MuxConfig) -> None:
        self.config = config
        self._order = sorted(config.inputs, key=lambda n: -config.inputs[n].priority)
        self._cmd: Dict[str, Tuple[float, Twist3]] = {}
        self._heartbeat: Optional[Tuple[float, bool]] = None
        self._safety: Optional[Tuple[float, int]] = None
        self.rejected = 0

    def offer(self, source: str, now: float, twist: Sequence[float]) -> bool:
        """A command (v_x, v_y, omega) from input ``source`` at ``now`` (s); False if rejected."""
        if source not in self.config.inputs:
            raise KeyError("unknown mux input %r (inputs: %s)" % (source, sorted(self._order)))
        t = tuple(float(v) for v in twist)
        if len(t) != 3 or not all(math.isfinite(v) for v in t):
            self.rejected += 1
            return False
        self._cmd[source] = (now, t)  # type: ignore[assignment]
        return True

    def enable_heartbeat(self, now: float, enabled: bool) -> None:
        """The deadman heartbeat (teleop/enable) at ``now``; False releases it at once."""
        self._heartbeat = (now, bool(enabled))

    def safety(self, now: float, level: int) -> None:
        """The team's safety verdict (SafetyLevel value) received at ``now``."""
        self._safety = (now, int(level))

    def deadman_alive(self, now: float) -> bool:
        hb = self._heartbeat
        return hb is not None and hb[1] and now - hb[0] <= self.config.deadman_timeout

    def safety_age(self, now: float) -> float:
        """s since the last safety verdict arrived (inf if none)."""
        return float("inf") if self._safety is None else now - self._safety[0]

    def safety_level(self, now: float) -> SafetyLevel:
        """The verdict in force at ``now``: STOP when none, stale or unknown."""
        s = self._safety
        if s is None or now - s[0] > self.config.safety_timeout or s[1] not in (0, 1, 2):
            return SafetyLevel.STOP
        return SafetyLevel(s[1])

    def update(self, now: float) -> Tuple[Twist3, str]:
        """(command, source) at ``now``: source is an input name, "stop" or "idle"."""
        level = self.safety_level(now)
        if level == SafetyLevel.STOP:
            return ZERO, STOP
        for name in self._order:
            spec = self.config.inputs[name]
            if spec.deadman and not self.deadman_alive(now):
                continue
            cmd = self._cmd.get(name)
            fresh = cmd is not None and 0.0 <= now - cmd[0] <= spec.timeout
            if not fresh:
                if spec.deadman:   # the operator holds the deadman: teleop owns the robot
                    return ZERO, name
                continue
            v = cmd[1]  # type: ignore[index]
            if level == SafetyLevel.SLOW:
                s = self.config.slow_scale
                v = (v[0] * s, v[1] * s, v[2] * s)
            return v, name
        return ZERO, IDLE
