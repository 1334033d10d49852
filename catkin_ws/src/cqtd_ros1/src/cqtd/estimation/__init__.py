"""State estimation: the per-robot planar pose EKF (``ekf``), its config (``config``), sensor
readings brought into the base frame (``frames``) and planar pose / covariance helpers
(``planar``)."""

from cqtd.estimation.config import AXES, SENSOR_AXES, EkfConfig, PoseEkfNodeConfig
from cqtd.estimation.ekf import Outcome, PoseFilter, Sensor, SensorStats, State
from cqtd.estimation.frames import ImuInBase, Transform, imu_in_base, twist_in_base

__all__ = ["AXES", "SENSOR_AXES", "EkfConfig", "PoseEkfNodeConfig", "Outcome", "PoseFilter",
           "Sensor", "SensorStats", "State", "ImuInBase", "Transform", "imu_in_base",
           "twist_in_base"]
