"""Per-robot calibration and team (payload) configuration, parsed once and validated.

``calibration/<robot>.yaml`` describes one Go1 (velocity and acceleration limits, footprint,
mount height, step height); ``calibration/team.yaml`` the payload and the rules of SPEC
section 2. Each file is parsed into frozen pydantic models: an unknown or missing key, a wrong
type or an out-of-range value is a ``CalibrationError`` naming the file and the key.
"""

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_validator

from cqtd.config import StrictModel

#: The repository's calibration folder (the shipped defaults).
DEFAULT_CALIBRATION_DIR = os.path.abspath(
    os.path.join(os.path.dirname(__file__), "..", "..", "..", "..", "..", "calibration"))


class CalibrationError(ValueError):
    """A calibration or team file that is missing, malformed or out of range."""


class VelocityLimits(StrictModel):
    """Body-frame speed limits (SPEC section 2, Eqs. 6 and 12)."""

    v_x_max: float = Field(gt=0.0, le=3.0, description="m/s, |forward speed|")
    v_y_max: float = Field(gt=0.0, le=3.0, description="m/s, |lateral speed|")
    omega_max: float = Field(gt=0.0, le=6.0, description="rad/s, |yaw rate|")

    @model_validator(mode="after")
    def _anisotropic(self) -> "VelocityLimits":
        if self.v_y_max >= self.v_x_max:
            raise ValueError("v_y_max (%g) must be below v_x_max (%g): a quadruped walks faster "
                             "forward than sideways" % (self.v_y_max, self.v_x_max))
        return self


class AccelerationLimits(StrictModel):
    """Body-frame acceleration limits of the robot's velocity response."""

    a_x_max: float = Field(gt=0.0, le=20.0, description="m/s^2")
    a_y_max: float = Field(gt=0.0, le=20.0, description="m/s^2")
    alpha_max: float = Field(gt=0.0, le=40.0, description="rad/s^2")


class Footprint(StrictModel):
    """The robot's box, centred on base_footprint, long side along its heading."""

    length: float = Field(gt=0.0, le=2.0, description="m")
    width: float = Field(gt=0.0, le=2.0, description="m")


class AxisValues(StrictModel):
    """One number per body axis."""

    vx: float = Field(gt=0.0, le=3.0)
    vy: float = Field(gt=0.0, le=3.0)
    wz: float = Field(gt=0.0, le=3.0)


class FitRecord(StrictModel):
    """Where fitted values came from."""

    date: str
    bag: str
    method: str
    residual_rms: Optional[Dict[str, float]] = None


class Dynamics(StrictModel):
    """The robot's response to commands, fitted from a calibration run (``cqtd calibrate``)."""

    time_constant: float = Field(gt=0.0, le=5.0, description="s, first-order lag from the "
                                                             "command to the legs' velocity")
    velocity_scale: AxisValues = Field(description="measured motion / leg velocity, per axis")
    yaw_rate_bias: Optional[float] = Field(None, ge=-0.5, le=0.5,
                                           description="rad/s, the IMU's yaw rate at rest")
    fitted: Optional[FitRecord] = None


class RobotCalibration(StrictModel):
    """One robot's calibration file."""

    name: str = Field(min_length=1)
    velocity_limits: VelocityLimits
    acceleration_limits: AccelerationLimits
    footprint: Footprint
    mount_height: float = Field(gt=0.0, le=2.0, description="m, ball joint above base_footprint")
    step_height: float = Field(gt=0.0, le=1.0, description="m, traversable height difference")
    dynamics: Optional[Dynamics] = Field(None, description="optional: written by cqtd calibrate")


class Payload(StrictModel):
    """The rigid payload and the team's kinematic rules."""

    mount_distance: float = Field(gt=0.0, le=10.0, description="m, D")
    overhang: float = Field(ge=0.0, le=2.0, description="m, box length past each mount")
    width: float = Field(gt=0.0, le=3.0, description="m")
    thickness: float = Field(gt=0.0, le=1.0, description="m")
    clearance: float = Field(ge=0.0, le=1.0, description="m, required gap under the payload")
    distance_tolerance: float = Field(gt=0.0, le=0.5, description="m, | |m_a - m_b| - D |")
    max_pitch_deg: float = Field(gt=0.0, lt=90.0, description="deg")
    max_relative_yaw_deg: Optional[float] = Field(default=None, gt=0.0, le=180.0,
                                                  description="deg, ball-joint yaw limit")


class TeamConfig(StrictModel):
    """calibration/team.yaml."""

    robots: List[str] = Field(min_length=2, max_length=2,
                              description="robot 1 and robot 2, each with <name>.yaml")
    payload: Payload


def _load_yaml(path: str) -> Dict[str, Any]:
    if not os.path.isfile(path):
        raise CalibrationError("%s: no such calibration file" % path)
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except yaml.YAMLError as err:
        raise CalibrationError("%s: not valid YAML (%s)"
                               % (path, " ".join(str(err).split()))) from err
    if not isinstance(data, dict):
        raise CalibrationError("%s: expected a mapping of keys at the top level" % path)
    return data


