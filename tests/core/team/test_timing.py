"""cqtd.team.timing: minimum segment times under anisotropic limits, stamps, command scaling."""

import math

import numpy as np
import pytest

from cqtd.team.timing import (body_frame_motion, parametrise, scale_into_limits,
                              segment_min_times, segment_velocities)

LIMITS = np.array([[0.5, 0.25, 0.5], [0.5, 0.25, 0.5]])   # SPEC 2 defaults, both robots


def move(d_xy, heading=0.0, turn=0.0, d_xy_2=None):
    """One segment: both robots at heading ``heading`` move by d_xy (robot 2 by d_xy_2 if given)
    and turn by ``turn``. Returns (xy0, yaw0, xy1, yaw1) with M = 1."""
    xy0 = np.array([[[0.0, 0.0], [0.0, 1.2]]])
    d2 = d_xy if d_xy_2 is None else d_xy_2
    xy1 = xy0 + np.array([[d_xy, d2]], dtype=float)
    yaw0 = np.full((1, 2), heading)
    return xy0, yaw0, xy1, yaw0 + turn


@pytest.mark.parametrize("d_xy, heading, turn, expected", [
    ((1.0, 0.0), 0.0, 0.0, 2.0),                        # forward 1 m at 0.5 m/s
    ((-1.0, 0.0), 0.0, 0.0, 2.0),                       # backward: the same limit
    ((0.0, 0.5), 0.0, 0.0, 2.0),                        # lateral 0.5 m at 0.25 m/s
    ((0.0, -0.5), 0.0, 0.0, 2.0),
    ((0.0, 0.0), 0.0, 0.5 * math.pi, math.pi),          # 90 deg in place at 0.5 rad/s
    ((0.0, 0.0), 0.0, -0.5 * math.pi, math.pi),
    ((1.0, 0.25), 0.0, 0.0, 2.0),                       # x dominates (2 s vs 1 s)
    ((0.5, 0.5), 0.0, 0.0, 2.0),                        # y dominates (1 s vs 2 s)
    # heading 45 deg, world (0.3, 0.4): body (0.7, 0.1) / sqrt 2 -> 0.99 s along x
    ((0.3, 0.4), 0.25 * math.pi, 0.0, 0.7 / math.sqrt(2.0) / 0.5),
    # heading 90 deg: a world +x move is a body -y (lateral) move
    ((0.5, 0.0), 0.5 * math.pi, 0.0, 2.0),
    ((0.2, 0.0), 0.0, 0.5, 1.0),                        # the turn dominates (0.4 s vs 1 s)
])
def test_hand_computed_min_times(d_xy, heading, turn, expected):
    tau = segment_min_times(*move(d_xy, heading, turn), limits=LIMITS)
    assert tau.shape == (1,)
    assert tau[0] == pytest.approx(expected, rel=1e-12)


def test_turn_takes_the_shorter_arc():
    # 350 deg of heading change is a 10 deg turn the other way.
    tau = segment_min_times(*move((0.0, 0.0), 0.0, math.radians(350.0)), limits=LIMITS)
    assert tau[0] == pytest.approx(math.radians(10.0) / 0.5)


def test_body_frame_is_the_start_heading():
    xy0, yaw0, xy1, yaw1 = move((0.0, 1.0), heading=0.5 * math.pi, turn=0.5 * math.pi)
    motion = body_frame_motion(xy0, yaw0, xy1, yaw1)
    np.testing.assert_allclose(motion[0, 0], [1.0, 0.0, 0.5 * math.pi], atol=1e-12)
    # If the end heading were used, the 1 m would be lateral: 4 s instead of 2 s (turn: pi s).
    assert segment_min_times(xy0, yaw0, xy1, yaw1, LIMITS)[0] == pytest.approx(math.pi)


def test_the_slower_robot_dominates():
    slow_2 = np.array([[0.5, 0.25, 0.5], [0.25, 0.2, 0.25]])
    assert segment_min_times(*move((1.0, 0.0)), limits=slow_2)[0] == pytest.approx(4.0)
    assert segment_min_times(*move((0.0, 0.5)), limits=slow_2)[0] == pytest.approx(2.5)
    assert segment_min_times(*move((0.0, 0.0), turn=0.5), limits=slow_2)[0] == pytest.approx(2.0)
    slow_1 = slow_2[::-1].copy()
    assert segment_min_times(*move((1.0, 0.0)), limits=slow_1)[0] == pytest.approx(4.0)


