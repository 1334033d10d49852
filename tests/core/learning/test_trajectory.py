"""cqtd.learning.trajectory: channel layout, resampling, decoding, task frame, height window."""
import math

import numpy as np
import pytest

from cqtd.angles import angle_diff
from cqtd.learning.trajectory import (CHANNEL_NAMES, N_CHANNELS, Channel, channel_angles,
                                      channels_to_states, height_window, local_frame,
                                      mirror_samples, plan_to_channels, resample_plan,
                                      window_cell_centers)
from cqtd.planning.base import Plan
from cqtd.team.kinematics import closed_chain_robots, mounts_from_payload, team_pose
from cqtd.terrain.elevation_map import ElevationMap


def _plan(centers, psis, headings, times, D):
    robots = mounts_from_payload(np.asarray(centers, float), np.asarray(psis, float), D)
    h = np.asarray(headings, float)
    return Plan(np.asarray(times, float), robots, np.stack([h, h], axis=1))


def test_channel_layout():
    assert N_CHANNELS == 8
    assert CHANNEL_NAMES == ("x", "y", "cos_psi", "sin_psi", "cos_h1", "sin_h1", "cos_h2",
                             "sin_h2")
    assert Channel.SIN_H2 == 7


def test_resample_is_uniform_in_time_and_interpolates_like_the_checker(geom):
    D = geom.mount_distance
    # Headings cross +-pi: the shorter arc goes through pi, not through 0.
    plan = _plan([[0, 0], [1, 0], [1, 2]], [0.0, 0.0, 0.0], [3.0, -3.0, -3.0], [0, 2, 6], D)
    r = resample_plan(plan, 7)
    assert np.allclose(r.times, np.linspace(0, 6, 7))
    assert np.allclose(r.robots_xy[0], plan.robots_xy[0])
    assert np.allclose(r.robots_xy[-1], plan.robots_xy[-1])
    # t = 1 s: halfway along the first segment (x linear), heading halfway along the short arc.
    assert np.allclose(r.robots_xy[1].mean(axis=0), [0.5, 0.0])
    assert abs(float(angle_diff(r.robot_yaw[1, 0], math.pi))) < 1e-9
    # t = 4 s: halfway along the second segment.
    assert np.allclose(r.robots_xy[4].mean(axis=0), [1.0, 1.0])
    with pytest.raises(ValueError):
        resample_plan(plan, 1)


def test_round_trip_planar_translations_within_1e6(geom):
    D = geom.mount_distance
    plan = _plan([[0.3, -0.2], [1.5, 0.4], [2.5, 2.0], [3.0, 3.5]], [0.4, 0.4, 0.4, 0.4],
                 [1.9, 2.3, 0.4, 0.4], [0, 2.5, 5.0, 8.0], D)
    L = 16
    arr = plan_to_channels(plan, L)
    assert arr.dtype == np.float32 and arr.shape == (L, N_CHANNELS)
    robots, yaw = channels_to_states(arr, geom)
    ref = resample_plan(plan, L)
    assert np.abs(robots - ref.robots_xy).max() < 1e-6
    assert np.abs(angle_diff(yaw, ref.robot_yaw)).max() < 1e-6
    dist = np.linalg.norm(robots[:, 1] - robots[:, 0], axis=1)
    assert np.abs(dist - D).max() < 1e-12  # exactly D: the constraint holds by construction


def test_round_trip_keeps_the_payload_pose_through_rotations(geom):
    D = geom.mount_distance
    dpsi = math.radians(15.0)
    plan = _plan([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]], [0.0, dpsi, 2 * dpsi], [1.6, 1.6, 1.6],
                 [0, 1, 2], D)
    arr = plan_to_channels(plan, 5)
    robots, _ = channels_to_states(arr, geom)
    ref = resample_plan(plan, 5)
    # Centre and yaw survive exactly; the span is D, where the linear chord was shorter.
    assert np.abs(robots.mean(axis=1) - ref.robots_xy.mean(axis=1)).max() < 1e-6
    d_ref = ref.robots_xy[:, 1] - ref.robots_xy[:, 0]
    psi = channel_angles(arr)[:, 0]
    assert np.abs(angle_diff(psi, np.arctan2(d_ref[:, 1], d_ref[:, 0]))).max() < 1e-6
    assert np.abs(np.linalg.norm(robots[:, 1] - robots[:, 0], axis=1) - D).max() < 1e-12
    chord = np.linalg.norm(d_ref, axis=1)
    assert chord[1] < D - 0.005  # mid-rotation: SPEC 5.1 chord D cos(7.5 deg)
    assert np.allclose(np.abs(robots - ref.robots_xy).max(axis=(1, 2))[[0, 2, 4]], 0.0,
                       atol=1e-6)


