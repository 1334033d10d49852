"""A simulated Unitree Go1 under CHAMP: what the robot does with a body-twist command.

Model (one robot, planar, heights from an optional elevation map), integrated in sub-steps of at
most ``max_step`` s:

* leg velocity v (body frame, v_x m/s, v_y m/s, omega rad/s) follows the command as a first-order
  lag, with CHAMP's velocity smoother capping the rate of change:
  dv/dt = clip((cmd - v) / time_constant, -a_max, a_max);
* the ground truth moves with v_true = (1 - slip) * v + w * n, n ~ N(0, velocity_noise) drawn
  once per ``step`` (feet slip, so leg odometry over-reports by the slip fraction); the walking
  factor w = min(1, max(|v_x|, |v_y|, |omega|) / walk_speed) fades the noise out at a stand;
* leg odometry (``<ns>/odom``, starts at the identity) integrates v with a yaw-rate bias
  ``odom_yaw_bias`` (its heading drifts); its twist is v (body frame) plus that bias;
* the IMU reports the yaw rate true + ``gyro_bias`` + N(0, ``gyro_noise``) and an orientation yaw
  integrated from those readings (starting at the true yaw, so it drifts with the bias);
* an absolute pose source (motion capture / VIO) reports the true pose plus N(0, ``pose_noise_*``)
  at ``pose_rate`` Hz;
* what real robots add (all off by default): slip episodes (``slip_episodes``, s after the first
  step) in which the feet lose ``slip_episode_speed_loss`` more of the speed and the leg
  odometry reports an extra yaw rate ``slip_episode_odom_yaw_rate`` that neither the truth nor
  the gyro has; a gyro bias that drifts as a random walk (``gyro_bias_walk``) and jumps
  (``gyro_bias_jumps``); an odometry covariance that does not match its errors
  (``odom_covariance_scale`` x the true variance); an IMU mounted rotated in a frame of its own
  (``imu_reading``, with the mount of ``MockChampConfig.imu``);
* the robot's height z is the bilinear elevation at its true (x, y) (the last known height off
  the map or over unknown cells; 0 without a map).

Everything is deterministic from ``seed`` and the sequence of ``now`` values passed to ``step``.
This module also holds the config models of the simulation nodes (mock_champ_node,
sim_payload_node) and the helpers they share.
"""

import math
from dataclasses import dataclass
from typing import List, Literal, Optional, Sequence, Tuple

import numpy as np
from pydantic import Field, field_validator, model_validator

from cqtd.angles import wrap_angle
from cqtd.calibration import TeamGeometry
from cqtd.config import StrictModel
from cqtd.io.task_file import TaskSet
from cqtd.team.kinematics import closed_chain_robots
from cqtd.terrain.elevation_map import ElevationMap

Pose2 = Tuple[float, float, float]


