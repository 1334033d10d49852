"""Configuration of the pose filter and of ``pose_ekf_node`` (config/ekf.yaml), validated once.

All variances are in SI units squared (m^2, rad^2, (m/s)^2, (rad/s)^2, (m/s^2)^2); process-noise
densities are variance growth per second of prediction (see ``ProcessNoise``).

Axes (``AXES``, the names used in every per-axis key): ``x``, ``y`` (m, map), ``yaw`` (rad, map),
``vx``, ``vy`` (m/s, base frame), ``yaw_rate`` (rad/s), ``ax`` (m/s^2, base forward). Each sensor
fuses the axes listed in its ``fuse`` (like robot_localization's ``odom0_config``) out of those it
can measure (``SENSOR_AXES``).
"""

from typing import ClassVar, Dict, List, Literal, Tuple

from pydantic import Field, field_validator, model_validator

from cqtd.config import StrictModel

AxisName = Literal["x", "y", "yaw", "vx", "vy", "yaw_rate", "ax"]
#: Every axis a sensor may fuse, in state order.
AXES: Tuple[str, ...] = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "ax")
#: The axes each sensor can measure (its ``fuse`` list is a subset).
SENSOR_AXES: Dict[str, Tuple[str, ...]] = {
    "odom": ("vx", "vy", "yaw_rate"),
    "imu": ("yaw", "yaw_rate", "ax"),
    "pose": ("x", "y", "yaw"),
}
#: The largest variance accepted in any per-axis key (m^2 .. (m/s^2)^2).
MAX_VARIANCE = 1.0e4


class ProcessNoise(StrictModel):
    """Diagonal process-noise densities q of the constant-velocity model: a prediction over dt
    seconds adds Q = diag(q) * dt to the covariance. Position and yaw terms model slip and
    unmodelled motion; velocity terms model acceleration (a random walk of the body twist)."""

    x: float = Field(default=0.01, ge=0.0, le=100.0, description="m^2/s, map x")
    y: float = Field(default=0.01, ge=0.0, le=100.0, description="m^2/s, map y")
    yaw: float = Field(default=0.005, ge=0.0, le=100.0, description="rad^2/s")
    vx: float = Field(default=0.5, ge=0.0, le=100.0, description="(m/s)^2/s, body forward speed")
    vy: float = Field(default=0.5, ge=0.0, le=100.0, description="(m/s)^2/s, body lateral speed")
    yaw_rate: float = Field(default=0.5, ge=0.0, le=100.0, description="(rad/s)^2/s, yaw rate")
    ax: float = Field(default=0.0, ge=0.0, le=1000.0,
                      description="(m/s^2)^2/s, forward acceleration; 0 keeps ax at zero (set it "
                                  "> 0 when a sensor fuses ax)")


class VelocityVariance(StrictModel):
    """Initial variances of the twist part of the state."""

    vx: float = Field(gt=0.0, le=100.0, description="(m/s)^2")
    vy: float = Field(gt=0.0, le=100.0, description="(m/s)^2")
    yaw_rate: float = Field(gt=0.0, le=100.0, description="(rad/s)^2")
    ax: float = Field(default=0.0, ge=0.0, le=100.0,
                      description="(m/s^2)^2; 0 with process_noise.ax 0 keeps ax at zero")


class PoseVariance(StrictModel):
    """A variance per planar pose component."""

    x: float = Field(gt=0.0, le=MAX_VARIANCE, description="m^2")
    y: float = Field(gt=0.0, le=MAX_VARIANCE, description="m^2")
    yaw: float = Field(gt=0.0, le=100.0, description="rad^2")