def test_decoding_on_a_slope_keeps_the_3d_mount_distance(geom):
    n = 60
    gx, gy = np.meshgrid(np.arange(n) * 0.1, np.arange(n) * 0.1)
    emap = ElevationMap((0.15 * gx + 0.05 * gy).astype(np.float32), 0.1, (0.0, 0.0))
    arr = np.zeros((3, N_CHANNELS))
    arr[:, Channel.X] = [2.5, 3.0, 3.5]
    arr[:, Channel.Y] = [3.0, 3.0, 3.0]
    psi = np.array([0.0, 0.7, 3.0])
    arr[:, Channel.COS_PSI] = 2.0 * np.cos(psi)  # not unit length: decoding normalises
    arr[:, Channel.SIN_PSI] = 2.0 * np.sin(psi)
    arr[:, Channel.COS_H1] = arr[:, Channel.COS_H2] = 1.0
    robots, yaw = channels_to_states(arr, geom, emap)
    pose = team_pose(emap, geom, robots, yaw)
    assert np.abs(pose.mount_distance - geom.mount_distance).max() < 1e-4
    assert np.abs(angle_diff(pose.payload[:, 3], psi)).max() < 1e-9
    assert np.allclose(pose.payload[:, :2], arr[:, :2])
    planar = np.linalg.norm(robots[:, 1] - robots[:, 0], axis=1)
    assert (planar < geom.mount_distance - 1e-3).all()  # on the slope the span shrinks
    assert np.allclose(robots, closed_chain_robots(emap, geom, arr[:, :2], psi))


def test_local_frame_round_trip_and_conventions(geom):
    start = (5.0, -2.0, 2.5)
    goal = (-3.0, 4.0, float("nan"))
    f = local_frame(start, goal)
    assert np.allclose(f.pose_to_local(start), 0.0)
    gl = f.goal_local
    assert math.isnan(gl[2]) and abs(np.hypot(*gl[:2]) - math.hypot(8.0, 6.0)) < 1e-12
    assert np.allclose(f.pose_to_map(f.pose_to_local((1.0, 2.0, -0.3))), (1.0, 2.0, -0.3))
    # Local x is along the start yaw.
    assert np.allclose(f.xy_to_map(np.array([1.0, 0.0])),
                       [5.0 + math.cos(2.5), -2.0 + math.sin(2.5)])
    D = geom.mount_distance
    plan = _plan([[5.0, -2.0], [4.0, -1.0]], [2.5, 2.8], [2.5 + 1.57, 2.0], [0.0, 4.0], D)
    loc = plan_to_channels(f.plan_to_local(plan), 4)
    assert np.allclose(loc[0], [0, 0, 1, 0, math.cos(1.57), math.sin(1.57),
                                math.cos(1.57), math.sin(1.57)], atol=1e-6)
    back = f.to_map(loc)
    assert np.abs(back - plan_to_channels(plan, 4)).max() < 1e-5
    assert np.abs(f.to_local(back) - loc).max() < 1e-6


def test_height_window_samples_the_task_frame(geom):
    n = 100
    gx, gy = np.meshgrid(np.arange(n) * 0.1, np.arange(n) * 0.1)
    elev = (0.2 * gx - 0.1 * gy).astype(np.float32)
    elev[40:45, 40:45] = np.nan
    emap = ElevationMap(elev, 0.1, (0.0, 0.0))
    f = local_frame((5.0, 5.0, 0.6), (5.0 + 4.0 * math.cos(2.17), 5.0 + 4.0 * math.sin(2.17),
                                      0.0))
    H = height_window(emap, f, 8.0, 32, -0.5, 1.0)
    assert H.shape == (2, 32, 32) and H.dtype == np.float32
    p = window_cell_centers(f, 8.0, 32)
    # Centred on the start-goal midpoint.
    assert np.allclose(p.reshape(-1, 2).mean(axis=0), [5.0 + 2.0 * math.cos(2.17),
                                                      5.0 + 2.0 * math.sin(2.17)])
    # Cell [0, 1] is one cell (0.25 m) along local x from [0, 0].
    step = p[0, 1] - p[0, 0]
    assert np.allclose(step, 0.25 * np.array([math.cos(0.6), math.sin(0.6)]))
    known = H[1] == 0.0
    expect = 0.2 * p[..., 0] - 0.1 * p[..., 1] - 1.0
    # (Between the outermost cell centres and the map's edge height_at holds the edge value.)
    hull = known & (p[..., 0] <= 9.9) & (p[..., 1] <= 9.9) & (p.min(axis=-1) >= 0.0)
    assert hull.sum() > 100 and np.abs((H[0] - expect)[hull]).max() < 1e-5
    assert set(np.unique(H[1])) == {0.0, 1.0}
    assert (H[0][~known] == -0.5).all()
    # The NaN patch is masked, and so is the part of the window off the map.
    inside = emap.contains(p[..., 0], p[..., 1])
    assert (H[1][~inside] == 1.0).all() and (~inside).any()
    in_patch = (np.abs(p[..., 0] - 4.2) < 0.15) & (np.abs(p[..., 1] - 4.2) < 0.15)
    assert in_patch.any() and (H[1][in_patch] == 1.0).all()


