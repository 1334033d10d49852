"""The command path's last stage before CHAMP: ramp, clamp, watchdog; and CHAMP's health.

CHAMP never stops on silence (SPEC 7), so everything that keeps a Go1 from walking away on a stale
command lives here. ``CommandBridge.update`` runs at the bridge's rate (50 Hz by default):

* the latest command (body frame v_x m/s, v_y m/s, omega rad/s) is scaled into the velocity
  limits as one vector (``cqtd.team.timing.scale_into_limits``: an over-fast command slows
  down, it does not turn);
* the output ramps toward it per axis by at most a_max * dt (the robot calibration's
  acceleration limits), so steps in the command never jolt the payload;
* watchdog: a command older than ``command_timeout`` is replaced by zero (ramped down), and once
  it is older than ``2 * command_timeout`` (or none ever arrived) the output is exactly zero.

``ChampHealth`` keeps the receive times of CHAMP's ``odom/raw`` and ``imu/data``: CHAMP is ok while
both arrived within ``champ_timeout``. ``StampGate`` judges each sensor stamp against its receive
time (SPEC 9: any clock may jump): a stamp more than ``stamp_tolerance`` from the receive time is a
stamp jump, dropped and named but not remembered, so the next good message passes; an out-of-order
(or repeated) stamp is dropped; if the receiving clock itself jumps back, the order check restarts.

Times are arguments (s, one clock: the node's ROS time, sim time under use_sim_time). Ages of a
command or a message from before a clock jump back by more than the timeout are unknown: such a
command counts as stale and such a sensor as silent, never as fresh until the clock catches up.
"""

import enum
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from pydantic import Field, model_validator

from cqtd.calibration import AccelerationLimits, VelocityLimits
from cqtd.config import StrictModel
from cqtd.team.timing import scale_into_limits


class BridgeConfig(StrictModel):
    """champ_bridge_node settings (go1_champ_bridge/config/bridge.yaml)."""


    rate: float = Field(50.0, ge=5.0, le=500.0, description="Hz, cmd_vel publish rate to CHAMP")
    champ_ok_rate: float = Field(20.0, ge=1.0, le=200.0, description="Hz, champ_ok publish rate")
    command_timeout: float = Field(0.25, gt=0.0, le=5.0,
                                   description="s, commands older than this ramp to zero; "
                                               "older than twice this: hard zero")
    champ_timeout: float = Field(0.5, gt=0.0, le=10.0,
                                 description="s, odom/raw (and imu/data) silent longer: not ok")
    require_imu: bool = Field(True, description="champ_ok also needs imu/data within champ_timeout")
    stamp_tolerance: float = Field(0.25, gt=0.0, le=5.0,
                                   description="s, a sensor stamp farther than this from its "
                                               "receive time is a stamp jump (dropped); less "
                                               "than champ_timeout")
    calibration_dir: str = Field("", description="calibration folder (velocity and acceleration "
                                                 "limits); '' = the shipped one")
    robot: str = Field("", description="calibration file name (<robot>.yaml); '' = the last "
                                       "component of the node's namespace")

    @model_validator(mode="after")
    def _jump_shorter_than_silence(self) -> "BridgeConfig":
        # A stamp accepted up to stamp_tolerance ahead drops the real messages behind it for as
        # long: that alone must never make CHAMP look silent.
        if self.stamp_tolerance >= self.champ_timeout:
            raise ValueError("stamp_tolerance %.3f s must be less than champ_timeout %.3f s"
                             % (self.stamp_tolerance, self.champ_timeout))
        return self


class CommandMode(enum.Enum):
    """What the bridge's output follows."""

    ACTIVE = "active"        # a fresh command: ramping toward it
    RAMP_DOWN = "ramp_down"  # stale (> command_timeout): ramping toward zero
    ZERO = "zero"            # none, or older than 2 * command_timeout: exactly zero


def limits_array(velocity: VelocityLimits) -> np.ndarray:
    """(v_x_max m/s, v_y_max m/s, omega_max rad/s) [3]."""
    return np.array([velocity.v_x_max, velocity.v_y_max, velocity.omega_max])


