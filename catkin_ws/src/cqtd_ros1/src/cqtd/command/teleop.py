"""Team teleoperation: the payload's twist -> both robots' body-frame commands, and the keyboard.

The operator drives the *payload* (``/team/teleop/cmd_vel``): ``v_n`` along its travel normal
(psi + pi/2), ``v_a`` along its axis (psi, from robot 1's mount to robot 2's), ``omega`` about
its centre (m/s, m/s, rad/s). With the payload rigid, each mount moves as a point of one rigid
body: ``v_i = v_c + omega x r_i`` (r_i from the centre to robot i), expressed in robot i's body
frame, and each robot turns at ``omega``. One common factor scales the whole team twist into
both robots' limits, so the motion stays rigid (scaling a rigid twist keeps it rigid).
Time is an argument; nothing here reads a clock.
"""

import math
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple

import numpy as np
from pydantic import Field

from cqtd.config import StrictModel

Pose2 = Tuple[float, float, float]
Twist3 = Tuple[float, float, float]


def team_twist_to_robot_twists(payload_twist: Sequence[float], robot_poses: Sequence[Pose2],
                               limits: np.ndarray) -> np.ndarray:
    """Both robots' body-frame commands [2, 3] (v_x m/s, v_y m/s, omega rad/s) for a payload twist.

    Args:
        payload_twist: (v_n, v_a, omega): m/s along psi + pi/2, m/s along psi, rad/s about the
            payload centre; psi = heading from robot 1 to robot 2 (from ``robot_poses``).
        robot_poses: robot 1's and robot 2's (x, y, yaw), m, m, rad, map frame; the mounts sit
            at the robots' (x, y).
        limits: [2, 3] per robot (v_x_max, v_y_max, omega_max).

    All six commands are divided by one factor >= 1 so that each stays within its limit.
    """
    vn, va, omega = (float(v) for v in payload_twist)
    p = np.asarray(robot_poses, dtype=np.float64).reshape(2, 3)
    limits = np.asarray(limits, dtype=np.float64).reshape(2, 3)
    d = p[1, :2] - p[0, :2]
    psi = math.atan2(d[1], d[0])
    axis = np.array([math.cos(psi), math.sin(psi)])
    normal = np.array([-axis[1], axis[0]])
    v_c = vn * normal + va * axis
    centre = 0.5 * (p[0, :2] + p[1, :2])
    out = np.empty((2, 3))
    for i in range(2):
        r = p[i, :2] - centre
        v = v_c + omega * np.array([-r[1], r[0]])          # omega z x r
        c, s = math.cos(p[i, 2]), math.sin(p[i, 2])
        out[i] = (c * v[0] + s * v[1], -s * v[0] + c * v[1], omega)  # map -> body frame
    ratio = float(np.max(np.abs(out) / limits))
    return out / max(ratio, 1.0)


# --------------------------------------------------------------- team teleop gating
class TeamTeleopConfig(StrictModel):
    """team_teleop_node's private params (config/teleop.yaml, section team_teleop)."""

    renamed_keys: ClassVar[Dict[str, str]] = {"pose_timeout": "pose_stale_s"}

    robots: List[str] = Field(["go1_a", "go1_b"], min_length=2, max_length=2,
                              description="robot 1 and robot 2 namespaces")
    rate: float = Field(20.0, ge=5.0, le=200.0, description="Hz, per-robot output rate")
    input_timeout: float = Field(0.3, gt=0.0, le=10.0,
                                 description="s, lifetime of the input heartbeat and command")
    pose_stale_s: float = Field(0.5, gt=0.0, le=10.0,
                                description="s, a fused pose older than this is too old to drive "
                                            "on: zero commands")
    calibration_dir: str = Field("", description="folder with team.yaml; '' = shipped calibration")


