"""A planar EKF fusing leg odometry, IMU yaw rate and absolute poses, robust to late measurements.

State (``State``, shape [6]): map-frame pose x (m), y (m), yaw (rad, wrapped to [-pi, pi)) and
the body-frame twist v_x (m/s, forward), v_y (m/s, left), omega (rad/s). Covariance P: [6, 6] in
the same order and units.

Process model (constant body twist, first order over dt seconds)::

    x'   = x + (v_x cos yaw - v_y sin yaw) dt        v_x' = v_x
    y'   = y + (v_x sin yaw + v_y cos yaw) dt        v_y' = v_y
    yaw' = yaw + omega dt                            omega' = omega
    P'   = F P F^T + diag(q) dt                      (q: ``ProcessNoise``, variance per second)

Measurements (each linear in the state; angle residuals wrapped to [-pi, pi)):

- ``update_odom``: z = (v_x, v_y, omega), body frame, covariance [3, 3];
- ``update_imu``: z = omega (rad/s), plus map yaw if given and ``imu.use_orientation``;
- ``update_pose``: z = (x, y, yaw) in map, covariance [3, 3]; the first one initialises the filter.

A measurement covariance gets the sensor's ``variance_floor`` added onto its diagonal where its
diagonal is smaller (zero covariances, as many drivers publish, become the floor). A measurement
whose squared Mahalanobis distance y^T S^-1 y exceeds the chi-square quantile of the sensor's
``gate_probability`` (degrees of freedom = its size) is *gated*: counted, and the state is left
unchanged. NaN/inf anywhere is *invalid*. Measurements may arrive late: the filter keeps every
measurement of the last ``history_length`` seconds with the posterior after it; a late one is
inserted at its stamp and the later ones are re-applied (replay), so the result equals in-order
processing. Older ones are dropped (*late*), never applied out of order. Every call takes the
measurement's stamp (s) and, optionally, ``now`` (s) -- the filter never reads a clock.
"""

import bisect
import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from cqtd.angles import wrap_angle
from cqtd.estimation.config import EkfConfig


class State(IntEnum):
    """Indices into the state vector (and covariance rows/columns)."""

    X = 0     # m, map
    Y = 1     # m, map
    YAW = 2   # rad, map, wrapped to [-pi, pi)
    VX = 3    # m/s, body forward
    VY = 4    # m/s, body left
    WZ = 5    # rad/s, yaw rate


DIM = len(State)


class Sensor(str, Enum):
    ODOM = "odom"
    IMU = "imu"
    POSE = "pose"


class Outcome(str, Enum):
    """What became of one measurement."""

    ACCEPTED = "accepted"          # applied (in order, or inserted by replay)
    GATED = "gated"                # Mahalanobis gate rejected it; state unchanged
    LATE = "late"                  # older than the history buffer (or the initialisation)
    FUTURE = "future"              # stamped more than future_tolerance after now
    INVALID = "invalid"            # NaN/inf value, stamp or covariance, or a bad covariance
    UNINITIALISED = "uninitialised"  # no absolute pose yet: odometry and IMU wait for one


@dataclass
class SensorStats:
    """Counters of one sensor (every measurement lands in exactly one outcome counter; ``replayed``
    additionally counts the accepted or gated ones that arrived late and were inserted)."""

    accepted: int = 0
    gated: int = 0
    late: int = 0
    future: int = 0
    invalid: int = 0
    uninitialised: int = 0
    replayed: int = 0
    last_accepted_stamp: Optional[float] = None

    def count(self, outcome: Outcome) -> None:
        setattr(self, outcome.value, getattr(self, outcome.value) + 1)


