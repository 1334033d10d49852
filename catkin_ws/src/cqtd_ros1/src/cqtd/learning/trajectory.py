"""The trajectory representation the diffusion model works in (paper section III, S = [s^1..s^L]).

A team trajectory is an array ``[L, C]`` of L states over the channels of ``Channel``: the
payload centre (x, y) (m), the payload yaw psi and both robots' headings, each angle as a unit
vector (cos, sin) so that the representation has no 2-pi wrap. The robots' positions are *not*
channels: they follow from the payload pose (Eq. 2 / 10, f: b_p -> (x_r1, x_r2)): robot 1 at
centre - s/2 (cos psi, sin psi), robot 2 at centre + s/2 (cos psi, sin psi), with the planar span
s = D on flat ground, or the closed-chain span on the map (Eq. 3 / 11, both robots on the
terrain: ``team.kinematics.closed_chain_robots``). So every decoded state keeps the mount
distance D by construction, whatever the model outputs; the headings are free (ball joints).

Conversions:

* ``resample_plan(plan, L)``: L states uniform in time over a ``Plan``, interpolated as the
  checker does (SPEC 5.1: robots' xy linear between states, headings along the shorter arc).
* ``plan_to_channels(plan, L)``: the above, converted to channels (centre = mean of the robots'
  xy, psi = heading from robot 1 to robot 2). Inside a segment that turns the payload, SPEC 5.1's
  linear robot motion shortens the robots' chord below D by D (1 - cos(dpsi / 2)); the channels
  keep the centre and psi, and decoding restores the exact span.
* ``channels_to_states(arr, geom, emap=None)``: channels back to robots' (x, y) and headings.
* ``local_frame(start, goal)``: the task frame the model sees (see ``LocalFrame``).
* ``height_window(emap, frame, window_m, cells, fill)``: the height-map condition H, sampled on a
  square grid of that frame.
* ``mirror_samples(samples, channel_names)``: training samples reflected across the task
  frame's y axis, the robots' roles swapped (an augmentation: the same start, another task);
  ``mirror_traj(traj, channel_names)`` the trajectories alone.
"""

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from cqtd.angles import angle_diff, wrap_angle
from cqtd.calibration import TeamGeometry
from cqtd.planning.base import Plan
from cqtd.team.kinematics import closed_chain_robots, mounts_from_payload
from cqtd.terrain.elevation_map import ElevationMap


class Channel(IntEnum):
    """The channel layout of one trajectory state (the last axis of an ``[L, C]`` array)."""

    X = 0          # payload centre x, m
    Y = 1          # payload centre y, m
    COS_PSI = 2    # payload yaw psi (robot 1's mount -> robot 2's), as a unit vector
    SIN_PSI = 3
    COS_H1 = 4     # robot 1's heading, as a unit vector
    SIN_H1 = 5
    COS_H2 = 6     # robot 2's heading, as a unit vector
    SIN_H2 = 7


#: Number of channels C.
N_CHANNELS = len(Channel)
#: The channel names in order (for manifests and checkpoint configs).
CHANNEL_NAMES = tuple(c.name.lower() for c in Channel)
#: (cos, sin) channel pairs of the three angles psi, h1, h2.
_ANGLE_PAIRS = ((Channel.COS_PSI, Channel.SIN_PSI), (Channel.COS_H1, Channel.SIN_H1),
                (Channel.COS_H2, Channel.SIN_H2))


