"""cqtd.team.kinematics: payload pose <-> robots, the closed chain on slopes, mount heights."""

import math

import numpy as np
import pytest

from cqtd.angles import angle_diff
from cqtd.team.kinematics import (closed_chain_robots, mounts_from_payload,
                                  robots_from_payload_pose, team_pose)

from team_maps import build_map

D = 1.2
H_M = 0.42


@pytest.fixture
def rng():
    return np.random.default_rng(3)


def test_mounts_from_payload_places_robot_1_behind_robot_2():
    xy = mounts_from_payload(np.array([[1.0, 2.0]]), np.array([0.0]), D)
    np.testing.assert_allclose(xy[0], [[0.4, 2.0], [1.6, 2.0]])
    xy = mounts_from_payload(np.array([[1.0, 2.0]]), np.array([0.5 * math.pi]), D)
    np.testing.assert_allclose(xy[0], [[1.0, 1.4], [1.0, 2.6]], atol=1e-12)


def test_mounts_from_payload_midpoint_yaw_span(rng):
    n = 50
    c = rng.uniform(-5, 5, (n, 2))
    psi = rng.uniform(-math.pi, math.pi, n)
    span = rng.uniform(0.8, 1.3, n)
    xy = mounts_from_payload(c, psi, span)
    assert xy.shape == (n, 2, 2)
    np.testing.assert_allclose(xy.mean(axis=1), c, atol=1e-12)
    d = xy[:, 1] - xy[:, 0]
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), span, atol=1e-12)
    np.testing.assert_allclose(angle_diff(np.arctan2(d[:, 1], d[:, 0]), psi), 0.0, atol=1e-12)


def test_round_trip_on_flat_ground(geom, rng):
    emap = build_map((6.0, 6.0), 0.1, terrain=lambda x, y: np.full_like(x, 0.25))
    n = 30
    c = rng.uniform(1.5, 4.5, (n, 2))
    psi = rng.uniform(-math.pi, math.pi, n)
    xy = mounts_from_payload(c, psi, D)
    yaw = rng.uniform(-math.pi, math.pi, (n, 2))
    pose = team_pose(emap, geom, xy, yaw)
    np.testing.assert_allclose(pose.payload[:, :2], c, atol=1e-12)
    np.testing.assert_allclose(pose.payload[:, 2], 0.25 + H_M, atol=1e-6)
    np.testing.assert_allclose(angle_diff(pose.payload[:, 3], psi), 0.0, atol=1e-12)
    np.testing.assert_allclose(pose.payload[:, 4], 0.0, atol=1e-9)
    np.testing.assert_allclose(pose.mount_distance, D, atol=1e-9)
    np.testing.assert_array_equal(pose.robot_yaw, yaw)       # headings are free, kept as given
    # closed_chain_robots on flat ground uses the span D: the same robots back.
    np.testing.assert_allclose(closed_chain_robots(emap, geom, c, psi), xy, atol=1e-12)


def test_yaw_is_directed_from_robot_1_to_robot_2(geom):
    emap = build_map((4.0, 4.0), 0.1)
    xy = np.array([[[1.0, 2.0], [2.2, 2.0]], [[2.2, 2.0], [1.0, 2.0]]])
    pose = team_pose(emap, geom, xy, np.zeros((2, 2)))
    assert pose.payload[0, 3] == pytest.approx(0.0)
    assert abs(angle_diff(pose.payload[1, 3], math.pi)) < 1e-12


@pytest.mark.parametrize("slope", [0.2, 0.3, 0.4])
def test_closed_chain_on_a_slope_keeps_the_3d_mount_distance(geom, rng, slope):
    emap = build_map((8.0, 8.0), 0.1, terrain=lambda x, y: slope * x + 0.1 * y)
    n = 40
    c = rng.uniform(2.5, 5.5, (n, 2))
    psi = rng.uniform(-math.pi, math.pi, n)
    xy = closed_chain_robots(emap, geom, c, psi)
    np.testing.assert_allclose(xy.mean(axis=1), c, atol=1e-12)
    pose = team_pose(emap, geom, xy, np.zeros((n, 2)))
    np.testing.assert_allclose(pose.mount_distance, geom.mount_distance, atol=1e-3)
    np.testing.assert_allclose(angle_diff(pose.payload[:, 3], psi), 0.0, atol=1e-9)
    # Up or down the slope the planar span shrinks: the 3-D distance is what stays D.
    along = np.abs(np.cos(psi)) > 0.9
    d = xy[:, 1] - xy[:, 0]
    assert (np.hypot(d[along, 0], d[along, 1]) < geom.mount_distance - 0.01).all()


def test_closed_chain_with_unknown_heights_uses_span_d(geom):
    emap = build_map((4.0, 4.0), 0.1, terrain=lambda x, y: np.where(x > 2.5, np.nan, 0.3 * x))
    xy = closed_chain_robots(emap, geom, np.array([[2.2, 2.0]]), np.array([0.0]))
    assert np.linalg.norm(xy[0, 1] - xy[0, 0]) == pytest.approx(geom.mount_distance)


def test_robots_from_payload_pose(geom):
    emap = build_map((4.0, 4.0), 0.1)
    xy = robots_from_payload_pose(emap, geom, (2.0, 1.5, 0.5 * math.pi))
    np.testing.assert_allclose(xy, [[2.0, 0.9], [2.0, 2.1]], atol=1e-12)


def test_team_pose_heights_are_terrain_plus_mount_height(geom, rng):
    def terrain(x, y):
        return 0.2 * np.sin(x) + 0.1 * y
    emap = build_map((6.0, 6.0), 0.05, terrain=terrain)
    n = 40
    xy = rng.uniform(0.5, 5.5, (n, 2, 2))
    pose = team_pose(emap, geom, xy, np.zeros((n, 2)))
    z = emap.height_at(xy[..., 0], xy[..., 1])
    np.testing.assert_allclose(pose.robot_z, z)
    np.testing.assert_allclose(pose.mounts[..., 2], z + H_M)
    np.testing.assert_allclose(pose.mounts[..., :2], xy)
    np.testing.assert_allclose(pose.payload[:, :3], pose.mounts.mean(axis=1))
    d = pose.mounts[:, 1] - pose.mounts[:, 0]
    np.testing.assert_allclose(pose.mount_distance, np.linalg.norm(d, axis=1))
    np.testing.assert_allclose(pose.payload[:, 4], np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))
    # On smooth terrain, the bilinear map is close to the true surface (sanity, 5 cm grid).
    np.testing.assert_allclose(pose.robot_z, terrain(xy[..., 0], xy[..., 1]), atol=2e-3)


def test_team_pose_off_map_is_nan(geom):
    emap = build_map((4.0, 4.0), 0.1)
    pose = team_pose(emap, geom, np.array([[[-1.0, 2.0], [0.2, 2.0]]]), np.zeros((1, 2)))
    assert np.isnan(pose.robot_z[0, 0]) and np.isfinite(pose.robot_z[0, 1])
    assert np.isnan(pose.mount_distance[0])