def _reflect(xy):
    return np.asarray(xy) * np.array([-1.0, 1.0])


def test_mirrored_samples_reflect_the_task_and_swap_the_robots(geom):
    rng = np.random.default_rng(4)
    L = 16
    psi = np.concatenate([[0.0], rng.uniform(-math.pi, math.pi, L - 1)])
    heads = np.concatenate([[[math.pi / 2, math.pi / 2]], rng.uniform(-3.0, 3.0, (L - 1, 2))])
    traj = np.zeros((1, L, N_CHANNELS), np.float32)
    traj[0, 1:, [Channel.X, Channel.Y]] = rng.uniform(-4.0, 4.0, (2, L - 1))
    traj[0, :, Channel.COS_PSI], traj[0, :, Channel.SIN_PSI] = np.cos(psi), np.sin(psi)
    for r, (c, s) in enumerate(((Channel.COS_H1, Channel.SIN_H1), (Channel.COS_H2, Channel.SIN_H2))):
        traj[0, :, c], traj[0, :, s] = np.cos(heads[:, r]), np.sin(heads[:, r])
    samples = {"height": rng.normal(size=(1, 2, 8, 8)).astype(np.float32),
               "start": np.zeros((1, 3), np.float32),
               "goal": np.array([[1.5, 6.0, 0.4, 1.0]], np.float32), "traj": traj}
    m = mirror_samples(samples, CHANNEL_NAMES)
    robots, yaw = channels_to_states(traj[0], geom)
    robots_m, yaw_m = channels_to_states(m["traj"][0], geom)
    # each robot stands where the other one's reflection stood, heading pi - its heading
    np.testing.assert_allclose(robots_m[:, 0], _reflect(robots[:, 1]), atol=1e-5)
    np.testing.assert_allclose(robots_m[:, 1], _reflect(robots[:, 0]), atol=1e-5)
    assert np.abs(angle_diff(yaw_m[:, 0], math.pi - yaw[:, 1])).max() < 1e-5
    assert np.abs(angle_diff(yaw_m[:, 1], math.pi - yaw[:, 0])).max() < 1e-5
    # the start state (origin, psi 0, both facing +y) is its own mirror; the goal is reflected
    np.testing.assert_allclose(m["traj"][0, 0], traj[0, 0], atol=1e-6)
    np.testing.assert_allclose(m["goal"], [[-1.5, 6.0, -0.4, 1.0]])
    assert np.array_equal(m["start"], samples["start"])
    # twice is the identity
    twice = mirror_samples(m, CHANNEL_NAMES)
    for k in samples:
        np.testing.assert_allclose(twice[k], samples[k], atol=1e-6)
    with pytest.raises(ValueError, match="without their pair"):
        mirror_samples(samples, ["x", "y", "cos_psi", "sin_psi", "cos_h1", "sin_h1"])


def test_a_mirrored_height_window_is_the_window_of_the_mirrored_terrain():
    """Start (10, 5), psi0 = 0, so the task frame's x is the map's x - 10; the mirrored world
    is the terrain reflected about x = 10 (cell centres symmetric about it) with the goal
    reflected."""
    n = 200
    cx = 0.05 + 0.1 * np.arange(n)
    gx, gy = np.meshgrid(cx, cx)

    def bumps(sign):
        return (0.4 * np.exp(-((gx - 10.0 - sign * 3.0) ** 2 + (gy - 9.0) ** 2))
                + 0.1 * (gy - 5.0) + 0.05 * sign * (gx - 10.0)).astype(np.float32)
    emaps = [ElevationMap(bumps(s), 0.1, (0.05, 0.05)) for s in (1.0, -1.0)]
    frames = [local_frame((10.0, 5.0, 0.0), (10.0 + s * 2.0, 13.0, 0.0)) for s in (1.0, -1.0)]
    windows = [height_window(e, f, 8.0, 32, 0.0, 0.0)[None] for e, f in zip(emaps, frames)]
    assert windows[0][0, 0].std() > 0.1  # something to mirror
    samples = {"height": windows[0], "start": np.zeros((1, 3)),
               "goal": np.array([[2.0, 8.0, 0.0, 0.0]]),
               "traj": np.zeros((1, 4, N_CHANNELS))}
    np.testing.assert_allclose(mirror_samples(samples, CHANNEL_NAMES)["height"], windows[1],
                               atol=1e-5)