class SimConfig(StrictModel):
    """The simulated robot's response and sensor errors (go1_champ_bridge/config/mock.yaml, ``sim``)."""

    time_constant: float = Field(0.15, gt=0.0, le=5.0,
                                 description="s, first-order lag of the leg velocity")
    slip: float = Field(0.03, ge=0.0, le=0.5,
                        description="fraction: true velocity = (1 - slip) x leg velocity")
    velocity_noise_xy: float = Field(0.01, ge=0.0, le=1.0,
                                     description="m/s, std of the true body velocity's error, "
                                                 "per step")
    velocity_noise_yaw: float = Field(0.01, ge=0.0, le=1.0,
                                      description="rad/s, std of the true yaw rate's error, per step")
    walk_speed: float = Field(0.05, gt=0.0, le=1.0,
                              description="m/s (or rad/s), leg speed from which the velocity "
                                          "noise is full; below it fades out (standing: none)")
    odom_yaw_bias: float = Field(0.005, ge=-0.5, le=0.5,
                                 description="rad/s, leg odometry's yaw-rate bias (heading drift)")
    gyro_noise: float = Field(0.005, ge=0.0, le=1.0, description="rad/s, IMU yaw-rate std, per sample")
    gyro_bias: float = Field(0.002, ge=-0.5, le=0.5, description="rad/s, IMU yaw-rate bias")
    pose_rate: float = Field(10.0, gt=0.0, le=200.0, description="Hz, absolute pose rate")
    pose_noise_xy: float = Field(0.02, ge=0.0, le=2.0, description="m, absolute pose x/y std")
    pose_noise_yaw: float = Field(0.01, ge=0.0, le=1.0, description="rad, absolute pose yaw std")
    imu_yaw_std: float = Field(0.05, gt=0.0, le=3.2,
                               description="rad, the yaw std the IMU reports in its orientation "
                                           "covariance (its yaw drifts)")
    max_step: float = Field(0.01, gt=0.0, le=0.1, description="s, longest integration sub-step")
    seed: int = Field(0, ge=0, description="random seed (everything is deterministic from it)")
    slip_episodes: List[List[float]] = Field(
        default_factory=list,
        description="[start, end) s after the first step: feet slip episodes (none by default)")
    slip_episode_speed_loss: float = Field(
        0.2, ge=0.0, le=0.5, description="fraction of the leg speed the truth loses in an episode")
    slip_episode_odom_yaw_rate: float = Field(
        0.5, ge=-2.0, le=2.0,
        description="rad/s the leg odometry's yaw rate reports in an episode (not the truth's)")
    gyro_bias_walk: float = Field(
        0.0, ge=0.0, le=0.1, description="rad/s/sqrt(s), random walk of the gyro bias (0: constant)")
    gyro_bias_jumps: List[List[float]] = Field(
        default_factory=list, description="(s after the first step, rad/s): steps of the gyro bias")
    odom_covariance_scale: float = Field(
        1.0, gt=0.0, le=1.0e4,
        description="the odometry's reported twist variances are this times the true ones "
                    "(< 1: overconfident, as many drivers are)")

    @field_validator("slip_episodes", "gyro_bias_jumps")
    @classmethod
    def _pairs(cls, v: List[List[float]], info) -> List[List[float]]:
        for pair in v:
            if len(pair) != 2 or not all(math.isfinite(x) for x in pair):
                raise ValueError("%s: %r is not a pair of finite numbers" % (info.field_name, pair))
            if info.field_name == "slip_episodes" and not 0.0 <= pair[0] < pair[1]:
                raise ValueError("slip_episodes: %r is not [start, end) with 0 <= start < end"
                                 % (pair,))
        return v


@dataclass(frozen=True)
class SimState:
    """One step's output. Poses are (x m, y m, yaw rad); twists body frame (v_x, v_y, omega).

    Attributes:
        t: the step's time, s.
        pose: true pose in ``map``; z: true height of base_footprint on the terrain, m.
        twist: true body twist.
        odom_pose, odom_twist: leg odometry in ``<ns>/odom`` (drifts, over-reports by the slip).
        imu_yaw: IMU orientation yaw (rad, drifts with the gyro bias); imu_rate: yaw rate, rad/s.
        pose_measurement: absolute pose in ``map`` when one is due at this step, else None.
        leg_twist: the legs' velocity v (what CHAMP thinks it walks).
        slipping: inside a slip episode; gyro_bias: the gyro's bias now, rad/s.
    """

    t: float
    pose: Pose2
    z: float
    twist: Pose2
    odom_pose: Pose2
    odom_twist: Pose2
    imu_yaw: float
    imu_rate: float
    pose_measurement: Optional[Pose2]
    leg_twist: Pose2
    slipping: bool = False
    gyro_bias: float = 0.0


