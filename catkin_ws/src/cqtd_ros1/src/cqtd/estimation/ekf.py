"""A planar EKF fusing leg odometry, IMU and absolute poses per axis, robust to late measurements.

State (``State``, shape [7]): map-frame pose x (m), y (m), yaw (rad, wrapped to [-pi, pi)), the
base-frame twist v_x (m/s, forward), v_y (m/s, left), omega (rad/s) and the forward acceleration
a_x (m/s^2). Covariance P: [7, 7] in the same order and units.

Process model (constant body twist, first order over dt seconds)::

    x'   = x + (v_x cos yaw - v_y sin yaw) dt        v_x' = v_x + a_x dt
    y'   = y + (v_x sin yaw + v_y cos yaw) dt        v_y' = v_y,  omega' = omega
    yaw' = yaw + omega dt                            a_x' = a_x
    P'   = F P F^T + diag(q) dt                      (q: ``ProcessNoise``, variance per second)

With the default ``process_noise.ax = 0`` and initial a_x variance 0, a_x stays exactly 0 and
the model is the constant-twist one.

Measurements are direct observations of state components (angle residuals wrapped): each
sensor offers the axes it measures and fuses those listed in its config's ``fuse``
(``cqtd.estimation.config.SENSOR_AXES``):

- ``update_odom``: (v_x, v_y, omega) in the base frame, covariance [3, 3]; its raw pose starts
  the filter when ``initial_pose.source`` is ``odometry`` (``param``: at the configured pose);
  with ``odom.differential`` the twist is the change of the raw pose since the previous message
  instead (relative fusion: the odometry's drifting absolute pose itself is never fused);
- ``update_imu``: omega (rad/s), optionally the base's heading (rad) and a_x (m/s^2);
- ``update_pose``: (x, y, yaw) in map, covariance [3, 3]; it initialises a filter that has not
  started, and (``pose.anchor``) the first one after a start without an absolute pose moves the
  pose onto it ungated (one jump of map -> odom); with ``pose.reanchor_after`` > 0, a run of
  gated poses that agree with each other for that long (a source that jumped, e.g. a
  re-localised localiser) re-anchors the pose the same way.

Readings in another frame are brought into base by ``cqtd.estimation.frames`` first.

Gyro bias (``imu.bias_at_rest``): while the leg odometry says the robot stands (|v| below
``rest_speed``, |omega| below ``rest_yaw_rate``), the IMU's yaw rates are samples of the gyro's
bias (the true rate is 0). A sample (within ``rest_yaw_rate`` of the bias) waits until an
odometry message at rest stamped at or after it confirms it; a moving one drops the waiting
samples (the first samples of a turn, before the odometry tells it, never count). The bias b is
the running mean of the confirmed samples (b += (w - b) max(1/n, dt/tau), tau =
``bias_time_constant``, |b| <= ``max_bias``); once ``MIN_BIAS_SAMPLES`` are in, every fused yaw
rate is w - b. A standing start then removes a constant bias; with no absolute pose it is what
keeps the heading within a degree or two over minutes.

A measurement covariance gets the sensor's per-axis ``variance_override`` (replacing the
message's variance and its correlations) and then ``variance_floor`` (raised where the diagonal
is smaller). Gating (``gating``): ``axis`` compares each fused axis' squared Mahalanobis distance
y_i^2 / S_ii with the chi-square(1) quantile of ``gate_probability`` and fuses the axes that
pass (a slipping wheel's yaw rate is rejected, its forward speed kept: outcome *partial*);
``message`` compares y^T S^-1 y with the chi-square(k) quantile and fuses all or none. A
measurement with every fused axis gated is *gated*: counted, the state is left unchanged.
NaN/inf in a fused value is *invalid*. Measurements may arrive late: the filter keeps every
measurement of the last ``history_length`` seconds with the posterior after it; a late one is
inserted at its stamp and the later ones are re-applied (replay), so the result equals in-order
processing. Older ones are dropped (*late*), never applied out of order. Every call takes the
measurement's stamp (s) and, optionally, ``now`` (s) -- the filter never reads a clock.
"""

import bisect
import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy.stats import chi2

from cqtd.angles import wrap_angle
from cqtd.estimation import planar
from cqtd.estimation.config import AXES, EkfConfig, SensorConfig


class State(IntEnum):
    """Indices into the state vector (and covariance rows/columns)."""

    X = 0     # m, map
    Y = 1     # m, map
    YAW = 2   # rad, map, wrapped to [-pi, pi)
    VX = 3    # m/s, body forward
    VY = 4    # m/s, body left
    WZ = 5    # rad/s, yaw rate
    AX = 6    # m/s^2, body forward acceleration