class InitialPose(StrictModel):
    """Where the filter starts (an absolute pose always initialises a filter that has not
    started; ``source`` says what happens before one arrives)."""

    source: Literal["odometry", "param", "absolute"] = Field(
        default="odometry",
        description="odometry: at the first odometry message's raw pose (map = the odometry "
                    "frame until an absolute pose anchors it); param: at (x, y, yaw) below, on "
                    "the first odometry message; absolute: wait for the first absolute pose")
    x: float = Field(default=0.0, ge=-1.0e6, le=1.0e6, description="m, map (source param)")
    y: float = Field(default=0.0, ge=-1.0e6, le=1.0e6, description="m, map (source param)")
    yaw: float = Field(default=0.0, ge=-10.0, le=10.0, description="rad, map (source param)")
    variance: PoseVariance = Field(
        default=PoseVariance(x=1.0e-4, y=1.0e-4, yaw=1.0e-4),
        description="initial pose variances (sources odometry and param)")


def _axis_dict(sensor: str, name: str, values: Dict[str, float]) -> Dict[str, float]:
    bad = sorted(set(values) - set(SENSOR_AXES[sensor]))
    if bad:
        raise ValueError("%s.%s: %s cannot measure %s (it measures %s)"
                         % (sensor, name, sensor, bad, list(SENSOR_AXES[sensor])))
    for axis, v in values.items():
        if not 0.0 < v <= MAX_VARIANCE:
            raise ValueError("%s.%s.%s: %r is not in (0, %g]" % (sensor, name, axis, v,
                                                                  MAX_VARIANCE))
    return values


class SensorConfig(StrictModel):
    """What one sensor fuses and how it is gated; subclasses fix the sensor and its defaults."""

    SENSOR: ClassVar[str] = ""

    fuse: List[AxisName] = Field(description="axes fused (a subset of the sensor's; [] = off)")
    gating: Literal["axis", "message"] = Field(
        default="axis",
        description="axis: each fused axis is gated on its own (1 dof) and the passing axes are "
                    "fused; message: the fused axes pass or fail together (dof = their number)")
    gate_probability: float = Field(
        default=0.999, gt=0.0, le=1.0,
        description="chi-square probability of the Mahalanobis gate (1.0 disables the gate)")
    variance_floor: Dict[AxisName, float] = Field(
        description="lower bound per axis raised onto the message's variance (an all-zero "
                    "covariance becomes this)")
    variance_override: Dict[AxisName, float] = Field(
        default_factory=dict,
        description="per axis: replaces the message's variance (and its correlations) when set")

    @field_validator("fuse")
    @classmethod
    def _fuse_known(cls, v: List[str]) -> List[str]:
        allowed = SENSOR_AXES[cls.SENSOR]
        bad = [a for a in v if a not in allowed]
        if bad:
            raise ValueError("%s cannot fuse %s (it measures %s)" % (cls.SENSOR, bad, list(allowed)))
        if len(set(v)) != len(v):
            raise ValueError("%s.fuse lists an axis twice: %s" % (cls.SENSOR, v))
        return v

    @field_validator("variance_floor")
    @classmethod
    def _floor_known(cls, v: Dict[str, float]) -> Dict[str, float]:
        v = _axis_dict(cls.SENSOR, "variance_floor", v)
        missing = [a for a in SENSOR_AXES[cls.SENSOR] if a not in v]
        if missing:
            raise ValueError("%s.variance_floor: missing %s" % (cls.SENSOR, missing))
        return v

    @field_validator("variance_override")
    @classmethod
    def _override_known(cls, v: Dict[str, float]) -> Dict[str, float]:
        return _axis_dict(cls.SENSOR, "variance_override", v)

    def fused_axes(self) -> Tuple[str, ...]:
        """The fused axes in state order."""
        return tuple(a for a in AXES if a in self.fuse)


class OdomSensor(SensorConfig):
    """Leg odometry twist (nav_msgs/Odometry twist, in its child_frame_id)."""

    SENSOR: ClassVar[str] = "odom"
    fuse: List[AxisName] = Field(default=["vx", "vy", "yaw_rate"],
                                 description="subset of vx, vy, yaw_rate")
    variance_floor: Dict[AxisName, float] = Field(
        default={"vx": 2.5e-3, "vy": 2.5e-3, "yaw_rate": 2.5e-3},
        description="(m/s)^2, (m/s)^2, (rad/s)^2")
    differential: bool = Field(
        default=False,
        description="fuse the change of the odometry's pose between consecutive messages, as "
                    "the base's twist, instead of the message's twist (drivers whose twist is "
                    "missing or wrong); the message's twist covariance still applies")


