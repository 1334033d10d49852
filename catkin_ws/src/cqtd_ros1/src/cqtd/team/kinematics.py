"""Team kinematics (SPEC section 2; paper Eqs. 2-3, 10-11), vectorised over N states.

A team state is given by the robots' planar poses: ``robots_xy`` [N, 2, 2] (robot, (x, y)), m,
and ``robot_yaw`` [N, 2], rad. Everything else follows from the map (the closed chain: both
robots stand on the terrain, the payload hangs between the ball joints on their backs):

* robot height z_r = bilinear elevation at the robot's centre;
* mount m_i = (x_i, y_i, z_ri + h_m);
* payload centre = (m_a + m_b) / 2, yaw psi = heading of m_b - m_a, pitch = atan2(z_b - z_a, |xy|).
"""

from dataclasses import dataclass
from typing import Tuple

import numpy as np

from cqtd.calibration import TeamGeometry
from cqtd.terrain.elevation_map import ElevationMap


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class TeamPose:
    """The full 3-D team configuration of N states (all arrays lead with N).

    Attributes:
        robots_xy: [N, 2, 2] robots' (x, y), m.
        robot_yaw: [N, 2] robots' headings, rad.
        robot_z: [N, 2] robots' heights on the terrain, m (NaN off the map / unknown).
        mounts: [N, 2, 3] ball-joint positions m_a, m_b, m.
        payload: [N, 5] payload (x, y, z, yaw, pitch), m and rad.
        mount_distance: [N] |m_a - m_b|, m.
    """

    robots_xy: np.ndarray
    robot_yaw: np.ndarray
    robot_z: np.ndarray
    mounts: np.ndarray
    payload: np.ndarray
    mount_distance: np.ndarray


def mounts_from_payload(center_xy: np.ndarray, yaw: np.ndarray, span: np.ndarray
                        ) -> np.ndarray:
    """Robots' planar positions [N, 2, 2] for payload centres [N, 2] (m), yaws [N] (rad).

    ``span`` [N] (m) is the planar mount-to-mount distance; robot 1 sits at
    centre - span/2 * (cos psi, sin psi), robot 2 at centre + span/2 * (cos psi, sin psi).
    """
    center_xy = np.asarray(center_xy, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    half = 0.5 * np.broadcast_to(np.asarray(span, dtype=np.float64), yaw.shape)
    u = np.stack([np.cos(yaw), np.sin(yaw)], axis=1) * half[:, None]
    return np.stack([center_xy - u, center_xy + u], axis=1)


def team_pose(emap: ElevationMap, geom: TeamGeometry, robots_xy: np.ndarray,
              robot_yaw: np.ndarray) -> TeamPose:
    """The closed-chain 3-D configuration of N team states on the map."""
    robots_xy = np.asarray(robots_xy, dtype=np.float64).reshape(-1, 2, 2)
    robot_yaw = np.asarray(robot_yaw, dtype=np.float64).reshape(-1, 2)
    z = emap.height_at(robots_xy[..., 0], robots_xy[..., 1])
    mounts = np.concatenate([robots_xy, (z + geom.mount_height[None, :])[..., None]], axis=2)
    d = mounts[:, 1] - mounts[:, 0]
    planar = np.hypot(d[:, 0], d[:, 1])
    center = 0.5 * (mounts[:, 0] + mounts[:, 1])
    yaw = np.arctan2(d[:, 1], d[:, 0])
    pitch = np.arctan2(d[:, 2], planar)
    payload = np.stack([center[:, 0], center[:, 1], center[:, 2], yaw, pitch], axis=1)
    return TeamPose(robots_xy, robot_yaw, z, mounts, payload, np.linalg.norm(d, axis=1))


def closed_chain_robots(emap: ElevationMap, geom: TeamGeometry, center_xy: np.ndarray,
                        yaw: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Robots' positions [N, 2, 2] that hold the payload at ``center_xy`` [N, 2], ``yaw`` [N].

    The planar span s solves s^2 + (z_b(s) - z_a(s))^2 = D^2 (the 3-D mount distance is D on a
    slope) by fixed-point iteration from s = D. Where heights are unknown, s = D.
    """
    center_xy = np.asarray(center_xy, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    D = geom.mount_distance
    span = np.full(yaw.shape, D)
    for _ in range(iterations):
        xy = mounts_from_payload(center_xy, yaw, span)
        z = emap.height_at(xy[..., 0], xy[..., 1]) + geom.mount_height[None, :]
        dz = z[:, 1] - z[:, 0]
        new = np.sqrt(np.clip(D * D - dz * dz, 0.25 * D * D, None))
        span = np.where(np.isfinite(new), new, D)
    return mounts_from_payload(center_xy, yaw, span)


def robots_from_payload_pose(emap: ElevationMap, geom: TeamGeometry,
                             pose: Tuple[float, float, float]) -> np.ndarray:
    """Robots' (x, y) [2, 2] for one payload (x, y, psi) (m, m, rad) on the map."""
    return closed_chain_robots(emap, geom, np.array([pose[:2]]), np.array([pose[2]]))[0]