def accel_array(accel: AccelerationLimits) -> np.ndarray:
    """(a_x_max m/s^2, a_y_max m/s^2, alpha_max rad/s^2) [3]."""
    return np.array([accel.a_x_max, accel.a_y_max, accel.alpha_max])


class CommandBridge:
    """Rate-limited, clamped, watchdog-guarded body twist for CHAMP.

    Args:
        config: timeouts.
        velocity_limits: [3] (v_x_max m/s, v_y_max m/s, omega_max rad/s), > 0.
        acceleration_limits: [3] (a_x m/s^2, a_y m/s^2, alpha rad/s^2), > 0.
    """

    def __init__(self, config: BridgeConfig, velocity_limits: Sequence[float],
                 acceleration_limits: Sequence[float]):
        self.cfg = config
        self.vmax = np.asarray(velocity_limits, dtype=np.float64).reshape(3)
        self.amax = np.asarray(acceleration_limits, dtype=np.float64).reshape(3)
        if not ((self.vmax > 0).all() and (self.amax > 0).all()):
            raise ValueError("velocity and acceleration limits must be positive, got %s and %s"
                             % (self.vmax, self.amax))
        self.output = np.zeros(3)
        self.mode = CommandMode.ZERO
        self._last_now: Optional[float] = None
        self._lost_at: Optional[float] = None
        self._connected = False

    def source_connection(self, now: float, connected: bool) -> None:
        """Whether the command's publisher (the mux) is connected at ``now`` (s). One that was and
        no longer is died: its last command counts as stale at once (the ramp to zero starts now,
        not ``command_timeout`` later) until a command arrives after ``now``."""
        if self._connected and not connected:
            self._lost_at = float(now)
        self._connected = bool(connected)

    def update(self, now: float, command: Optional[Sequence[float]],
               stamp: Optional[float]) -> np.ndarray:
        """The twist [3] (v_x, v_y, omega) to send at ``now`` (s).

        Args:
            command: the latest command (v_x, v_y, omega), or None if none arrived yet. Must be
                finite (the node rejects NaN/inf before it gets here).
            stamp: when ``command`` arrived (s, same clock as ``now``).
        """
        dt = 0.0 if self._last_now is None else max(0.0, now - self._last_now)
        self._last_now = now
        age = None if (command is None or stamp is None) else now - stamp
        lost = self._lost_at is not None and stamp is not None and stamp <= self._lost_at
        if age is None or age > 2.0 * self.cfg.command_timeout:
            self.mode = CommandMode.ZERO
            self.output = np.zeros(3)
            return self.output.copy()
        if lost or age > self.cfg.command_timeout or age < -self.cfg.command_timeout:
            # stale, from a publisher that died, or of unknown age (the clock jumped back since
            # it arrived): ramp down
            self.mode = CommandMode.RAMP_DOWN
            target = np.zeros(3)
        else:
            self.mode = CommandMode.ACTIVE
            target = scale_into_limits(np.asarray(command, dtype=np.float64).reshape(3),
                                       self.vmax)
        step = np.clip(target - self.output, -self.amax * dt, self.amax * dt)
        self.output = np.clip(self.output + step, -self.vmax, self.vmax)
        return self.output.copy()

    def reset(self) -> None:
        """Forget the ramp state (output zero)."""
        self.output = np.zeros(3)
        self.mode = CommandMode.ZERO
        self._last_now = None