class ImuSensor(SensorConfig):
    """IMU (sensor_msgs/Imu in its frame_id): yaw rate, orientation yaw, forward acceleration."""

    SENSOR: ClassVar[str] = "imu"
    fuse: List[AxisName] = Field(default=["yaw_rate"], description="subset of yaw, yaw_rate, ax")
    variance_floor: Dict[AxisName, float] = Field(
        default={"yaw": 1.0e-3, "yaw_rate": 1.0e-4, "ax": 1.0e-2},
        description="rad^2, (rad/s)^2, (m/s^2)^2")
    remove_gravity: bool = Field(
        default=True,
        description="subtract gravity from the acceleration (through the IMU's orientation "
                    "when it has one, else for a level base) before fusing ax")
    bias_at_rest: bool = Field(
        default=True,
        description="learn the gyro's yaw-rate bias while the odometry says the robot stands "
                    "(its true yaw rate is 0 then) and subtract it from every yaw rate")
    rest_speed: float = Field(default=0.02, gt=0.0, le=1.0,
                              description="m/s: odometry |v_x|, |v_y| below this is at rest")
    rest_yaw_rate: float = Field(default=0.02, gt=0.0, le=1.0,
                                 description="rad/s: odometry |omega| below this is at rest")
    bias_time_constant: float = Field(
        default=5.0, gt=0.0, le=600.0,
        description="s: the bias is a running mean of the yaw rates at rest, forgetting over "
                    "this time")
    max_bias: float = Field(default=0.05, gt=0.0, le=1.0,
                            description="rad/s: the learnt bias is clipped to +- this")


class PoseSensor(SensorConfig):
    """Absolute pose (x, y, yaw in map)."""

    SENSOR: ClassVar[str] = "pose"
    fuse: List[AxisName] = Field(default=["x", "y", "yaw"], description="subset of x, y, yaw")
    gating: Literal["axis", "message"] = Field(
        default="message", description="a wrong position fix is wrong as a whole")
    variance_floor: Dict[AxisName, float] = Field(
        default={"x": 1.0e-4, "y": 1.0e-4, "yaw": 3.0e-4}, description="m^2, m^2, rad^2")
    anchor: bool = Field(
        default=True,
        description="a filter started without an absolute pose (initial_pose.source odometry "
                    "or param) takes its first valid absolute pose as the pose, ungated: "
                    "map -> odom jumps once, odom -> base does not")
    reanchor_after: float = Field(
        default=0.0, ge=0.0, le=600.0,
        description="s; > 0: absolute poses gated for this long that agree with each other "
                    "(a source that jumped, not outliers) are taken as the pose, ungated; "
                    "0 = never (a jumped source stays gated)")


class EkfConfig(StrictModel):
    """The planar pose filter (``cqtd.estimation.ekf.PoseFilter``)."""

    history_length: float = Field(
        default=1.0, gt=0.0, le=10.0,
        description="s; measurements this much older than the newest one are dropped, younger "
                    "late ones are inserted and the filter replayed")
    future_tolerance: float = Field(
        default=0.5, ge=0.0, le=10.0,
        description="s; measurements stamped further than this after `now` are dropped")
    initial_pose: InitialPose = InitialPose()
    initial_velocity_variance: VelocityVariance = Field(
        default=VelocityVariance(vx=0.25, vy=0.25, yaw_rate=0.25),
        description="twist variances at initialisation")
    process_noise: ProcessNoise = ProcessNoise()
    odom: OdomSensor = OdomSensor()
    imu: ImuSensor = ImuSensor()
    pose: PoseSensor = PoseSensor()

    @model_validator(mode="after")
    def _ax_observable(self) -> "EkfConfig":
        fuses_ax = "ax" in self.imu.fuse
        if fuses_ax and self.process_noise.ax <= 0.0 and self.initial_velocity_variance.ax <= 0.0:
            raise ValueError("imu.fuse has ax but process_noise.ax and "
                             "initial_velocity_variance.ax are 0 (ax would stay 0): set "
                             "process_noise.ax > 0")
        return self


