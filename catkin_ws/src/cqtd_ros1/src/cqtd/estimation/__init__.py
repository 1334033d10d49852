"""State estimation: the per-robot planar pose EKF (``ekf``), its config (``config``) and planar
pose / covariance helpers (``planar``)."""

from cqtd.estimation.config import EkfConfig, PoseEkfNodeConfig
from cqtd.estimation.ekf import Outcome, PoseFilter, Sensor, SensorStats, State

__all__ = ["EkfConfig", "PoseEkfNodeConfig", "Outcome", "PoseFilter", "Sensor", "SensorStats",
           "State"]