@dataclass(frozen=True, eq=False)
class Measurement:
    """One linear measurement: z [k] of the state components ``index`` with covariance r [k, k];
    components listed in ``angles`` have wrapped residuals."""

    sensor: Sensor
    stamp: float
    z: np.ndarray
    r: np.ndarray
    index: Tuple[int, ...]
    angles: Tuple[int, ...] = ()   # positions within z

    def jacobian(self) -> np.ndarray:
        """H, shape [k, 6]."""
        h = np.zeros((len(self.index), DIM))
        h[np.arange(len(self.index)), list(self.index)] = 1.0
        return h

    def residual(self, z: np.ndarray, hx: np.ndarray) -> np.ndarray:
        y = np.asarray(z, dtype=np.float64) - hx
        for i in self.angles:
            y[i] = wrap_angle(y[i])
        return y


@dataclass(eq=False)
class _Entry:
    """A measurement in the history, with the filter's time, state and covariance after it."""

    meas: Measurement
    x: np.ndarray
    p: np.ndarray
    accepted: bool


class _PlanarEkf(ExtendedKalmanFilter):
    """filterpy's EKF with the constant-body-twist motion model as its state transition."""

    def __init__(self) -> None:
        super().__init__(dim_x=DIM, dim_z=1)
        self.dt = 0.0

    def predict_x(self, u=0) -> None:
        self.x = propagate(self.x[:, 0], self.dt)[:, None]


def propagate(x: np.ndarray, dt: float) -> np.ndarray:
    """The motion model f(x, dt): shape [6] -> [6], yaw wrapped."""
    out = np.array(x, dtype=np.float64)
    c, s = math.cos(x[State.YAW]), math.sin(x[State.YAW])
    out[State.X] += (x[State.VX] * c - x[State.VY] * s) * dt
    out[State.Y] += (x[State.VX] * s + x[State.VY] * c) * dt
    out[State.YAW] = wrap_angle(x[State.YAW] + x[State.WZ] * dt)
    return out


def transition_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """F = df/dx at x, shape [6, 6]."""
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
    return f


def floored(cov: np.ndarray, floor: Sequence[float]) -> np.ndarray:
    """``cov`` (symmetrised) with its diagonal raised to at least ``floor``: adds the missing
    variance on the diagonal, which keeps a positive semi-definite matrix positive definite."""
    c = 0.5 * (cov + cov.T)
    lift = np.maximum(np.asarray(floor, dtype=np.float64) - np.diag(c), 0.0)
    return c + np.diag(lift)