class ChampHealth:
    """Whether CHAMP is alive: its odometry (and IMU) arrived within ``timeout`` s, and the
    connection its odometry came over has not closed since (``connection``: a CHAMP process
    that dies closes it at once, so its death is seen without waiting for the timeout)."""

    def __init__(self, timeout: float, require_imu: bool = True):
        self.timeout = float(timeout)
        self.require_imu = bool(require_imu)
        self.last_odom: Optional[float] = None
        self.last_imu: Optional[float] = None
        self.gone = False
        self._connected = False

    def connection(self, connected: bool) -> None:
        """Whether odom/raw's publisher is connected now; one that was and no longer is: gone
        (until its next message)."""
        if self._connected and not connected and self.last_odom is not None:
            self.gone = True
        self._connected = bool(connected)

    def odom_received(self, now: float) -> None:
        self.last_odom = float(now)
        self.gone = False

    def imu_received(self, now: float) -> None:
        self.last_imu = float(now)

    def _fresh(self, last: Optional[float], now: float) -> bool:
        # |age|: a message from before a clock jump back is of unknown age, not fresh
        return last is not None and abs(now - last) <= self.timeout

    def ok(self, now: float) -> bool:
        """True while odom/raw (and imu/data if required) are no older than the timeout and
        odom/raw's publisher has not disconnected since."""
        return not self.gone and self._fresh(self.last_odom, now) and (not self.require_imu
                                                     or self._fresh(self.last_imu, now))

    def age(self, last: Optional[float], now: float) -> float:
        """Seconds since ``last`` (inf if never)."""
        return float("inf") if last is None else now - last


class StampVerdict(enum.Enum):
    """What ``StampGate.check`` made of one stamp."""

    ACCEPTED = "accepted"
    STAMP_JUMP = "stamp jump"        # farther than the tolerance from the receive time
    OUT_OF_ORDER = "out of order"    # not newer than the newest accepted stamp


@dataclass(frozen=True)
class StampCheck:
    """One stamp's verdict; ``offset`` = stamp - receive time (s); ``reason``: why it was dropped
    ('' if not); ``reset_lead``: if the order check restarted first (the receiving clock jumped
    back), how far (s) the newest accepted stamp lay ahead of the receive time, else None."""

    verdict: StampVerdict
    offset: float
    reason: str
    reset_lead: Optional[float] = None

    @property
    def accepted(self) -> bool:
        return self.verdict is StampVerdict.ACCEPTED

    @property
    def reset(self) -> bool:
        return self.reset_lead is not None


class StampGate:
    """Judges one sensor stream's stamps against their receive times.

    A stamp more than ``tolerance`` s from the receive time (ahead or behind) is a stamp jump:
    dropped, named, and not remembered as the newest stamp, so the next good message is accepted
    (one jumped message costs one message, not the jump's length of them). Otherwise a stamp not
    newer than the newest accepted one is dropped as out of order. When the newest accepted stamp
    lies more than ``tolerance`` ahead of the receive time, the receiving clock jumped back: the
    order check restarts instead of dropping every message until the clock catches up.

    Args:
        name: the stream, for the reasons (e.g. "odom/raw").
        tolerance: s, > 0.
    """

    def __init__(self, name: str, tolerance: float) -> None:
        if not tolerance > 0.0:
            raise ValueError("stamp tolerance must be positive, got %r" % tolerance)
        self.name = name
        self.tolerance = float(tolerance)
        self.newest: Optional[float] = None
        self.last_jump_at: Optional[float] = None    # receive time of the last stamp jump
        self.last_jump_reason = ""

    def check(self, stamp: float, now: float) -> StampCheck:
        """Accept or drop a message stamped ``stamp`` received at ``now`` (s, both)."""
        offset = float(stamp) - float(now)
        lead = None
        if self.newest is not None and self.newest - now > self.tolerance:
            lead = self.newest - now
            self.newest = None
        if abs(offset) > self.tolerance:
            reason = ("%s stamp %.2f s %s the receive time: dropped (clock jump?)"
                      % (self.name, abs(offset), "ahead of" if offset > 0 else "behind"))
            self.last_jump_at = float(now)
            self.last_jump_reason = reason
            return StampCheck(StampVerdict.STAMP_JUMP, offset, reason, lead)
        if self.newest is not None and stamp <= self.newest:
            reason = ("%s stamp %.3f s behind the newest accepted one: dropped (out of order)"
                      % (self.name, self.newest - stamp))
            return StampCheck(StampVerdict.OUT_OF_ORDER, offset, reason, lead)
        self.newest = float(stamp)
        return StampCheck(StampVerdict.ACCEPTED, offset, "", lead)

    def recent_jump(self, now: float, window: float) -> str:
        """The last stamp jump's reason if received within ``window`` s of ``now``, else ''."""
        if self.last_jump_at is None or abs(now - self.last_jump_at) > window:
            return ""
        return self.last_jump_reason
