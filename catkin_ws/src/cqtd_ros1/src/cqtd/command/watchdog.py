"""The last hop before CHAMP: what holds a Go1 still when the bridge itself dies.

CHAMP's quadruped_controller stores the velocity of each cmd_vel message and walks on it until the
next one: it never stops on silence (SPEC 7). The bridge (``cqtd.command.bridge``) sends zero when
its own input goes stale, but a dead bridge sends nothing, and CHAMP walks on its last command
(SPEC 9: any process may die, SIGKILL included). ``CommandWatchdog`` is the core of
cmd_watchdog_node, a separate process beside CHAMP that listens to the same ``cmd_vel``:

* while the bridge's cmd_vel keeps arriving (the last one no older than ``bridge_timeout``) it
  sends nothing: it never fights a live bridge;
* the bridge's death is seen at once when the node reports that the bridge's heartbeat
  connection closed (``bridge_connection``: the OS closes a killed process's sockets); silence
  for ``bridge_timeout`` covers a bridge that hangs;
* when the bridge falls silent, it ramps the bridge's last command (clamped into the velocity
  limits) down to zero per axis by at most a_max * dt (the robot calibration's acceleration
  limits, as the bridge ramps), then holds exactly zero, until the bridge is heard again;
* before any bridge message it holds zero (CHAMP may still hold a command from before), after a
  first ``bridge_timeout`` from its start in which its subscription connects: a watchdog
  restarted beside a live bridge does not interleave zeros with the bridge's commands.

Worst case from the bridge's death to CHAMP's input below v: (v_max - v) / a_max + 2 / rate
(0.45 + 0.1 s for 0.5 m/s at 1 m/s^2 down to 0.05 m/s at 20 Hz; SPEC 9 asks 0.8 s) when the death closes
its connection, bridge_timeout more for a hung bridge. Starting at once also matters for the
payload: the other robot is stopped by the team's STOP within ~0.1 s of the death, and both
ramp at the same limits, so the gap between the two ramps' starts is what stretches the payload.
Times are arguments (s, one clock: the node's ROS time); a clock jump back by more than
``bridge_timeout`` makes the bridge's last message of unknown age: it counts as silent.
"""

import enum
from typing import Optional, Sequence

import numpy as np
from pydantic import Field

from cqtd.config import StrictModel
from cqtd.team.timing import scale_into_limits


class WatchdogConfig(StrictModel):
    """cmd_watchdog_node settings (go1_champ_bridge/config/watchdog.yaml)."""

    rate: float = Field(20.0, ge=5.0, le=500.0,
                        description="Hz, cmd_vel publish rate while the bridge is silent (the "
                                    "ramp's step); also the rate silence is checked at")
    bridge_timeout: float = Field(0.2, gt=0.0, le=2.0,
                                  description="s, the bridge counts as silent when its last "
                                              "cmd_vel is older than this (several of its "
                                              "periods: 10 at 50 Hz)")
    calibration_dir: str = Field("", description="calibration folder (velocity and acceleration "
                                                 "limits); '' = the shipped one")
    robot: str = Field("", description="calibration file name (<robot>.yaml); '' = the last "
                                       "component of the node's namespace")
    bridge_node: str = Field("champ_bridge", min_length=1,
                             description="the bridge's node name in this namespace: its "
                                         "<bridge_node>/heartbeat connection tells its death")


class WatchdogMode(enum.Enum):
    """What the watchdog sends."""

    STARTING = "starting"    # no bridge message yet, within bridge_timeout of the start: nothing
    QUIET = "quiet"          # the bridge is alive: nothing
    RAMP_DOWN = "ramp_down"  # the bridge is silent: its last command ramping to zero
    ZERO = "zero"            # the bridge is silent (or never heard): exactly zero


class CommandWatchdog:
    """Decides, tick by tick, whether and what to send CHAMP in the bridge's place.

    Args:
        config: rate and bridge_timeout.
        velocity_limits: [3] (v_x_max m/s, v_y_max m/s, omega_max rad/s), > 0: the bridge's last
            command is scaled into them before the ramp (garbage never ramps from far away).
        acceleration_limits: [3] (a_x m/s^2, a_y m/s^2, alpha rad/s^2), > 0: the ramp's slope.
        start: when the node started (s).
    """

    def __init__(self, config: WatchdogConfig, velocity_limits: Sequence[float],
                 acceleration_limits: Sequence[float], start: float):
        self.cfg = config
        self.vmax = np.asarray(velocity_limits, dtype=np.float64).reshape(3)
        self.amax = np.asarray(acceleration_limits, dtype=np.float64).reshape(3)
        if not ((self.vmax > 0).all() and (self.amax > 0).all()):
            raise ValueError("velocity and acceleration limits must be positive, got %s and %s"
                             % (self.vmax, self.amax))
        self.start = float(start)
        self.mode = WatchdogMode.STARTING
        self.output = np.zeros(3)                 # what CHAMP holds as far as we know
        self.last_heard: Optional[float] = None   # receive time of the bridge's last cmd_vel
        self.last_command = np.zeros(3)
        self.gone = False            # the bridge's connection closed since its last message
        self._connected = False
        self._last_now: Optional[float] = None

    def bridge_command(self, now: float, command: Sequence[float]) -> None:
        """The bridge's cmd_vel (v_x m/s, v_y m/s, omega rad/s; finite) arrived at ``now`` (s)."""
        self.last_heard = float(now)
        self.gone = False
        self.last_command = scale_into_limits(np.asarray(command, dtype=np.float64).reshape(3),
                                              self.vmax)

    def bridge_connection(self, connected: bool) -> None:
        """Whether the bridge's heartbeat connection is up now: a bridge that was connected and
        no longer is has died (it counts as silent until its next cmd_vel)."""
        if self._connected and not connected and self.last_heard is not None:
            self.gone = True
        self._connected = bool(connected)

    def bridge_age(self, now: float) -> Optional[float]:
        """Seconds since the bridge's last cmd_vel (None if never heard)."""
        return None if self.last_heard is None else now - self.last_heard

    def bridge_alive(self, now: float) -> bool:
        """The bridge's last cmd_vel is no older than ``bridge_timeout`` (and not from a clock
        that has since jumped back by more than that)."""
        age = self.bridge_age(now)
        return not self.gone and age is not None and abs(age) <= self.cfg.bridge_timeout

    def update(self, now: float) -> Optional[np.ndarray]:
        """The twist [3] (v_x, v_y, omega) to send CHAMP at ``now`` (s), or None: send nothing."""
        dt = 0.0 if self._last_now is None else max(0.0, now - self._last_now)
        self._last_now = now
        if self.bridge_alive(now):
            self.mode = WatchdogMode.QUIET
            self.output = self.last_command.copy()   # CHAMP walks on it: a silence ramps from it
            return None
        if self.last_heard is None and 0.0 <= now - self.start <= self.cfg.bridge_timeout:
            self.mode = WatchdogMode.STARTING
            return None
        step = np.clip(-self.output, -self.amax * dt, self.amax * dt)
        self.output = self.output + step
        self.mode = WatchdogMode.ZERO if not self.output.any() else WatchdogMode.RAMP_DOWN
        return self.output.copy()