class PoseFilter:
    """The per-robot pose filter. See the module docstring for the model and the outcomes.

    Typical use in a node: ``update_*`` on every message, ``estimate(now)`` at the output rate.
    """

    def __init__(self, cfg: EkfConfig) -> None:
        self.cfg = cfg
        q = cfg.process_noise
        self._q = np.array([q.x, q.y, q.yaw, q.vx, q.vy, q.wz])
        self._gate = {Sensor.ODOM: _threshold(cfg.odom.gate_probability),
                      Sensor.IMU: _threshold(cfg.imu.gate_probability),
                      Sensor.POSE: _threshold(cfg.pose.gate_probability)}
        self._kf = _PlanarEkf()
        self.stats: Dict[Sensor, SensorStats] = {s: SensorStats() for s in Sensor}
        # The oldest posterior still needed (initialisation or the last pruned measurement), then
        # the history, sorted by stamp (stable: equal stamps keep arrival order).
        self._base: Optional[Tuple[float, np.ndarray, np.ndarray]] = None
        self._history: List[_Entry] = []

    # --- state -------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._base is not None

    @property
    def time(self) -> Optional[float]:
        """Stamp (s) of the newest measurement applied, or None before initialisation."""
        if self._history:
            return self._history[-1].meas.stamp
        return self._base[0] if self._base is not None else None

    def _latest(self) -> Tuple[float, np.ndarray, np.ndarray]:
        if self._history:
            e = self._history[-1]
            return e.meas.stamp, e.x, e.p
        assert self._base is not None
        return self._base

    def estimate(self, now: float) -> Tuple[np.ndarray, np.ndarray]:
        """(state [6], covariance [6, 6]) predicted to ``now`` (s) from the newest measurement;
        the filter itself is not changed. ``now`` before the newest stamp gives that posterior.
        Raises RuntimeError before initialisation."""
        if self._base is None:
            raise RuntimeError("PoseFilter.estimate: not initialised (no absolute pose yet)")
        t, x, p = self._latest()
        return self._predict(x, p, max(0.0, now - t))

    def staleness(self, now: float) -> Dict[Sensor, Optional[float]]:
        """Per sensor, ``now`` minus the stamp of its last accepted measurement (s; None: never)."""
        return {s: (None if st.last_accepted_stamp is None else now - st.last_accepted_stamp)
                for s, st in self.stats.items()}

    def reset(self) -> None:
        """Forget the state and the history (counters are kept); the next pose re-initialises."""
        self._base = None
        self._history = []

    # --- measurements ------------------------------------------------------------------------
    def update_odom(self, stamp: float, twist: Sequence[float], cov: np.ndarray,
                    now: Optional[float] = None) -> Outcome:
        """Leg odometry: ``twist`` = (v_x m/s, v_y m/s, omega rad/s) in the body frame, ``cov``
        its [3, 3] covariance (zeros allowed: the floor applies)."""
        f = self.cfg.odom.variance_floor
        return self._submit(Sensor.ODOM, stamp, twist, cov, (f.vx, f.vy, f.wz),
                            (State.VX, State.VY, State.WZ), (), now)

    def update_imu(self, stamp: float, yaw_rate: float, yaw_rate_var: float,
                   yaw: Optional[float] = None, yaw_var: float = 0.0,
                   now: Optional[float] = None) -> Outcome:
        """IMU: ``yaw_rate`` (rad/s) with variance ``yaw_rate_var`` ((rad/s)^2); ``yaw`` (rad, map)
        with ``yaw_var`` is fused too when given and ``imu.use_orientation`` is set."""
        c = self.cfg.imu
        if yaw is not None and c.use_orientation:
            return self._submit(Sensor.IMU, stamp, (yaw, yaw_rate), np.diag([yaw_var, yaw_rate_var]),
                                (c.yaw_variance_floor, c.yaw_rate_variance_floor),
                                (State.YAW, State.WZ), (0,), now)
        return self._submit(Sensor.IMU, stamp, (yaw_rate,), np.array([[yaw_rate_var]]),
                            (c.yaw_rate_variance_floor,), (State.WZ,), (), now)

    def update_pose(self, stamp: float, x: float, y: float, yaw: float, cov: np.ndarray,
                    now: Optional[float] = None) -> Outcome:
        """Absolute pose in map: x, y (m), yaw (rad), ``cov`` [3, 3] over (x, y, yaw). The first
        valid one initialises the filter (velocities zero with ``initial_velocity_variance``)."""
        f = self.cfg.pose.variance_floor
        return self._submit(Sensor.POSE, stamp, (x, y, yaw), cov, (f.x, f.y, f.yaw),
                            (State.X, State.Y, State.YAW), (2,), now)

    def _submit(self, sensor: Sensor, stamp: float, z: Sequence[float], cov: np.ndarray,
                floor: Sequence[float], index: Tuple[int, ...], angles: Tuple[int, ...],
                now: Optional[float]) -> Outcome:
        stats = self.stats[sensor]
        zv = np.asarray(z, dtype=np.float64).reshape(-1)
        rv = np.asarray(cov, dtype=np.float64)
        outcome = self._screen(stamp, zv, rv, len(index), now)
        if outcome is None and self._base is None and sensor is not Sensor.POSE:
            outcome = Outcome.UNINITIALISED
        if outcome is not None:
            stats.count(outcome)
            return outcome
        r = floored(rv, floor)
        try:
            np.linalg.cholesky(r)
        except np.linalg.LinAlgError:
            stats.count(Outcome.INVALID)
            return Outcome.INVALID
        meas = Measurement(sensor, float(stamp), zv, r, index, angles)
        if self._base is None:
            self._initialise(meas)
            outcome = Outcome.ACCEPTED
        else:
            outcome = self._insert(meas)
        stats.count(outcome)
        if outcome is Outcome.ACCEPTED:
            last = stats.last_accepted_stamp
            stats.last_accepted_stamp = meas.stamp if last is None else max(last, meas.stamp)
        return outcome

    def _screen(self, stamp: float, z: np.ndarray, r: np.ndarray, k: int,
                now: Optional[float]) -> Optional[Outcome]:
        """The outcome of a measurement that cannot be applied, or None if it may be."""
        if z.shape != (k,) or r.shape != (k, k):
            return Outcome.INVALID
        if not (math.isfinite(stamp) and np.isfinite(z).all() and np.isfinite(r).all()):
            return Outcome.INVALID
        if now is not None and stamp > now + self.cfg.future_tolerance:
            return Outcome.FUTURE
        t = self.time
        if t is not None:
            oldest = max(self._base[0], t - self.cfg.history_length)  # type: ignore[index]
            if stamp < oldest:
                return Outcome.LATE
        return None

    def _initialise(self, meas: Measurement) -> None:
        x = np.zeros(DIM)
        x[[State.X, State.Y, State.YAW]] = meas.z
        x[State.YAW] = wrap_angle(x[State.YAW])
        v = self.cfg.initial_velocity_variance
        p = np.diag([0.0, 0.0, 0.0, v.vx, v.vy, v.wz])
        p[:3, :3] = meas.r
        self._base = (meas.stamp, x, p)
        self._history = []

    def _insert(self, meas: Measurement) -> Outcome:
        """Apply ``meas`` at its place in the history, re-applying the later ones."""
        stamps = [e.meas.stamp for e in self._history]
        i = bisect.bisect_right(stamps, meas.stamp)
        late = i < len(self._history)
        if i == 0:
            t, x, p = self._base  # type: ignore[misc]
        else:
            prev = self._history[i - 1]
            t, x, p = prev.meas.stamp, prev.x, prev.p
        x, p, accepted = self._step(x, p, t, meas)
        self._history.insert(i, _Entry(meas, x, p, accepted))
        t = meas.stamp
        for later in self._history[i + 1:]:   # replay the later ones from the new posterior
            x, p, later.accepted = self._step(x, p, t, later.meas)
            later.x, later.p, t = x, p, later.meas.stamp
        self._prune()
        if late:
            self.stats[meas.sensor].replayed += 1
        return Outcome.ACCEPTED if accepted else Outcome.GATED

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
        kf = self._kf
        kf.x, kf.P, kf.dt = x[:, None].copy(), p.copy(), dt
        kf.F = transition_jacobian(x, dt)
        kf.Q = np.diag(self._q * dt)
        kf.predict()
        return kf.x[:, 0].copy(), kf.P.copy()

    def _step(self, x: np.ndarray, p: np.ndarray, t: float,
              meas: Measurement) -> Tuple[np.ndarray, np.ndarray, bool]:
        """Predict from time ``t`` to the measurement's stamp and update with it, unless gated:
        (x, P, accepted)."""
        x, p = self._predict(x, p, meas.stamp - t)
        h = meas.jacobian()
        y = meas.residual(meas.z, h @ x)
        s = h @ p @ h.T + meas.r
        d2 = float(y @ np.linalg.solve(s, y))
        if not d2 <= self._gate[meas.sensor][len(meas.index)]:
            return x, p, False
        kf = self._kf
        kf.x, kf.P = x[:, None].copy(), p.copy()
        kf.dim_z = len(meas.index)
        kf.update(meas.z[:, None], HJacobian=lambda _x: h, Hx=lambda sx: h @ sx, R=meas.r,
                  residual=lambda a, b: meas.residual(a[:, 0], b[:, 0])[:, None])
        xn = kf.x[:, 0].copy()
        xn[State.YAW] = wrap_angle(xn[State.YAW])
        return xn, 0.5 * (kf.P + kf.P.T), True


def _threshold(probability: float) -> Dict[int, float]:
    """Chi-square gate thresholds per measurement size (1..3); probability 1 disables gating."""
    if probability >= 1.0:
        return {k: math.inf for k in (1, 2, 3)}
    return {k: float(chi2.ppf(probability, k)) for k in (1, 2, 3)}
