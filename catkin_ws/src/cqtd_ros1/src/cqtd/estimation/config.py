"""Configuration of the pose filter and of ``pose_ekf_node`` (config/ekf.yaml), validated once.

All variances are in SI units squared (m^2, rad^2, (m/s)^2, (rad/s)^2); process-noise densities
are variance growth per second of prediction (see ``ProcessNoise``).
"""

from pydantic import Field

from cqtd.config import StrictModel


class ProcessNoise(StrictModel):
    """Diagonal process-noise densities q of the constant-velocity model: a prediction over dt
    seconds adds Q = diag(q) * dt to the covariance. Position and yaw terms model slip and
    unmodelled motion; velocity terms model acceleration (a random walk of the body twist)."""

    x: float = Field(default=0.01, ge=0.0, le=100.0, description="m^2/s, map x")
    y: float = Field(default=0.01, ge=0.0, le=100.0, description="m^2/s, map y")
    yaw: float = Field(default=0.005, ge=0.0, le=100.0, description="rad^2/s")
    vx: float = Field(default=0.5, ge=0.0, le=100.0, description="(m/s)^2/s, body forward speed")
    vy: float = Field(default=0.5, ge=0.0, le=100.0, description="(m/s)^2/s, body lateral speed")
    wz: float = Field(default=0.5, ge=0.0, le=100.0, description="(rad/s)^2/s, yaw rate")


class TwistVariance(StrictModel):
    """A variance per body twist component."""

    vx: float = Field(gt=0.0, le=100.0, description="(m/s)^2")
    vy: float = Field(gt=0.0, le=100.0, description="(m/s)^2")
    wz: float = Field(gt=0.0, le=100.0, description="(rad/s)^2")


class PoseVariance(StrictModel):
    """A variance per planar pose component."""

    x: float = Field(gt=0.0, le=1.0e4, description="m^2")
    y: float = Field(gt=0.0, le=1.0e4, description="m^2")
    yaw: float = Field(gt=0.0, le=100.0, description="rad^2")


class OdomSensor(StrictModel):
    """Leg odometry twist (v_x, v_y, omega in the body frame)."""

    gate_probability: float = Field(
        default=0.999, gt=0.0, le=1.0,
        description="chi-square probability of the Mahalanobis gate (1.0 disables the gate)")
    variance_floor: TwistVariance = Field(
        default=TwistVariance(vx=2.5e-3, vy=2.5e-3, wz=2.5e-3),
        description="lower bound added onto the message's twist covariance diagonal")


class ImuSensor(StrictModel):
    """IMU yaw rate (angular_velocity.z) and, optionally, orientation yaw."""

    gate_probability: float = Field(default=0.999, gt=0.0, le=1.0,
                                    description="chi-square probability of the gate")
    use_orientation: bool = Field(
        default=False,
        description="also fuse the IMU orientation's yaw as absolute map yaw (only if the IMU's "
                    "heading reference is the map's, e.g. a calibrated magnetometer)")
    yaw_rate_variance_floor: float = Field(default=1.0e-4, gt=0.0, le=100.0,
                                           description="(rad/s)^2")
    yaw_variance_floor: float = Field(default=1.0e-3, gt=0.0, le=100.0, description="rad^2")


class PoseSensor(StrictModel):
    """Absolute pose (x, y, yaw in map)."""

    gate_probability: float = Field(default=0.999, gt=0.0, le=1.0,
                                    description="chi-square probability of the gate")
    variance_floor: PoseVariance = Field(
        default=PoseVariance(x=1.0e-4, y=1.0e-4, yaw=3.0e-4),
        description="lower bound added onto the message's pose covariance diagonal")


class EkfConfig(StrictModel):
    """The planar pose filter (``cqtd.estimation.ekf.PoseFilter``)."""

    history_length: float = Field(
        default=1.0, gt=0.0, le=10.0,
        description="s; measurements this much older than the newest one are dropped, younger "
                    "late ones are inserted and the filter replayed")
    future_tolerance: float = Field(
        default=0.5, ge=0.0, le=10.0,
        description="s; measurements stamped further than this after `now` are dropped")
    initial_velocity_variance: TwistVariance = Field(
        default=TwistVariance(vx=0.25, vy=0.25, wz=0.25),
        description="velocity variances at initialisation (the pose part comes from the pose)")
    process_noise: ProcessNoise = ProcessNoise()
    odom: OdomSensor = OdomSensor()
    imu: ImuSensor = ImuSensor()
    pose: PoseSensor = PoseSensor()


class PoseEkfNodeConfig(StrictModel):
    """Private params of ``pose_ekf_node`` (config/ekf.yaml)."""

    map_frame: str = Field(default="map", min_length=1, description="frame of the filtered pose")
    odom_frame: str = Field(default="", description='"" -> "<ns>/odom"')
    base_frame: str = Field(default="", description='"" -> "<ns>/base_footprint"')
    publish_rate: float = Field(default=50.0, gt=0.0, le=1000.0,
                                description="Hz, odometry/filtered and TF")
    pose_timeout: float = Field(
        default=1.0, gt=0.0, le=60.0,
        description="s without an accepted absolute pose before diagnostics report ERROR")
    odom_timeout: float = Field(
        default=0.5, gt=0.0, le=60.0,
        description="s without accepted leg odometry before diagnostics report WARN")
    unestimated_variance: float = Field(
        default=1.0e6, gt=0.0,
        description="variance written for z, roll, pitch (not estimated) in the 6x6 covariances")
    filter: EkfConfig = EkfConfig()