def test_the_robot_that_moves_more_dominates():
    # Robot 1 stays, robot 2 walks 1 m forward (e.g. a payload turn about robot 1).
    tau = segment_min_times(*move((0.0, 0.0), d_xy_2=(1.0, 0.0)), limits=LIMITS)
    assert tau[0] == pytest.approx(2.0)


def test_min_times_are_vectorised():
    rng = np.random.default_rng(5)
    m = 20
    xy0 = rng.uniform(-1, 1, (m, 2, 2))
    xy1 = xy0 + rng.uniform(-0.5, 0.5, (m, 2, 2))
    yaw0 = rng.uniform(-3, 3, (m, 2))
    yaw1 = yaw0 + rng.uniform(-1, 1, (m, 2))
    together = segment_min_times(xy0, yaw0, xy1, yaw1, LIMITS)
    alone = [segment_min_times(xy0[k:k + 1], yaw0[k:k + 1], xy1[k:k + 1], yaw1[k:k + 1],
                               LIMITS)[0] for k in range(m)]
    np.testing.assert_allclose(together, alone)
    # At the minimum time some limit is met exactly and none exceeded.
    v = np.abs(segment_velocities(xy0, yaw0, xy1, yaw1, together)) / LIMITS[None]
    np.testing.assert_allclose(v.max(axis=(1, 2)), 1.0)


def test_parametrise_stamps_cumulative():
    # forward 1 m (2 s), lateral 0.5 m (2 s), turn 90 deg in place (pi s), then back 0.5 m
    # along the new heading (90 deg: world -y; 1 s).
    xy = np.array([[[0.0, 0.0], [0.0, 1.2]],
                   [[1.0, 0.0], [1.0, 1.2]],
                   [[1.0, 0.5], [1.0, 1.7]],
                   [[1.0, 0.5], [1.0, 1.7]],
                   [[1.0, 0.0], [1.0, 1.2]]])
    yaw = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.5 * math.pi] * 2,
                    [0.5 * math.pi] * 2])
    t = parametrise(xy, yaw, LIMITS)
    np.testing.assert_allclose(t, [0.0, 2.0, 4.0, 4.0 + math.pi, 5.0 + math.pi])


@pytest.mark.parametrize("n", [0, 1])
def test_parametrise_short_paths(n):
    t = parametrise(np.zeros((n, 2, 2)), np.zeros((n, 2)), LIMITS)
    assert t.shape == (n,)
    assert (t == 0).all()


def test_scale_into_limits_hand_computed():
    out = scale_into_limits(np.array([1.0, 0.1, -0.2]), LIMITS[0])
    np.testing.assert_allclose(out, [0.5, 0.05, -0.1])
    within = np.array([0.2, -0.1, 0.3])
    np.testing.assert_array_equal(scale_into_limits(within, LIMITS[0]), within)


def test_scale_into_limits_keeps_direction_and_fits():
    rng = np.random.default_rng(6)
    v = rng.normal(scale=0.6, size=(4, 50, 3))
    out = scale_into_limits(v, LIMITS[0])
    assert out.shape == v.shape
    assert (np.abs(out) <= LIMITS[0] + 1e-12).all()
    # The same direction: out = k v with 0 < k <= 1 per vector.
    k = np.linalg.norm(out, axis=-1) / np.linalg.norm(v, axis=-1)
    np.testing.assert_allclose(out, k[..., None] * v, atol=1e-12)
    assert ((k > 0) & (k <= 1.0 + 1e-12)).all()
    # Over-fast vectors end exactly on a limit; the others are untouched.
    over = (np.abs(v) > LIMITS[0]).any(axis=-1)
    assert over.any() and (~over).any()
    np.testing.assert_allclose((np.abs(out[over]) / LIMITS[0]).max(axis=-1), 1.0)
    np.testing.assert_array_equal(out[~over], v[~over])