def resample_plan(plan: Plan, horizon: int) -> Plan:
    """``horizon`` states at times uniform over [0, plan.duration] (SPEC 5.1 interpolation).

    Robots' xy move linearly between the plan's states, headings along the shorter arc. A plan
    of one state (or of zero duration) gives ``horizon`` copies of its first state.
    """
    if horizon < 2:
        raise ValueError("horizon must be at least 2 states, got %d" % horizon)
    t = np.asarray(plan.times, dtype=np.float64)
    xy = np.asarray(plan.robots_xy, dtype=np.float64)
    yaw = np.asarray(plan.robot_yaw, dtype=np.float64)
    if len(t) == 0:
        raise ValueError("cannot resample a plan with no states")
    tq = np.linspace(0.0, float(t[-1]), horizon)
    if len(t) == 1 or t[-1] <= 0.0:
        return Plan(tq, np.repeat(xy[:1], horizon, axis=0), np.repeat(yaw[:1], horizon, axis=0))
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    u = np.clip((tq - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0)
    rxy = xy[k] + u[:, None, None] * (xy[k + 1] - xy[k])
    ryaw = wrap_angle(yaw[k] + u[:, None] * angle_diff(yaw[k + 1], yaw[k]))
    return Plan(tq, rxy, ryaw)


def states_to_channels(robots_xy: np.ndarray, robot_yaw: np.ndarray) -> np.ndarray:
    """Channels float64 [L, C] of team states (robots' xy [L, 2, 2] m, headings [L, 2] rad)."""
    robots_xy = np.asarray(robots_xy, dtype=np.float64).reshape(-1, 2, 2)
    robot_yaw = np.asarray(robot_yaw, dtype=np.float64).reshape(-1, 2)
    center = robots_xy.mean(axis=1)
    d = robots_xy[:, 1] - robots_xy[:, 0]
    psi = np.arctan2(d[:, 1], d[:, 0])
    out = np.empty((len(center), N_CHANNELS))
    out[:, Channel.X] = center[:, 0]
    out[:, Channel.Y] = center[:, 1]
    for (c, s), a in zip(_ANGLE_PAIRS, (psi, robot_yaw[:, 0], robot_yaw[:, 1])):
        out[:, c] = np.cos(a)
        out[:, s] = np.sin(a)
    return out


def plan_to_channels(plan: Plan, horizon: int) -> np.ndarray:
    """``plan`` resampled uniformly in time to ``horizon`` states, as float32 [L, C] channels
    in the plan's own frame (convert with ``LocalFrame.plan_to_local`` first for the model)."""
    r = resample_plan(plan, horizon)
    return states_to_channels(r.robots_xy, r.robot_yaw).astype(np.float32)


def channel_angles(arr: np.ndarray) -> np.ndarray:
    """The angles (psi, h1, h2) [..., L, 3] (rad) of channels [..., L, C]; each (cos, sin) pair
    is normalised by atan2 (a zero vector gives 0)."""
    arr = np.asarray(arr, dtype=np.float64)
    return np.stack([np.arctan2(arr[..., s], arr[..., c]) for c, s in _ANGLE_PAIRS], axis=-1)


def channels_to_states(arr: np.ndarray, geom: TeamGeometry, emap: Optional[ElevationMap] = None
                       ) -> Tuple[np.ndarray, np.ndarray]:
    """Robots' (x, y) [L, 2, 2] (m) and headings [L, 2] (rad) of channels [L, C].

    Robots stand at centre -+ s/2 (cos psi, sin psi) (Eq. 2): s = D without a map (planar
    case: the mount distance is exactly D), or the closed-chain span on ``emap`` (Eq. 3: both
    robots on the terrain, 3-D mount distance D). ``arr`` must be in ``emap``'s frame when one
    is given (``LocalFrame.to_map``).
    """
    arr = np.asarray(arr, dtype=np.float64).reshape(-1, N_CHANNELS)
    ang = channel_angles(arr)
    center = arr[:, [Channel.X, Channel.Y]]
    if emap is None:
        robots = mounts_from_payload(center, ang[:, 0], geom.mount_distance)
    else:
        robots = closed_chain_robots(emap, geom, center, ang[:, 0])
    return robots, wrap_angle(ang[:, 1:])


@dataclass(frozen=True)
class LocalFrame:
    """The task frame of one sample: origin at the start payload centre, x axis along the start
    payload yaw psi0 (robot 1's mount -> robot 2's), y axis to its left (z up, REP 103).

    In it the start payload pose is (0, 0, 0) and, for a generated task (robots side-by-side,
    facing the goal within +-10 deg), the goal lies roughly along +y; every angle channel is
    the map-frame angle minus psi0. ``to_local`` / ``to_map`` convert channel arrays, the
    ``pose_*`` methods (x, y, yaw) poses (a NaN yaw stays NaN).

    Attributes:
        origin: map-frame payload start (x, y, psi0), m and rad.
        goal: map-frame goal (x, y, psi) (psi NaN = any yaw).
    """

    origin: Tuple[float, float, float]
    goal: Tuple[float, float, float]

    @property
    def _rot(self) -> Tuple[float, float]:
        return math.cos(self.origin[2]), math.sin(self.origin[2])

    def xy_to_local(self, xy: np.ndarray) -> np.ndarray:
        c, s = self._rot
        d = np.asarray(xy, dtype=np.float64) - np.array(self.origin[:2])
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)

    def xy_to_map(self, xy: np.ndarray) -> np.ndarray:
        c, s = self._rot
        q = np.asarray(xy, dtype=np.float64)
        return np.stack([self.origin[0] + c * q[..., 0] - s * q[..., 1],
                         self.origin[1] + s * q[..., 0] + c * q[..., 1]], axis=-1)

    def pose_to_local(self, pose: Sequence[float]) -> np.ndarray:
        p = np.asarray(pose, dtype=np.float64)
        return np.concatenate([self.xy_to_local(p[:2]), wrap_angle(p[2:3] - self.origin[2])])

    def pose_to_map(self, pose: Sequence[float]) -> np.ndarray:
        p = np.asarray(pose, dtype=np.float64)
        return np.concatenate([self.xy_to_map(p[:2]), wrap_angle(p[2:3] + self.origin[2])])

    @property
    def goal_local(self) -> np.ndarray:
        """The goal (x, y, psi) in this frame, float64 [3] (psi NaN = any yaw)."""
        return self.pose_to_local(self.goal)

    def _rotate_channels(self, arr: np.ndarray, xy_fn, dyaw: float) -> np.ndarray:
        arr = np.asarray(arr, dtype=np.float64)
        out = np.empty_like(arr)
        out[..., [Channel.X, Channel.Y]] = xy_fn(arr[..., [Channel.X, Channel.Y]])
        c, s = math.cos(dyaw), math.sin(dyaw)
        for ci, si in _ANGLE_PAIRS:
            out[..., ci] = c * arr[..., ci] - s * arr[..., si]
            out[..., si] = s * arr[..., ci] + c * arr[..., si]
        return out

    def to_local(self, arr: np.ndarray) -> np.ndarray:
        """Map-frame channels [..., C] -> this frame (float64)."""
        return self._rotate_channels(arr, self.xy_to_local, -self.origin[2])

    def to_map(self, arr: np.ndarray) -> np.ndarray:
        """Channels [..., C] in this frame -> the map frame (float64)."""
        return self._rotate_channels(arr, self.xy_to_map, self.origin[2])

    def plan_to_local(self, plan: Plan) -> Plan:
        """The plan with its robots' xy and headings expressed in this frame."""
        return Plan(np.asarray(plan.times, dtype=np.float64), self.xy_to_local(plan.robots_xy),
                    wrap_angle(np.asarray(plan.robot_yaw, dtype=np.float64) - self.origin[2]))