def _parse(model: Any, path: str) -> Any:
    data = _load_yaml(path)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        key = ".".join(str(p) for p in first["loc"]) or "(top level)"
        msg = first["msg"]
        if first["type"] == "missing":
            msg = "missing key"
        elif first["type"] == "extra_forbidden":
            msg = "unknown key"
        raise CalibrationError("%s: key '%s': %s" % (path, key, msg)) from err


def load_robot_calibration(path: str) -> RobotCalibration:
    """Parse and validate one ``calibration/<robot>.yaml``."""
    return _parse(RobotCalibration, path)


def load_team_config(path: str) -> TeamConfig:
    """Parse and validate ``calibration/team.yaml``."""
    return _parse(TeamConfig, path)


@dataclass(frozen=True)
class TeamRobot:
    """One robot of the team: its index (0: robot 1, 1: robot 2), name and calibration."""

    index: int
    name: str
    calibration: RobotCalibration
    calibration_dir: str


def team_robot(calibration_dir: str, robot: str) -> TeamRobot:
    """The one way every node finds its robot: ``<calibration_dir>/<robot>.yaml``, and its
    index from the order of ``team.yaml``'s ``robots`` ('' = the shipped folder). A robot the
    team does not list is a ``CalibrationError``."""
    folder = calibration_dir or DEFAULT_CALIBRATION_DIR
    team = load_team_config(os.path.join(folder, "team.yaml"))
    if robot not in team.robots:
        raise CalibrationError("%s: robot %r is not in the team (robots: %s)"
                               % (os.path.join(folder, "team.yaml"), robot, team.robots))
    path = os.path.join(folder, robot + ".yaml")
    cal = load_robot_calibration(path)
    if cal.name != robot:
        raise CalibrationError("%s: key 'name': is %r but team.yaml lists it as %r"
                               % (path, cal.name, robot))
    return TeamRobot(team.robots.index(robot), robot, cal, folder)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class TeamGeometry:
    """Everything the team model needs, as plain numbers (SI units).

    Per-robot arrays have shape [2] (robot 1, robot 2) or [2, 3] for the velocity limits
    (v_x_max m/s, v_y_max m/s, omega_max rad/s).
    """

    robot_names: Tuple[str, str]
    footprint_length: np.ndarray
    footprint_width: np.ndarray
    mount_height: np.ndarray
    step_height: np.ndarray
    velocity_limits: np.ndarray
    mount_distance: float
    overhang: float
    payload_width: float
    payload_thickness: float
    clearance: float
    distance_tolerance: float
    max_pitch: float
    max_relative_yaw: Optional[float]

    @classmethod
    def from_config(cls, team: TeamConfig, robots: Tuple[RobotCalibration, RobotCalibration]
                    ) -> "TeamGeometry":
        p = team.payload
        return cls(
            robot_names=(robots[0].name, robots[1].name),
            footprint_length=np.array([r.footprint.length for r in robots]),
            footprint_width=np.array([r.footprint.width for r in robots]),
            mount_height=np.array([r.mount_height for r in robots]),
            step_height=np.array([r.step_height for r in robots]),
            velocity_limits=np.array([[r.velocity_limits.v_x_max, r.velocity_limits.v_y_max,
                                       r.velocity_limits.omega_max] for r in robots]),
            mount_distance=p.mount_distance, overhang=p.overhang, payload_width=p.width,
            payload_thickness=p.thickness, clearance=p.clearance,
            distance_tolerance=p.distance_tolerance, max_pitch=math.radians(p.max_pitch_deg),
            max_relative_yaw=(None if p.max_relative_yaw_deg is None
                              else math.radians(p.max_relative_yaw_deg)))

    @classmethod
    def load(cls, calibration_dir: str = DEFAULT_CALIBRATION_DIR,
             team_file: str = "team.yaml") -> "TeamGeometry":
        """Load ``team.yaml`` and the two robot files it names from ``calibration_dir``."""
        team = load_team_config(os.path.join(calibration_dir, team_file))
        robots = tuple(load_robot_calibration(os.path.join(calibration_dir, name + ".yaml"))
                       for name in team.robots)
        for name, robot in zip(team.robots, robots):
            if robot.name != name:
                raise CalibrationError("%s: key 'name': is %r but team.yaml lists it as %r"
                                       % (os.path.join(calibration_dir, name + ".yaml"),
                                          robot.name, name))
        return cls.from_config(team, robots)  # type: ignore[arg-type]

    @property
    def max_speed(self) -> float:
        """The fastest either robot moves in any direction, m/s (for admissible heuristics)."""
        return float(np.min(self.velocity_limits[:, 0]))

    def widened(self, margin_m: float) -> "TeamGeometry":
        """This team with robot footprints and the payload ``margin_m`` longer and wider
        (``margin_m`` / 2 on each side): a plan valid for it keeps that room for tracking
        error. The mounts, heights and limits are unchanged."""
        if not margin_m >= 0.0:
            raise ValueError("margin_m must be >= 0, got %r" % (margin_m,))
        return dataclasses.replace(self, footprint_length=self.footprint_length + margin_m,
                                   footprint_width=self.footprint_width + margin_m,
                                   payload_width=self.payload_width + margin_m)


def default_geometry() -> TeamGeometry:
    """The shipped team: ``calibration/team.yaml``, ``go1_a.yaml``, ``go1_b.yaml``."""
    return TeamGeometry.load(DEFAULT_CALIBRATION_DIR)