class SimGo1:
    """A Go1 walking under CHAMP (see the module docstring for the model).

    Args:
        config: response and noise settings.
        acceleration_limits: [3] CHAMP's smoother (a_x m/s^2, a_y m/s^2, alpha rad/s^2), > 0.
        start: the true start pose in ``map`` (x m, y m, yaw rad).
        elevation_map: heights (optional; flat z = 0 without).
    """

    def __init__(self, config: SimConfig, acceleration_limits: Sequence[float],
                 start: Sequence[float] = (0.0, 0.0, 0.0),
                 elevation_map: Optional[ElevationMap] = None):
        self.cfg = config
        self.amax = np.asarray(acceleration_limits, dtype=np.float64).reshape(3)
        if not (self.amax > 0).all():
            raise ValueError("acceleration limits must be positive, got %s" % (self.amax,))
        start = np.asarray(start, dtype=np.float64).reshape(3)
        if not np.isfinite(start).all():
            raise ValueError("start pose must be finite, got %s" % (start,))
        self.map = elevation_map
        self.rng = np.random.default_rng(config.seed)
        self.v = np.zeros(3)
        self.pose = np.array([start[0], start[1], float(wrap_angle(start[2]))])
        self.odom = np.zeros(3)
        self.imu_yaw = float(self.pose[2])
        self.z = 0.0
        self._update_height()
        self.t: Optional[float] = None
        self.t0: Optional[float] = None
        self._next_pose: Optional[float] = None
        self.gyro_bias = float(config.gyro_bias)
        self._jumps = sorted((float(a), float(b)) for a, b in config.gyro_bias_jumps)

    def _update_height(self) -> None:
        if self.map is None:
            return
        h = float(self.map.height_at(self.pose[0], self.pose[1]))
        if math.isfinite(h):
            self.z = h

    def step(self, now: float, cmd: Sequence[float]) -> SimState:
        """Advance to ``now`` (s) under the body command ``cmd`` (v_x m/s, v_y m/s, omega rad/s).

        The first call only sets the clock (no motion). A ``now`` earlier than the last is
        treated as no time passing.
        """
        cmd = np.asarray(cmd, dtype=np.float64).reshape(3)
        if not np.isfinite(cmd).all():
            raise ValueError("command must be finite, got %s" % (cmd,))
        c = self.cfg
        dt = 0.0 if self.t is None else max(0.0, now - self.t)
        if self.t is None:
            self._next_pose = now
            self.t0 = now
        self.t = now
        since = now - self.t0   # type: ignore[operator]
        slipping = any(a <= since < b for a, b in c.slip_episodes)
        loss = c.slip_episode_speed_loss if slipping else 0.0
        odom_extra = np.array([0.0, 0.0, c.odom_yaw_bias
                               + (c.slip_episode_odom_yaw_rate if slipping else 0.0)])
        while self._jumps and self._jumps[0][0] <= since:
            self.gyro_bias += self._jumps.pop(0)[1]
        if c.gyro_bias_walk > 0.0 and dt > 0.0:     # no draw otherwise: defaults unchanged
            self.gyro_bias += c.gyro_bias_walk * math.sqrt(dt) * float(self.rng.normal())
        noise = self.rng.normal(0.0, 1.0, 3) * np.array([c.velocity_noise_xy, c.velocity_noise_xy,
                                                        c.velocity_noise_yaw])
        n_sub = max(1, int(math.ceil(dt / c.max_step - 1e-9))) if dt > 0 else 0
        h = dt / n_sub if n_sub else 0.0
        gain = np.array([1.0 - c.slip - loss, 1.0 - c.slip - loss, 1.0 - c.slip])
        true_twist = gain * self.v + self._walking() * noise
        for _ in range(n_sub):
            accel = np.clip((cmd - self.v) / c.time_constant, -self.amax, self.amax)
            self.v = self.v + accel * h
            true_twist = gain * self.v + self._walking() * noise
            self.pose = _integrate(self.pose, true_twist, h)
            self.odom = _integrate(self.odom, self.v + odom_extra, h)
        imu_rate = float(true_twist[2] + self.gyro_bias + c.gyro_noise * self.rng.normal())
        self.imu_yaw = float(wrap_angle(self.imu_yaw + imu_rate * dt))
        self._update_height()
        measurement = None
        if self._next_pose is not None and now >= self._next_pose - 1e-9:
            e = self.rng.normal(0.0, 1.0, 3) * np.array([c.pose_noise_xy, c.pose_noise_xy,
                                                        c.pose_noise_yaw])
            measurement = _pose2(self.pose + e)
            self._next_pose = max(self._next_pose + 1.0 / c.pose_rate, now)
        odom_twist = self.v + odom_extra
        return SimState(t=float(now), pose=_pose2(self.pose), z=float(self.z),
                        twist=_pose2(true_twist, wrap=False), odom_pose=_pose2(self.odom),
                        odom_twist=_pose2(odom_twist, wrap=False), imu_yaw=self.imu_yaw,
                        imu_rate=imu_rate, pose_measurement=measurement,
                        leg_twist=_pose2(self.v, wrap=False), slipping=slipping,
                        gyro_bias=self.gyro_bias)

    def _walking(self) -> float:
        """The walking factor w in [0, 1] of the velocity noise."""
        return min(1.0, float(np.max(np.abs(self.v))) / self.cfg.walk_speed)

    def pose_covariance(self) -> np.ndarray:
        """The absolute pose's 6x6 covariance (x, y, z, roll, pitch, yaw), row-major [36].

        z, roll and pitch are not measured (1e6 m^2 / rad^2: "ignore")."""
        c = self.cfg
        cov = np.diag([c.pose_noise_xy ** 2, c.pose_noise_xy ** 2, 1e6, 1e6, 1e6,
                       c.pose_noise_yaw ** 2])
        return cov.reshape(-1)

    def odom_twist_covariance(self) -> np.ndarray:
        """Leg odometry twist covariance [36] (v_x, v_y, v_z, roll, pitch, yaw rates).

        The velocity noise's variance times ``odom_covariance_scale``; z, roll and pitch rates
        are not measured (1e6)."""
        c = self.cfg
        k = c.odom_covariance_scale
        return np.diag([k * c.velocity_noise_xy ** 2, k * c.velocity_noise_xy ** 2, 1e6, 1e6, 1e6,
                        k * c.velocity_noise_yaw ** 2]).reshape(-1)

    def imu_covariances(self) -> Tuple[np.ndarray, np.ndarray]:
        """IMU (orientation, angular velocity) covariances [9] each (roll, pitch, yaw)."""
        c = self.cfg
        orientation = np.diag([1e-4, 1e-4, c.imu_yaw_std ** 2]).reshape(-1)
        rate = np.diag([c.gyro_noise ** 2 + 1e-8] * 3).reshape(-1)
        return orientation, rate