def local_frame(start: Sequence[float], goal: Sequence[float]) -> LocalFrame:
    """The task frame of a task's payload ``start`` and ``goal`` (x, y, psi) (see ``LocalFrame``)."""
    return LocalFrame(tuple(float(v) for v in start[:3]),  # type: ignore[arg-type]
                      tuple(float(v) for v in goal[:3]))  # type: ignore[arg-type]


def window_cell_centers(frame: LocalFrame, window_m: float, cells: int) -> np.ndarray:
    """Map-frame (x, y) [cells, cells, 2] of the height window's cell centres.

    The window is a square of side ``window_m`` (m) in the task frame, axis-aligned with it and
    centred on the start-goal midpoint; ``[i, j]`` is the cell at local
    (c_x + (j - (cells - 1) / 2) r, c_y + (i - (cells - 1) / 2) r), r = window_m / cells, so rows
    run along local +y and columns along local +x (the layout of ``ElevationMap.elevation``).
    """
    res = float(window_m) / int(cells)
    mid = 0.5 * frame.goal_local[:2]
    off = (np.arange(cells) - 0.5 * (cells - 1)) * res
    gx, gy = np.meshgrid(mid[0] + off, mid[1] + off)
    return frame.xy_to_map(np.stack([gx, gy], axis=-1))