DIM = len(State)
#: s: a gyro sample waits this long at most for an odometry at rest to confirm it.
REST_MAX_AGE = 0.2
#: Confirmed samples at rest before the learnt gyro bias is subtracted.
MIN_BIAS_SAMPLES = 20
#: The state index of each axis name (config/``AXES``).
AXIS_STATE: Dict[str, State] = dict(zip(AXES, State))
ANGLE_AXES = ("yaw",)


class Sensor(str, Enum):
    ODOM = "odom"
    IMU = "imu"
    POSE = "pose"


class Outcome(str, Enum):
    """What became of one measurement."""

    ACCEPTED = "accepted"          # every fused axis applied (in order, or inserted by replay)
    PARTIAL = "partial"            # some fused axes gated, the others applied
    GATED = "gated"                # every fused axis gated; state unchanged
    LATE = "late"                  # older than the history buffer (or the initialisation)
    FUTURE = "future"              # stamped more than future_tolerance after now
    INVALID = "invalid"            # NaN/inf value, stamp or covariance, or a bad covariance
    UNINITIALISED = "uninitialised"  # the filter has not started: nothing to fuse into
    EMPTY = "empty"                # the message carries none of the axes the sensor fuses
    NO_TRANSFORM = "no_transform"  # (counted by the adapter) its frame has no transform to base


@dataclass
class SensorStats:
    """Counters of one sensor (every measurement lands in exactly one outcome counter; ``replayed``
    additionally counts the applied or gated ones that arrived late and were inserted).
    ``axis_gated`` / ``axis_fused`` count, per fused axis, the measurements in which it was gated
    or applied (at arrival)."""

    accepted: int = 0
    partial: int = 0
    gated: int = 0
    late: int = 0
    future: int = 0
    invalid: int = 0
    uninitialised: int = 0
    empty: int = 0
    no_transform: int = 0
    replayed: int = 0
    reanchored: int = 0             # (pose) runs of gated poses taken as a jump of the source
    last_reanchor_jump: float = 0.0  # m, the position offset of the last re-anchoring
    last_accepted_stamp: Optional[float] = None
    axis_gated: Dict[str, int] = field(default_factory=dict)
    axis_fused: Dict[str, int] = field(default_factory=dict)

    def count(self, outcome: Outcome) -> None:
        setattr(self, outcome.value, getattr(self, outcome.value) + 1)


@dataclass(frozen=True, eq=False)
class Measurement:
    """One linear measurement: z [k] of the state components ``index`` with covariance r [k, k];
    components listed in ``angles`` have wrapped residuals. ``anchor``: set the pose components
    to z (ungated) instead of an update."""

    sensor: Sensor
    stamp: float
    z: np.ndarray
    r: np.ndarray
    index: Tuple[int, ...]
    angles: Tuple[int, ...] = ()   # positions within z
    per_axis: bool = True
    anchor: bool = False

    def residual(self, hx: np.ndarray) -> np.ndarray:
        y = self.z - hx
        for i in self.angles:
            y[i] = wrap_angle(y[i])
        return y


@dataclass(frozen=True, eq=False)
class _Layout:
    """Which of a message's axes a sensor fuses, and their per-axis settings (cached)."""

    fused: List[int]                      # positions within the message's axes
    all_fused: bool
    ix: Tuple[np.ndarray, np.ndarray]     # np.ix_(fused, fused)
    floor: np.ndarray                     # [k] variance floors of the fused axes
    overrides: List[Tuple[int, float]]    # (position within fused, variance)
    index: Tuple[int, ...]                # state indices
    angles: Tuple[int, ...]               # positions within fused with wrapped residuals
    per_axis: bool


@dataclass(eq=False)
class _Entry:
    """A measurement in the history, with the state and covariance after it and which of its
    axes were applied."""

    meas: Measurement
    x: np.ndarray
    p: np.ndarray
    applied: Tuple[bool, ...]


def propagate(x: np.ndarray, dt: float) -> np.ndarray:
    """The motion model f(x, dt): shape [7] -> [7], yaw wrapped."""
    out = np.array(x, dtype=np.float64)
    c, s = math.cos(x[State.YAW]), math.sin(x[State.YAW])
    out[State.X] += (x[State.VX] * c - x[State.VY] * s) * dt
    out[State.Y] += (x[State.VX] * s + x[State.VY] * c) * dt
    out[State.YAW] = wrap_angle(x[State.YAW] + x[State.WZ] * dt)
    out[State.VX] += x[State.AX] * dt
    return out