#: The Go1's 12 joints in CHAMP's naming (front/rear, left/right; hip, thigh, calf).
GO1_JOINTS = tuple("%s_%s_joint" % (leg, j) for leg in ("FL", "FR", "RL", "RR")
                   for j in ("hip", "thigh", "calf"))
#: Standing angles (rad) of hip, thigh, calf.
GO1_STAND = (0.0, 0.67, -1.30)
#: The cosmetic trot of joint_positions: step frequency (Hz) and thigh/calf swing (rad).
GAIT_FREQUENCY = 2.0
GAIT_SWING = (0.0, 0.20, 0.30)


def joint_positions(t: float, walking: bool) -> List[float]:
    """The 12 joint angles (rad, GO1_JOINTS order) at ``t`` (s): standing, or a trot.

    The trot swings diagonal pairs (FL+RR, FR+RL) in anti-phase; it is only for display.
    """
    out = []
    for leg in ("FL", "FR", "RL", "RR"):
        phase = 0.0 if leg in ("FL", "RR") else math.pi
        s = math.sin(2.0 * math.pi * GAIT_FREQUENCY * t + phase) if walking else 0.0
        out.extend(a + w * s for a, w in zip(GO1_STAND, GAIT_SWING))
    return out


GRAVITY = 9.80665   # m/s^2


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation R = Rz(yaw) Ry(pitch) Rx(roll) (REP 103 fixed axes)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> Tuple[float, float, float, float]:
    """The Hamilton product a * b of quaternions (x, y, z, w): rotation b, then a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def _rotation(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class ImuReading:
    """What an IMU reports, in its own frame: angular velocity (rad/s) [3], specific force
    (m/s^2, gravity +z up at rest) [3], and its attitude in its world frame (x, y, z, w)."""

    angular_velocity: Tuple[float, float, float]
    linear_acceleration: Tuple[float, float, float]
    orientation: Tuple[float, float, float, float]


def imu_reading(state: SimState, mount: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> ImuReading:
    """The simulated IMU of ``state`` mounted at rotation ``mount`` (quaternion (x, y, z, w) of
    the IMU frame in base): the base's yaw rate and gravity (level base, no other acceleration),
    expressed in the IMU's axes; its attitude is the base's (heading ``imu_yaw``) times the
    mount."""
    r_sb = _rotation(mount).T                    # base -> IMU axes
    w = r_sb @ np.array([0.0, 0.0, state.imu_rate])
    a = r_sb @ np.array([0.0, 0.0, GRAVITY])
    q_wb = (0.0, 0.0, math.sin(0.5 * state.imu_yaw), math.cos(0.5 * state.imu_yaw))
    q = quaternion_multiply(q_wb, mount)
    return ImuReading((float(w[0]), float(w[1]), float(w[2])),
                      (float(a[0]), float(a[1]), float(a[2])), tuple(float(v) for v in q))


def _integrate(pose: np.ndarray, twist: np.ndarray, h: float) -> np.ndarray:
    """Pose (x, y, yaw) after h s at body twist (midpoint heading)."""
    yaw_mid = pose[2] + 0.5 * twist[2] * h
    c, s = math.cos(yaw_mid), math.sin(yaw_mid)
    return np.array([pose[0] + (c * twist[0] - s * twist[1]) * h,
                     pose[1] + (s * twist[0] + c * twist[1]) * h,
                     float(wrap_angle(pose[2] + twist[2] * h))])


def _pose2(v: np.ndarray, wrap: bool = True) -> Pose2:
    return (float(v[0]), float(v[1]), float(wrap_angle(v[2])) if wrap else float(v[2]))


def start_pose_from_task(tasks: TaskSet, geom: TeamGeometry, task_index: int,
                         robot_index: int) -> Pose2:
    """A robot's start pose (x, y, yaw) in ``map`` for task ``task_index`` of a task file.

    The position is where the closed chain puts robot ``robot_index`` (0: robot 1, 1: robot 2)
    under the task's start payload pose; the heading is the task's start heading.
    """
    if not 0 <= task_index < len(tasks.tasks):
        raise ValueError("task index %d out of range (the file has %d tasks)"
                         % (task_index, len(tasks.tasks)))
    if robot_index not in (0, 1):
        raise ValueError("robot index must be 0 or 1, got %d" % robot_index)
    task = tasks.tasks[task_index]
    xy = closed_chain_robots(tasks.map, geom, np.array([task.start[:2]]),
                             np.array([task.start[2]]))[0, robot_index]
    return (float(xy[0]), float(xy[1]), float(task.start_headings[robot_index]))


def mount_distance(ground_a: Sequence[float], ground_b: Sequence[float],
                   mount_heights: Sequence[float]) -> float:
    """3-D distance (m) between two ball joints.

    Args:
        ground_a, ground_b: each robot's base_footprint (x, y, z) on the terrain, m.
        mount_heights: [2] each mount's height above its base_footprint (h_m), m.
    """
    a = np.asarray(ground_a, dtype=np.float64).reshape(3) + np.array([0.0, 0.0, mount_heights[0]])
    b = np.asarray(ground_b, dtype=np.float64).reshape(3) + np.array([0.0, 0.0, mount_heights[1]])
    return float(np.linalg.norm(b - a))


# ------------------------------------------------------------------------ node configs
class FrameConfig(StrictModel):
    """Frame names ('' = derived from the node's namespace: ``<ns>/odom``, ``<ns>/base_footprint``)."""

    map_frame: str = Field("map", min_length=1, description="the planning frame")
    odom_frame: str = Field("", description="leg odometry frame; '' = <ns>/odom")
    base_frame: str = Field("", description="robot body frame; '' = <ns>/base_footprint")


class ImuMount(StrictModel):
    """Where the mock's IMU sits: its frame and its pose in the base frame (published as a static
    TF base_frame -> frame, and its readings expressed in that frame)."""

    frame: str = Field("", description="IMU frame; '' = the base frame (then the mount is zero)")
    x: float = Field(0.0, ge=-2.0, le=2.0, description="m, in base")
    y: float = Field(0.0, ge=-2.0, le=2.0, description="m, in base")
    z: float = Field(0.0, ge=-2.0, le=2.0, description="m, in base")
    roll: float = Field(0.0, ge=-3.2, le=3.2, description="rad, about base x")
    pitch: float = Field(0.0, ge=-3.2, le=3.2, description="rad, about base y")
    yaw: float = Field(0.0, ge=-3.2, le=3.2, description="rad, about base z")

    @model_validator(mode="after")
    def _mount_needs_a_frame(self) -> "ImuMount":
        if not self.frame and any(v != 0.0 for v in (self.x, self.y, self.z, self.roll,
                                                      self.pitch, self.yaw)):
            raise ValueError("imu: a mount other than zero needs its own frame (imu.frame)")
        return self

    def quaternion(self) -> Tuple[float, float, float, float]:
        return quaternion_from_rpy(self.roll, self.pitch, self.yaw)


class MockChampConfig(StrictModel):
    """mock_champ_node settings (go1_champ_bridge/config/mock.yaml)."""

    mode: Literal["sim", "replay"] = Field("sim", description="simulate, or replay a bag")
    rate: float = Field(50.0, ge=5.0, le=500.0,
                        description="Hz, odom/raw, imu/data and ground_truth rate (sim mode)")
    joint_rate: float = Field(20.0, gt=0.0, le=200.0, description="Hz, joint_states rate")
    start_x: float = Field(0.0, description="m, true start x in map (unless start_from_task)")
    start_y: float = Field(0.0, description="m, true start y in map")
    start_yaw: float = Field(0.0, description="rad, true start heading in map")
    start_from_task: str = Field("", description="SPEC 3 task file to take the start from; '' = "
                                                 "use start_x/y/yaw")
    task_index: int = Field(0, ge=0, description="task in start_from_task")
    robot_index: int = Field(-1, ge=-1, le=1, description="0: robot 1, 1: robot 2 of that task; "
                             "-1 = the robot's place in team.yaml (robot)")
    map_file: str = Field("", description="task file whose map gives heights; '' = the "
                                          "start_from_task file's map, else flat z = 0")
    calibration_dir: str = Field("", description="calibration folder; '' = the shipped one")
    robot: str = Field("", description="calibration file name (<robot>.yaml); '' = the last "
                                       "component of the node's namespace")
    gait: bool = Field(True, description="joint_states oscillate while walking (else static)")
    silent_after: float = Field(-1.0, description="s after fault_clock's origin: stop odom/raw "
                                                  "and imu/data (fault tests); < 0 = never")
    pose_dropout_after: float = Field(-1.0, description="s after fault_clock's origin: stop "
                                                        "pose; < 0 = never")
    fault_clock: Literal["start", "moving"] = Field(
        "start", description="what silent_after and pose_dropout_after count from: the first "
                             "simulation step ('start') or the first nonzero command "
                             "('moving': a fault mid-transport however long start-up takes)")
    bag: str = Field("", description="replay mode: the bag file")
    replay_namespace: str = Field("", description="replay mode: the bag's robot namespace "
                                                  "(e.g. /go1_a); '' = this node's namespace")
    frames: FrameConfig = Field(default_factory=FrameConfig)
    imu: ImuMount = Field(default_factory=ImuMount)
    sim: SimConfig = Field(default_factory=SimConfig)


class SimPayloadConfig(StrictModel):
    """sim_payload_node settings (go1_champ_bridge/config/sim_payload.yaml)."""

    robots: List[str] = Field(["go1_a", "go1_b"], min_length=2, max_length=2,
                              description="robot 1 and robot 2 namespaces, relative to the "
                                          "parent of the node's namespace")
    rate: float = Field(20.0, gt=0.0, le=200.0, description="Hz, /sim/mount_distance rate")
    timeout: float = Field(0.5, gt=0.0, le=10.0,
                           description="s, a ground truth older than this: publish nothing")
    map_file: str = Field("", description="task file whose map gives heights; '' = the ground "
                                          "truths' z")
    calibration_dir: str = Field("", description="calibration folder (mount heights); '' = "
                                                 "the shipped one")