def start_reference_z(emap: ElevationMap, geom: TeamGeometry, frame: LocalFrame) -> float:
    """z_ref of a task: the mean terrain height under both robots at the start (the closed
    chain at the frame's origin pose); NaN where unknown. Heights in H are relative to it."""
    robots = closed_chain_robots(emap, geom, np.array([frame.origin[:2]]),
                                 np.array([frame.origin[2]]))[0]
    return float(np.mean(emap.height_at(robots[:, 0], robots[:, 1])))


def height_window(emap: ElevationMap, frame: LocalFrame, window_m: float, cells: int,
                  unknown_fill_m: float, reference_z: float) -> np.ndarray:
    """The height-map condition H: float32 [2, cells, cells] on the task frame's window.

    Channel 0: bilinear terrain height (``ElevationMap.height_at``) minus ``reference_z`` (m),
    with ``unknown_fill_m`` where the map is unknown (NaN) or the window leaves the map.
    Channel 1: 1.0 where the height is unknown or off the map, else 0.0.
    See ``window_cell_centers`` for the layout.
    """
    p = window_cell_centers(frame, window_m, cells)
    h = emap.height_at(p[..., 0], p[..., 1]) - float(reference_z)
    unknown = ~np.isfinite(h)
    return np.stack([np.where(unknown, float(unknown_fill_m), h),
                     unknown.astype(np.float64)]).astype(np.float32)


#: How ``mirror_samples`` maps each channel: (source channel, sign).
_MIRRORED = {"x": ("x", -1.0), "y": ("y", 1.0), "cos_psi": ("cos_psi", 1.0),
             "sin_psi": ("sin_psi", -1.0), "cos_h1": ("cos_h2", -1.0), "sin_h1": ("sin_h2", 1.0),
             "cos_h2": ("cos_h1", -1.0), "sin_h2": ("sin_h1", 1.0)}


def mirror_traj(traj: np.ndarray, channel_names: Sequence[str]) -> np.ndarray:
    """(..., C) raw trajectories reflected as ``mirror_samples`` reflects them.

    Raises:
        ValueError: a channel this reflection does not know.
    """
    unknown = [n for n in channel_names if n not in _MIRRORED]
    missing = [n for n in channel_names if _MIRRORED.get(n, (n,))[0] not in channel_names]
    if unknown or missing:
        raise ValueError("cannot mirror channels %s (unknown: %s, without their pair: %s)"
                         % (list(channel_names), unknown, missing))
    index = {n: i for i, n in enumerate(channel_names)}
    traj = np.asarray(traj)
    out = np.empty_like(traj)
    for name, i in index.items():
        src, sign = _MIRRORED[name]
        out[..., i] = sign * traj[..., index[src]]
    return out


def mirror_samples(samples: Dict[str, np.ndarray], channel_names: Sequence[str]
                   ) -> Dict[str, np.ndarray]:
    """Training samples {"height" [N, M, W, W], "start" [N, 3], "goal" [N, 4], "traj" [N, L, C]}
    reflected across the task frame's y axis (x -> -x) with the robots' roles swapped.

    The reflection takes robot 1's mount to where robot 2's was and back, so with the roles
    swapped the payload yaw psi (robot 1 -> robot 2) becomes -psi and each heading theta the
    other robot's pi - theta. The start (origin, psi = 0, both robots facing +y) maps onto
    itself: a mirrored sample is another task of the same kind, its expert trajectory the
    mirror of the original's (SPEC 2's team is left-right symmetric). The height window is
    centred on the start-goal midpoint with cells symmetric about it, so it mirrors by
    reversing its columns (local x). Goals: (x, y, psi, has_yaw) -> (-x, y, -psi, has_yaw).

    Raises:
        ValueError: a channel this reflection does not know.
    """
    out_traj = mirror_traj(samples["traj"], channel_names)
    pose_sign = np.array([-1.0, 1.0, -1.0], dtype=np.float32)
    goal = np.array(samples["goal"], copy=True)
    goal[:, :3] *= pose_sign
    return {"height": np.ascontiguousarray(np.asarray(samples["height"])[..., ::-1]),
            "start": np.asarray(samples["start"]) * pose_sign, "goal": goal, "traj": out_traj}