class PoseEkfNodeConfig(StrictModel):
    """Private params of ``pose_ekf_node`` (config/ekf.yaml)."""

    renamed_keys: ClassVar[Dict[str, str]] = {"pose_timeout": "absolute_pose_timeout"}

    map_frame: str = Field(default="map", min_length=1, description="frame of the filtered pose")
    odom_frame: str = Field(default="", description='"" -> "<ns>/odom"')
    base_frame: str = Field(default="", description='"" -> "<ns>/base_footprint"')
    publish_rate: float = Field(default=50.0, gt=0.0, le=1000.0,
                                description="Hz, odometry/filtered and TF")
    input_queue: int = Field(
        default=5, ge=1, le=1000,
        description="messages kept per input topic while the node is busy; older ones are "
                    "dropped: after a stall the filter goes on from the newest instead of "
                    "working through a backlog, each late message replaying the history after "
                    "it (at 50 Hz, 5 = 0.1 s)")
    odom_timeout: float = Field(
        default=0.5, gt=0.0, le=60.0,
        description="s without accepted odometry before diagnostics report WARN")
    imu_timeout: float = Field(
        default=0.5, gt=0.0, le=60.0,
        description="s without an accepted IMU message before diagnostics report WARN (only "
                    "when the IMU fuses an axis)")
    absolute_pose_timeout: float = Field(
        default=1.0, gt=0.0, le=60.0,
        description="s without an accepted absolute pose, once one was accepted, before "
                    "diagnostics report WARN (an absolute source that never spoke is fine)")
    gated_warn_fraction: float = Field(
        default=0.5, gt=0.0, le=1.0,
        description="diagnostics WARN when a fused axis had at least this fraction of its "
                    "messages gated in the last period")
    transform_refresh: float = Field(
        default=1.0, gt=0.0, le=60.0,
        description="s a looked-up sensor -> base transform is reused before it is looked up "
                    "again")
    clock_jump_reset: float = Field(
        default=1.0, gt=0.0, le=3600.0,
        description="s: the clock going back by more than this (a bag replayed again, a "
                    "restarted simulation) restarts the filter")
    unestimated_variance: float = Field(
        default=1.0e6, gt=0.0,
        description="variance written for z, roll, pitch (not estimated) in the 6x6 covariances")
    instance: str = Field(
        default="single",
        description='"single": one filter in map_frame, TF map -> odom and odom -> base (the '
                    'raw odometry pose); the two-instance setup (REP 105, as robot_localization'
                    "'s): \"odom\": the filter's frame is odom_frame, TF odom -> base is its "
                    'fused pose (no absolute pose, starts from odometry); "map": TF map -> odom '
                    'only, against the odom instance\'s odom -> base from TF')
    resume_window: float = Field(
        default=10.0, ge=0.0, le=600.0,
        description="s: a node that finds a previous instance's state on the parameter server "
                    "(left by a crash; a clean shutdown deletes it) no older than this on its "
                    "first odometry message continues from it (0 = never)")
    filter: EkfConfig = EkfConfig()

    @model_validator(mode="after")
    def _instance(self) -> "PoseEkfNodeConfig":
        if self.instance not in ("single", "odom", "map"):
            raise ValueError('instance: %r is not one of "single", "odom", "map"' % self.instance)
        if self.instance == "odom":
            if self.filter.pose.fuse:
                raise ValueError("instance odom fuses no absolute pose: set filter/pose/fuse: [] "
                                 "(got %s)" % list(self.filter.pose.fuse))
            if self.filter.initial_pose.source != "odometry":
                raise ValueError("instance odom starts where the odometry starts: "
                                 "filter/initial_pose/source must be odometry (got %r)"
                                 % self.filter.initial_pose.source)
        return self