class TeamTeleop:
    """Gates the team command on its heartbeat and poses; ``update`` gives what to send.

    Args:
        config: timeouts.
        limits: [2, 3] both robots' (v_x_max, v_y_max, omega_max).
    """

    def __init__(self, config: TeamTeleopConfig, limits: np.ndarray) -> None:
        self.config = config
        self.limits = np.asarray(limits, dtype=np.float64).reshape(2, 3)
        self._cmd: Optional[Tuple[float, Twist3]] = None
        self._enable: Optional[Tuple[float, bool]] = None
        self._poses: List[Optional[Tuple[float, Pose2]]] = [None, None]
        self.rejected = 0

    def offer(self, now: float, twist: Sequence[float]) -> bool:
        t = tuple(float(v) for v in twist)
        if len(t) != 3 or not all(math.isfinite(v) for v in t):
            self.rejected += 1
            return False
        self._cmd = (now, t)  # type: ignore[assignment]
        return True

    def enable_heartbeat(self, now: float, enabled: bool) -> None:
        self._enable = (now, bool(enabled))

    def pose(self, robot: int, stamp: float, pose: Sequence[float]) -> bool:
        """Robot ``robot``'s (0 or 1) fused pose; False (dropped) if non-finite or out of order."""
        p = tuple(float(v) for v in pose)
        if len(p) != 3 or not all(math.isfinite(v) for v in p) or not math.isfinite(stamp):
            self.rejected += 1
            return False
        last = self._poses[robot]
        if last is not None and stamp < last[0]:
            self.rejected += 1
            return False
        self._poses[robot] = (stamp, p)  # type: ignore[assignment]
        return True

    def alive(self, now: float) -> bool:
        """The operator's heartbeat is alive (enabled and fresh)."""
        e = self._enable
        return e is not None and e[1] and now - e[0] <= self.config.input_timeout

    def update(self, now: float) -> Tuple[bool, np.ndarray]:
        """(heartbeat alive, commands [2, 3]); zero while the command or a pose is stale."""
        zero = np.zeros((2, 3))
        if not self.alive(now):
            return False, zero
        cmd = self._cmd
        if cmd is None or now - cmd[0] > self.config.input_timeout:
            return True, zero
        poses = []
        for p in self._poses:
            if p is None or now - p[0] > self.config.pose_stale_s:
                return True, zero
            poses.append(p[1])
        return True, team_twist_to_robot_twists(cmd[1], poses, self.limits)


# --------------------------------------------------------------------- keyboard
class KeyboardConfig(StrictModel):
    """teleop_keyboard's private params (config/teleop.yaml, section teleop_keyboard)."""

    speed_normal: float = Field(0.2, gt=0.0, le=3.0, description="m/s, w/s: along the normal")
    speed_axis: float = Field(0.1, gt=0.0, le=3.0, description="m/s, a/d: along the axis")
    yaw_rate: float = Field(0.2, gt=0.0, le=6.0, description="rad/s, q/e")
    key_timeout: float = Field(0.6, gt=0.0, le=5.0,
                               description="s, a key counts as held this long after it arrives")
    rate: float = Field(10.0, ge=5.0, le=100.0, description="Hz, command and heartbeat rate")


#: Key -> payload twist direction (v_n, v_a, omega) in units of the configured speeds.
#: The team faces the normal (psi + pi/2), so robot 2 (+axis) is on its right: d = +axis.
KEY_DIRECTIONS: Dict[str, Tuple[int, int, int]] = {
    "w": (1, 0, 0), "s": (-1, 0, 0),
    "a": (0, -1, 0), "d": (0, 1, 0),
    "q": (0, 0, 1), "e": (0, 0, -1),
}
KEY_STOP = " "
KEY_QUIT = "\x03"   # Ctrl-C in raw mode


def key_to_payload_twist(key: str, config: KeyboardConfig) -> Optional[Twist3]:
    """The payload twist (v_n, v_a, omega) of one key; zero for space; None for other keys."""
    if key == KEY_STOP:
        return (0.0, 0.0, 0.0)
    d = KEY_DIRECTIONS.get(key.lower()) if len(key) == 1 else None
    if d is None:
        return None
    return (d[0] * config.speed_normal, d[1] * config.speed_axis, d[2] * config.yaw_rate)


class KeyTeleop:
    """The keyboard's state: the last key's twist while it counts as held.

    ``press`` takes each key as it arrives; ``command`` gives the twist to publish (with the
    heartbeat) or None once no key has arrived for ``key_timeout`` (release: publish zero and
    enable False). Space stops and releases at once.
    """

    def __init__(self, config: KeyboardConfig) -> None:
        self.config = config
        self._last: Optional[Tuple[float, Twist3]] = None
        self.quit = False

    def press(self, now: float, key: str) -> None:
        if key == KEY_QUIT:
            self.quit = True
            self._last = None
            return
        if key == KEY_STOP:
            self._last = None
            return
        twist = key_to_payload_twist(key, self.config)
        if twist is not None:
            self._last = (now, twist)

    def command(self, now: float) -> Optional[Twist3]:
        last = self._last
        if last is None or now - last[0] > self.config.key_timeout:
            return None
        return last[1]