def transition_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """F = df/dx at x, shape [7, 7]."""
    c, s = math.cos(x[State.YAW]), math.sin(x[State.YAW])
    vx, vy = x[State.VX], x[State.VY]
    f = np.eye(DIM)
    f[State.X, State.YAW] = (-vx * s - vy * c) * dt
    f[State.X, State.VX] = c * dt
    f[State.X, State.VY] = -s * dt
    f[State.Y, State.YAW] = (vx * c - vy * s) * dt
    f[State.Y, State.VX] = s * dt
    f[State.Y, State.VY] = c * dt
    f[State.YAW, State.WZ] = dt
    f[State.VX, State.AX] = dt
    return f


def floored(cov: np.ndarray, floor: Sequence[float]) -> np.ndarray:
    """``cov`` (symmetrised) with its diagonal raised to at least ``floor``: adds the missing
    variance on the diagonal, which keeps a positive semi-definite matrix positive definite."""
    c = 0.5 * (cov + cov.T)
    lift = np.maximum(np.asarray(floor, dtype=np.float64) - np.diag(c), 0.0)
    return c + np.diag(lift)


def _small_inverse(s: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive definite matrix of size 1 to 3 in closed form (the
    adjugate): no LAPACK call, which on OpenBLAS wakes a worker thread that then spins."""
    n = len(s)
    if n == 1:
        return np.array([[1.0 / s[0, 0]]])
    if n == 2:
        a, b, d = s[0, 0], s[0, 1], s[1, 1]
        return np.array([[d, -b], [-b, a]]) / (a * d - b * b)
    if n == 3:
        adj = np.array([
            [s[1, 1] * s[2, 2] - s[1, 2] * s[2, 1], s[0, 2] * s[2, 1] - s[0, 1] * s[2, 2],
             s[0, 1] * s[1, 2] - s[0, 2] * s[1, 1]],
            [s[1, 2] * s[2, 0] - s[1, 0] * s[2, 2], s[0, 0] * s[2, 2] - s[0, 2] * s[2, 0],
             s[0, 2] * s[1, 0] - s[0, 0] * s[1, 2]],
            [s[1, 0] * s[2, 1] - s[1, 1] * s[2, 0], s[0, 1] * s[2, 0] - s[0, 0] * s[2, 1],
             s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]]])
        return adj / (s[0, 0] * adj[0, 0] + s[0, 1] * adj[1, 0] + s[0, 2] * adj[2, 0])
    return np.linalg.inv(s)


def _positive_definite(r: np.ndarray) -> bool:
    """Sylvester's criterion for sizes 1 to 3 (every leading minor > 0), else a Cholesky."""
    n = len(r)
    if n > 3:
        try:
            np.linalg.cholesky(r)
        except np.linalg.LinAlgError:
            return False
        return True
    minors = [r[0, 0]]
    if n >= 2:
        minors.append(r[0, 0] * r[1, 1] - r[0, 1] * r[1, 0])
    if n == 3:
        minors.append(r[0, 0] * (r[1, 1] * r[2, 2] - r[1, 2] * r[2, 1])
                      - r[0, 1] * (r[1, 0] * r[2, 2] - r[1, 2] * r[2, 0])
                      + r[0, 2] * (r[1, 0] * r[2, 1] - r[1, 1] * r[2, 0]))
    return all(m > 0.0 for m in minors)


def _gate_thresholds(probability: float) -> Dict[int, float]:
    """Chi-square gate thresholds per dof (1..3); probability 1 disables gating."""
    if probability >= 1.0:
        return {k: math.inf for k in (1, 2, 3)}
    return {k: float(chi2.ppf(probability, k)) for k in (1, 2, 3)}


class PoseFilter:
    """The per-robot pose filter. See the module docstring for the model and the outcomes.

    Typical use in a node: ``update_*`` on every message, ``estimate(now)`` at the output rate.
    """

    def __init__(self, cfg: EkfConfig) -> None:
        self.cfg = cfg
        q = cfg.process_noise
        self._q = np.array([q.x, q.y, q.yaw, q.vx, q.vy, q.yaw_rate, q.ax])
        self._sensor_cfg: Dict[Sensor, SensorConfig] = {
            Sensor.ODOM: cfg.odom, Sensor.IMU: cfg.imu, Sensor.POSE: cfg.pose}
        self._gate = {s: _gate_thresholds(c.gate_probability)
                      for s, c in self._sensor_cfg.items()}
        self.stats: Dict[Sensor, SensorStats] = {s: SensorStats() for s in Sensor}
        # The oldest posterior still needed (initialisation or the last pruned measurement), then
        # the history, sorted by stamp (stable: equal stamps keep arrival order).
        self._base: Optional[Tuple[float, np.ndarray, np.ndarray]] = None
        self._history: List[_Entry] = []
        self._absolute = False      # an absolute pose initialised, anchored or was fused
        self._pending: List[Tuple[float, float]] = []   # gyro samples waiting for odometry
        self._odom_prev: Optional[Tuple[float, Tuple[float, ...]]] = None  # differential
        self._layouts: Dict[Tuple[Sensor, Tuple[str, ...]], _Layout] = {}
        self._disagreeing: List[Tuple[float, np.ndarray]] = []   # gated poses' offsets
        self._bias = 0.0            # rad/s, the gyro's learnt yaw-rate bias
        self._bias_samples = 0
        self._bias_stamp: Optional[float] = None
        # (map -> odom, absolute) of a previous instance to start from (``resume``)
        self._resume: Optional[Tuple[Tuple[float, float, float], bool]] = None

    # --- state -------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._base is not None

    @property
    def has_absolute(self) -> bool:
        """True once an absolute pose initialised or anchored the filter, or was fused."""
        return self._absolute

    @property
    def time(self) -> Optional[float]:
        """Stamp (s) of the newest measurement applied, or None before initialisation."""
        if self._history:
            return self._history[-1].meas.stamp
        return self._base[0] if self._base is not None else None

    @property
    def gyro_bias(self) -> float:
        """The gyro yaw-rate bias subtracted (rad/s; 0 until the robot stood, or when off)."""
        return self._bias if self._bias_samples >= MIN_BIAS_SAMPLES else 0.0

    @property
    def gyro_bias_samples(self) -> int:
        return self._bias_samples

    def fuses(self, sensor: Sensor) -> Tuple[str, ...]:
        """The axes ``sensor`` fuses (config order: state order)."""
        return self._sensor_cfg[sensor].fused_axes()

    def _latest(self) -> Tuple[float, np.ndarray, np.ndarray]:
        if self._history:
            e = self._history[-1]
            return e.meas.stamp, e.x, e.p
        assert self._base is not None
        return self._base

    def estimate(self, now: float) -> Tuple[np.ndarray, np.ndarray]:
        """(state [7], covariance [7, 7]) predicted to ``now`` (s) from the newest measurement;
        the filter itself is not changed. ``now`` before the newest stamp gives that posterior.
        Raises RuntimeError before initialisation."""
        if self._base is None:
            raise RuntimeError("PoseFilter.estimate: not initialised")
        t, x, p = self._latest()
        return self._predict(x, p, max(0.0, now - t))

    def staleness(self, now: float) -> Dict[Sensor, Optional[float]]:
        """Per sensor, ``now`` minus the stamp of its last applied measurement (s; None: never)."""
        return {s: (None if st.last_accepted_stamp is None else now - st.last_accepted_stamp)
                for s, st in self.stats.items()}

    def reset(self) -> None:
        """Forget the state and the history (counters are kept); the filter starts again as
        configured (``initial_pose``)."""
        self._base = None
        self._history = []
        self._absolute = False
        self._disagreeing = []
        self._resume = None

    def resume(self, map_to_odom: Sequence[float], absolute: bool, gyro_bias: float = 0.0,
               gyro_bias_samples: int = 0) -> None:
        """Continue a previous instance (a node respawned after a crash): the filter, not yet
        started, starts on the next odometry message that carries a raw pose at
        ``map_to_odom`` (x m, y m, yaw rad: the odometry frame's pose in map, as the previous
        instance last had it) composed with that raw pose, with the configured initial
        variances, whatever ``initial_pose.source`` says; ``absolute``: the previous instance
        was anchored in map (an absolute pose is then gated, not taken as the anchor). The gyro
        bias learnt at rest is taken over. Forgotten by ``reset``. ValueError on non-finite
        input or a started filter."""
        m2o = tuple(float(v) for v in map_to_odom)
        if len(m2o) != 3 or not all(math.isfinite(v) for v in m2o + (float(gyro_bias),)):
            raise ValueError("PoseFilter.resume: map_to_odom %r / bias %r not finite (x, y, yaw)"
                             % (map_to_odom, gyro_bias))
        if self._base is not None:
            raise ValueError("PoseFilter.resume: the filter has started")
        self._resume = ((m2o[0], m2o[1], m2o[2]), bool(absolute))
        c = self.cfg.imu
        self._bias = float(np.clip(gyro_bias, -c.max_bias, c.max_bias))
        self._bias_samples = max(0, int(gyro_bias_samples))

    def count(self, sensor: Sensor, outcome: Outcome) -> None:
        """Count a measurement the adapter could not hand in (e.g. ``NO_TRANSFORM``)."""
        self.stats[sensor].count(outcome)

    # --- measurements ------------------------------------------------------------------------
    def update_odom(self, stamp: float, twist: Sequence[float], cov: np.ndarray,
                    now: Optional[float] = None,
                    pose: Optional[Sequence[float]] = None) -> Outcome:
        """Leg odometry: ``twist`` = (v_x m/s, v_y m/s, omega rad/s) in the base frame, ``cov``
        its [3, 3] covariance (zeros allowed: the floor applies). ``pose``: the odometry's raw
        pose (x m, y m, yaw rad in its odom frame); the first one starts the filter when
        ``initial_pose.source`` is ``odometry``."""
        if now is not None and stamp > now + self.cfg.future_tolerance:
            # refused before it touches any state: it must not become the pose the next
            # differences are taken from, nor confirm the gyro's rest up to its stamp
            self.stats[Sensor.ODOM].count(Outcome.FUTURE)
            return Outcome.FUTURE
        start = None
        resumed = None
        if self._base is None and self._resume is not None:
            if pose is not None and all(math.isfinite(float(v)) for v in pose):
                start = planar.compose(self._resume[0], pose)
                resumed = self._resume[1]
        elif self._base is None:
            ip = self.cfg.initial_pose
            if ip.source == "param":
                start = (ip.x, ip.y, ip.yaw)
            elif ip.source == "odometry" and pose is not None:
                start = tuple(float(v) for v in pose)
        delta = self._differential(stamp, pose) if self.cfg.odom.differential else None
        if self.cfg.odom.differential and delta is None:
            # the first pose (or an out-of-order one): nothing to fuse
            outcome = self._submit(Sensor.ODOM, stamp, (), (), np.zeros((0, 0)), now, start)
        else:
            if self.cfg.odom.differential:
                twist = delta
            self._confirm_rest(stamp, twist)
            outcome = self._submit(Sensor.ODOM, stamp, ("vx", "vy", "yaw_rate"), twist, cov, now,
                                   start)
        if resumed is not None and self._base is not None:
            self._absolute, self._resume = resumed, None
        return outcome

    def _differential(self, stamp: float, pose: Optional[Sequence[float]]
                      ) -> Optional[Tuple[float, float, float]]:
        """``odom.differential``: the base's twist from the previous odometry pose to ``pose``
        (expressed in the previous base frame, divided by the time between them), or None for
        the first pose, a non-finite one, or one not newer than the previous."""
        if pose is None or not (math.isfinite(stamp) and all(math.isfinite(v) for v in pose)):
            return None
        prev = self._odom_prev
        if prev is not None and stamp <= prev[0] + 1e-6:
            return None
        self._odom_prev = (float(stamp), tuple(float(v) for v in pose))
        if prev is None:
            return None
        d = planar.compose(planar.inverse(prev[1]), pose)
        dt = stamp - prev[0]
        return (d[0] / dt, d[1] / dt, d[2] / dt)

    def update_imu(self, stamp: float, yaw_rate: float, yaw_rate_var: float,
                   yaw: Optional[float] = None, yaw_var: float = 0.0,
                   now: Optional[float] = None, ax: Optional[float] = None,
                   ax_var: float = 0.0) -> Outcome:
        """IMU in the base frame: ``yaw_rate`` (rad/s) with variance ``yaw_rate_var``
        ((rad/s)^2); the heading ``yaw`` (rad) with ``yaw_var`` and the forward acceleration
        ``ax`` (m/s^2, gravity removed) with ``ax_var`` when the message has them. Each is fused
        when listed in ``imu.fuse``."""
        yaw_rate = self._debias(stamp, yaw_rate)
        axes, z, var = ["yaw_rate"], [yaw_rate], [yaw_rate_var]
        if yaw is not None:
            axes.insert(0, "yaw")
            z.insert(0, yaw)
            var.insert(0, yaw_var)
        if ax is not None:
            axes.append("ax")
            z.append(ax)
            var.append(ax_var)
        return self._submit(Sensor.IMU, stamp, tuple(axes), z, np.diag(var), now, None)

    def _confirm_rest(self, stamp: float, twist: Sequence[float]) -> None:
        """An odometry message: at rest, it confirms the waiting gyro samples up to its stamp;
        moving, it drops them (see the module docstring)."""
        c = self.cfg.imu
        tw = np.asarray(twist, dtype=np.float64).reshape(-1)
        if not (c.bias_at_rest and tw.shape == (3,) and np.isfinite(tw).all()
                and math.isfinite(stamp)):
            return
        if not (abs(tw[0]) < c.rest_speed and abs(tw[1]) < c.rest_speed
                and abs(tw[2]) < c.rest_yaw_rate):
            self._pending = []
            return
        keep = []
        for t, w in sorted(self._pending):
            if t > stamp:
                keep.append((t, w))
            elif stamp - t <= REST_MAX_AGE:
                dt = 0.0 if self._bias_stamp is None else max(0.0, t - self._bias_stamp)
                self._bias_samples += 1
                gain = min(1.0, max(1.0 / self._bias_samples, dt / c.bias_time_constant))
                self._bias = float(np.clip(self._bias + (w - self._bias) * gain,
                                           -c.max_bias, c.max_bias))
                self._bias_stamp = t
        self._pending = keep

    def _debias(self, stamp: float, yaw_rate: float) -> float:
        """The yaw rate with the learnt bias removed; keeps it as a bias sample candidate."""
        c = self.cfg.imu
        if not c.bias_at_rest or not (math.isfinite(yaw_rate) and math.isfinite(stamp)):
            return yaw_rate
        if abs(yaw_rate - self._bias) < c.rest_yaw_rate:
            self._pending.append((float(stamp), float(yaw_rate)))
            if len(self._pending) > 200:          # no odometry for a while: keep the newest
                del self._pending[:-200]
        return yaw_rate - self.gyro_bias

    def update_pose(self, stamp: float, x: float, y: float, yaw: float, cov: np.ndarray,
                    now: Optional[float] = None) -> Outcome:
        """Absolute pose in map: x, y (m), yaw (rad), ``cov`` [3, 3] over (x, y, yaw). The first
        valid one initialises a filter that has not started (velocities zero with
        ``initial_velocity_variance``)."""
        return self._submit(Sensor.POSE, stamp, ("x", "y", "yaw"), (x, y, yaw), cov, now, None)

    def _submit(self, sensor: Sensor, stamp: float, axes: Tuple[str, ...], z: Sequence[float],
                cov: np.ndarray, now: Optional[float],
                start: Optional[Tuple[float, ...]]) -> Outcome:
        outcome, meas = self._measurement(sensor, stamp, axes, z, cov, now, start)
        stats = self.stats[sensor]
        if meas is None:
            assert outcome is not None
            stats.count(outcome)
            return outcome
        if self._base is None:
            if sensor is Sensor.POSE:
                self._initialise(meas.stamp, meas.z, meas.r, absolute=True)
                stats.count(Outcome.ACCEPTED)
                fuse = self._sensor_cfg[sensor].fuse       # counted: the fused axes
                for i in meas.index:
                    if AXES[i] in fuse:
                        stats.axis_fused[AXES[i]] = stats.axis_fused.get(AXES[i], 0) + 1
                stats.last_accepted_stamp = meas.stamp
                return Outcome.ACCEPTED
            assert start is not None
            v = self.cfg.initial_pose.variance
            self._initialise(meas.stamp, np.asarray(start, dtype=np.float64),
                             np.diag([v.x, v.y, v.yaw]), absolute=False)
        applied, late = self._insert(meas)
        outcome = (Outcome.ACCEPTED if all(applied) else
                   Outcome.GATED if not any(applied) else Outcome.PARTIAL)
        stats.count(outcome)
        if late:
            stats.replayed += 1
        self._note_applied(stats, meas, applied)
        if sensor is Sensor.POSE:
            if any(applied):
                self._absolute = True
                self._disagreeing = []
            elif self.cfg.pose.reanchor_after > 0.0 and not meas.anchor:
                self._maybe_reanchor(meas)
        return outcome

    def _maybe_reanchor(self, meas: Measurement) -> None:
        """``pose.reanchor_after``: a gated absolute pose joins the run of gated ones; when the
        run spans ``reanchor_after`` s and its offsets from the estimate agree (a source that
        jumped, not outliers: each offset within 3 sigma of the run's mean, sigma from the
        pose's covariance), the newest pose becomes the pose (as ``anchor``)."""
        entry = next((e for e in reversed(self._history) if e.meas is meas), None)
        if entry is None:
            return
        idx = list(meas.index)
        offset = meas.residual(entry.x[idx])
        run = [(t, o) for t, o in self._disagreeing if t < meas.stamp]
        run.append((meas.stamp, offset))
        self._disagreeing = run
        if meas.stamp - run[0][0] < self.cfg.pose.reanchor_after:
            return
        offsets = np.array([o for _, o in run])
        mean = offsets.mean(axis=0)
        sigma = np.sqrt(np.diag(meas.r))
        if not (np.abs(offsets - mean) <= 3.0 * sigma).all():
            self._disagreeing = run[1:]         # not one consistent jump (yet)
            return
        again = Measurement(meas.sensor, meas.stamp, meas.z, meas.r, meas.index, meas.angles,
                            per_axis=meas.per_axis, anchor=True)
        self._insert(again)
        self._disagreeing = []
        st = self.stats[meas.sensor]
        st.reanchored += 1
        st.last_reanchor_jump = float(np.hypot(mean[0], mean[1])) if len(mean) >= 2 else 0.0
        st.last_accepted_stamp = meas.stamp

    def _note_applied(self, stats: SensorStats, meas: Measurement,
                      applied: Tuple[bool, ...]) -> None:
        for i, ok in zip(meas.index, applied):
            name = AXES[i]
            d = stats.axis_fused if ok else stats.axis_gated
            d[name] = d.get(name, 0) + 1
        if any(applied):
            last = stats.last_accepted_stamp
            stats.last_accepted_stamp = meas.stamp if last is None else max(last, meas.stamp)

    def _layout(self, sensor: Sensor, axes: Tuple[str, ...]) -> "_Layout":
        """The fused part of a message with these axes (cached: the config is fixed)."""
        key = (sensor, axes)
        lay = self._layouts.get(key)
        if lay is None:
            c = self._sensor_cfg[sensor]
            fused = [i for i, a in enumerate(axes) if a in c.fuse]
            names = [axes[i] for i in fused]
            lay = _Layout(
                fused=fused, all_fused=len(fused) == len(axes),
                ix=np.ix_(fused, fused),
                floor=np.array([c.variance_floor[a] for a in names]),
                overrides=[(j, c.variance_override[a]) for j, a in enumerate(names)
                           if a in c.variance_override],
                index=tuple(AXIS_STATE[a] for a in names),
                angles=tuple(j for j, a in enumerate(names) if a in ANGLE_AXES),
                per_axis=c.gating == "axis")
            self._layouts[key] = lay
        return lay

    def _measurement(self, sensor: Sensor, stamp: float, axes: Tuple[str, ...],
                     z: Sequence[float], cov: np.ndarray, now: Optional[float],
                     start: Optional[Tuple[float, ...]]
                     ) -> Tuple[Optional[Outcome], Optional[Measurement]]:
        """The measurement of the fused axes, or the outcome that stops it."""
        zv = np.asarray(z, dtype=np.float64).reshape(-1)
        rv = np.asarray(cov, dtype=np.float64)
        k = len(axes)
        if zv.shape != (k,) or rv.shape != (k, k):
            return Outcome.INVALID, None
        if self._base is None and sensor is Sensor.POSE:
            # Initialises with all of x, y, yaw (then the fused ones are what counts).
            lay = self._layout(sensor, axes)
            sel: List[int] = list(range(k))
            floor = np.array([self._sensor_cfg[sensor].variance_floor[a] for a in axes])
            initialises = True
        else:
            lay = self._layout(sensor, axes)
            sel = lay.fused
            floor = lay.floor
            initialises = self._base is None and start is not None
            if not sel and not initialises:
                return Outcome.EMPTY, None
        # Every value that is used and its covariance must be finite.
        if not math.isfinite(stamp):
            return Outcome.INVALID, None
        if not (np.isfinite(zv).all() and np.isfinite(rv).all()):
            if not (np.isfinite(zv[sel]).all() and np.isfinite(rv[np.ix_(sel, sel)]).all()):
                return Outcome.INVALID, None
        if start is not None and not all(math.isfinite(v) for v in start):
            return Outcome.INVALID, None
        if now is not None and stamp > now + self.cfg.future_tolerance:
            return Outcome.FUTURE, None
        t = self.time
        if t is not None:
            oldest = max(self._base[0], t - self.cfg.history_length)  # type: ignore[index]
            if stamp < oldest:
                return Outcome.LATE, None
        if self._base is None and not initialises:
            return Outcome.UNINITIALISED, None
        if sensor is Sensor.POSE and self._base is None:
            r = rv.copy()
        elif not sel:          # odometry starting the filter without fusing any of its axes
            return None, Measurement(sensor, float(stamp), np.zeros(0), np.zeros((0, 0)), ())
        else:
            r = rv.copy() if lay.all_fused else rv[lay.ix]
            for j, over in lay.overrides:
                r[j, :] = 0.0
                r[:, j] = 0.0
                r[j, j] = over
        r = floored(r, floor)
        if not _positive_definite(r):
            return Outcome.INVALID, None
        if sensor is Sensor.POSE and self._base is None:
            return None, Measurement(sensor, float(stamp), zv.copy(), r,
                                     tuple(AXIS_STATE[a] for a in axes),
                                     (axes.index("yaw"),))
        anchor = (sensor is Sensor.POSE and self.cfg.pose.anchor and self._base is not None
                  and not self._absolute)
        return None, Measurement(sensor, float(stamp), zv[sel] if not lay.all_fused else zv.copy(),
                                 r, lay.index, lay.angles, per_axis=lay.per_axis, anchor=anchor)

    def _initialise(self, stamp: float, pose: np.ndarray, pose_cov: np.ndarray,
                    absolute: bool) -> None:
        x = np.zeros(DIM)
        x[[State.X, State.Y, State.YAW]] = pose
        x[State.YAW] = wrap_angle(x[State.YAW])
        v = self.cfg.initial_velocity_variance
        p = np.diag([0.0, 0.0, 0.0, v.vx, v.vy, v.yaw_rate, v.ax])
        p[:3, :3] = pose_cov
        self._base = (float(stamp), x, p)
        self._history = []
        self._absolute = absolute

    def _insert(self, meas: Measurement) -> Tuple[Tuple[bool, ...], bool]:
        """Apply ``meas`` at its place in the history, re-applying the later ones:
        (which of its axes were applied, whether it arrived late)."""
        h = self._history
        if not h or meas.stamp >= h[-1].meas.stamp:
            i = len(h)                     # in order: the common case
        else:
            i = bisect.bisect_right([e.meas.stamp for e in h], meas.stamp)
        late = i < len(h)
        if i == 0:
            t, x, p = self._base  # type: ignore[misc]
        else:
            prev = self._history[i - 1]
            t, x, p = prev.meas.stamp, prev.x, prev.p
        x, p, applied = self._step(x, p, t, meas)
        if meas.anchor:
            self._absolute = True
        self._history.insert(i, _Entry(meas, x, p, applied))
        t = meas.stamp
        for later in self._history[i + 1:]:   # replay the later ones from the new posterior
            x, p, later.applied = self._step(x, p, t, later.meas)
            later.x, later.p, t = x, p, later.meas.stamp
        self._prune()
        return applied, late

    def _prune(self) -> None:
        """Drop history entries older than ``history_length`` before the newest; the last one
        dropped becomes the base for replays."""
        cutoff = self._history[-1].meas.stamp - self.cfg.history_length
        n = 0
        while n < len(self._history) - 1 and self._history[n].meas.stamp < cutoff:
            n += 1
        if n:
            e = self._history[n - 1]
            self._base = (e.meas.stamp, e.x, e.p)
            del self._history[:n]

    # --- filter steps ------------------------------------------------------------------------
    def _predict(self, x: np.ndarray, p: np.ndarray, dt: float) -> Tuple[np.ndarray, np.ndarray]:
        if dt <= 0.0:
            return x.copy(), p.copy()
        f = transition_jacobian(x, dt)
        pn = f @ p @ f.T + np.diag(self._q * dt)
        return propagate(x, dt), 0.5 * (pn + pn.T)

    def _step(self, x: np.ndarray, p: np.ndarray, t: float,
              meas: Measurement) -> Tuple[np.ndarray, np.ndarray, Tuple[bool, ...]]:
        """Predict from time ``t`` to the measurement's stamp and update with the axes that pass
        the gate: (x, P, which axes were applied)."""
        x, p = self._predict(x, p, meas.stamp - t)
        k = len(meas.index)
        if k == 0:
            return x, p, ()
        idx = list(meas.index)
        if meas.anchor:        # the pose components become the measurement, uncorrelated
            x = x.copy()
            x[idx] = meas.z
            x[State.YAW] = wrap_angle(x[State.YAW])
            p = p.copy()
            p[idx, :] = 0.0
            p[:, idx] = 0.0
            p[np.ix_(idx, idx)] = meas.r
            return x, p, (True,) * k
        y = meas.residual(x[idx])
        gate = self._gate[meas.sensor]
        if meas.per_axis:
            s_diag = p[idx, idx] + np.diag(meas.r)
            keep = (y * y <= gate[1] * s_diag).tolist()
        else:
            d2 = float(y @ _small_inverse(p[np.ix_(idx, idx)] + meas.r) @ y)
            keep = [bool(d2 <= gate[k])] * k
        if not any(keep):
            return x, p, tuple(keep)
        if all(keep):
            sel_idx, r, ys = idx, meas.r, y
        else:
            sel = [j for j in range(k) if keep[j]]
            sel_idx, r, ys = [idx[j] for j in sel], meas.r[np.ix_(sel, sel)], y[sel]
        pht = p[:, sel_idx]                                  # P H^T, [7, m]
        s = pht[sel_idx, :] + r                              # H P H^T + R
        gain = pht @ _small_inverse(s)                       # P H^T S^-1
        xn = x + gain @ ys
        xn[State.YAW] = wrap_angle(xn[State.YAW])
        pn = p - gain @ pht.T                                # (I - K H) P
        return xn, 0.5 * (pn + pn.T), tuple(keep)
