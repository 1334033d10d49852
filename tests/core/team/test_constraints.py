"""cqtd.team.constraints: the SPEC section 2 rules and the SPEC 5.1 segment sampling.

The maps are 0.05 m grids with cell centres on multiples of 0.05 m. The team stands at payload
centre (2, 2), yaw 0 (axis along x): robot 1 at (1.4, 2), robot 2 at (2.6, 2). Side-by-side,
robot 1's box covers x 1.25..1.55, y 1.675..2.325 (robot 2 mirrored): 0.9 m free between them.
"""

import dataclasses
import math

import numpy as np
import pytest

from cqtd.team.constraints import (Violation, check_segments, describe, evaluate_states,
                                   interpolate_segments, relative_yaw, segment_sample_counts)
from cqtd.team.kinematics import closed_chain_robots

from team_maps import IN_LINE, SIDE_BY_SIDE, build_map, team_state

RES = 0.05
CENTER = (2.0, 2.0)


def bit(*vs):
    return sum(1 << int(v) for v in vs)


def mask_at(emap, geom, center=CENTER, psi=0.0, formation=SIDE_BY_SIDE, span=1.2):
    xy, yaw = team_state(center, psi, formation, span)
    return int(evaluate_states(emap, geom, xy, yaw).violations[0])


def with_box(height, x_range, y_range, base=None):
    """A 4 m x 4 m map with a box of ``height`` over cell centres in the x and y ranges."""
    def terrain(x, y):
        inside = ((x >= x_range[0] - 1e-9) & (x <= x_range[1] + 1e-9)
                  & (y >= y_range[0] - 1e-9) & (y <= y_range[1] + 1e-9))
        return np.where(inside, height, 0.0 if base is None else base(x, y))
    return build_map((4.0, 4.0), RES, terrain=terrain)


def test_flat_ground_is_valid(geom):
    emap = build_map((4.0, 4.0), RES)
    for psi in np.linspace(-math.pi, math.pi, 13):
        for formation in (SIDE_BY_SIDE, IN_LINE):
            assert mask_at(emap, geom, psi=psi, formation=formation) == 0
    xy, yaw = team_state(CENTER, 0.0)
    check = evaluate_states(emap, geom, xy, yaw)
    assert check.valid[0]
    assert check.payload_gap[0] == pytest.approx(0.42 - 0.03)
    assert check.robot_step[0].tolist() == [0.0, 0.0]
    assert check.distance_error[0] == pytest.approx(0.0, abs=1e-12)


def test_low_block_between_side_by_side_robots_passes(geom):
    emap = with_box(0.30, (1.7, 2.3), (1.6, 2.4))
    assert mask_at(emap, geom) == 0
    xy, yaw = team_state(CENTER, 0.0)
    assert evaluate_states(emap, geom, xy, yaw).payload_gap[0] == pytest.approx(
        0.42 - 0.30 - 0.03, abs=1e-6)


@pytest.mark.parametrize("height", [0.40, 0.45])
def test_tall_block_between_robots_hits_the_payload(geom, height):
    emap = with_box(height, (1.7, 2.3), (1.6, 2.4))
    assert mask_at(emap, geom) == bit(Violation.PAYLOAD_TERRAIN)


def test_block_under_the_overhang_hits_the_payload(geom):
    # With a 0.30 m overhang the payload reaches x = 2.9, past robot 2's box (x <= 2.75).
    long_box = dataclasses.replace(geom, overhang=0.30)
    under = with_box(0.45, (2.8, 2.85), (1.95, 2.05))
    assert mask_at(under, long_box) == bit(Violation.PAYLOAD_TERRAIN)
    assert mask_at(under, geom) == 0                  # the shipped 0.10 m ends at x = 2.7
    beyond = with_box(0.45, (2.95, 3.0), (1.95, 2.05))
    assert mask_at(beyond, long_box) == 0


@pytest.mark.parametrize("height, robot_bits", [
    (0.11, 0), (0.13, bit(Violation.ROBOT_1_TERRAIN)), (-0.13, bit(Violation.ROBOT_1_TERRAIN)),
])
def test_step_under_robot_1_footprint(geom, height, robot_bits):
    # Inside robot 1's box (x 1.25..1.55, y 1.675..2.325), away from its centre (1.4, 2).
    emap = with_box(height, (1.3, 1.5), (2.2, 2.3))
    assert mask_at(emap, geom) == robot_bits
    xy, yaw = team_state(CENTER, 0.0)
    assert evaluate_states(emap, geom, xy, yaw).robot_step[0, 0] == pytest.approx(
        abs(height), abs=1e-6)


def test_step_under_robot_2_footprint(geom):
    emap = with_box(0.13, (2.5, 2.7), (1.7, 1.8))
    assert mask_at(emap, geom) == bit(Violation.ROBOT_2_TERRAIN)


def alley_map():
    """Walls 1 m tall at |y - 2| >= 0.30: free cell centres |y - 2| <= 0.25, a 0.55 m alley."""
    return build_map((4.0, 4.0), RES,
                     terrain=lambda x, y: np.where(np.abs(y - 2.0) >= 0.3 - 1e-9, 1.0, 0.0))


def test_alley_needs_the_robots_in_line(geom):
    emap = alley_map()
    both = bit(Violation.ROBOT_1_TERRAIN, Violation.ROBOT_2_TERRAIN)
    assert mask_at(emap, geom, psi=0.0, formation=SIDE_BY_SIDE) == both
    assert mask_at(emap, geom, psi=0.0, formation=IN_LINE) == 0
    assert mask_at(emap, geom, psi=math.pi, formation=IN_LINE) == 0
    # Off the alley's middle, the in-line boxes (and the payload, all 0.30 m wide) reach the
    # wall cells at |y - 2| = 0.30 once the offset passes 0.15 m.
    assert mask_at(emap, geom, center=(2.0, 2.1), formation=IN_LINE) == 0
    assert mask_at(emap, geom, center=(2.0, 2.16), formation=IN_LINE) == \
        both | bit(Violation.PAYLOAD_TERRAIN)


@pytest.mark.parametrize("cell, expected", [
    ((2.6, 2.25), bit(Violation.ROBOT_2_TERRAIN)),     # under robot 2's box, off its centre
    ((1.3, 1.7), bit(Violation.ROBOT_1_TERRAIN)),
    ((2.0, 2.0), bit(Violation.PAYLOAD_TERRAIN)),      # under the payload only
    ((2.0, 2.3), 0),                                    # under nothing
])
def test_nan_cell(geom, cell, expected):
    emap = build_map((4.0, 4.0), RES, terrain=lambda x, y: np.where(
        (np.abs(x - cell[0]) < 1e-6) & (np.abs(y - cell[1]) < 1e-6), np.nan, 0.0))
    assert np.isnan(emap.elevation).sum() == 1
    assert mask_at(emap, geom) == expected


def test_footprint_leaving_the_map(geom):
    emap = build_map((4.0, 4.0), RES)          # extent -0.025..3.975
    # In line at x = 0.8: robot 1's box reaches x = -0.125, the payload only 0.1.
    assert mask_at(emap, geom, center=(0.8, 2.0), formation=IN_LINE) == \
        bit(Violation.ROBOT_1_TERRAIN)
    assert mask_at(emap, geom, center=(1.0, 2.0), formation=IN_LINE) == 0
    # Side-by-side at y = 0.2: both boxes reach y = -0.125.
    assert mask_at(emap, geom, center=(2.0, 0.2)) == bit(Violation.ROBOT_1_TERRAIN,
                                                         Violation.ROBOT_2_TERRAIN)


def test_payload_leaving_the_map(geom):
    emap = build_map((4.0, 4.0), RES)
    # Robots turned across the axis near the +x edge: payload overhang x = 3.9 + 0.1 > 3.975.
    xy = np.array([[[2.7, 2.0], [3.9, 2.0]]])
    yaw = np.full((1, 2), 0.5 * math.pi)
    mask = int(evaluate_states(emap, geom, xy, yaw).violations[0])
    assert mask & bit(Violation.PAYLOAD_TERRAIN)


@pytest.mark.parametrize("span, flagged", [
    (1.20, False), (1.22, False), (1.18, False), (1.25, True), (1.15, True),
])
def test_mount_distance_tolerance(geom, span, flagged):
    emap = build_map((4.0, 4.0), RES)
    mask = mask_at(emap, geom, span=span)
    assert mask == (bit(Violation.MOUNT_DISTANCE) if flagged else 0)
    xy, yaw = team_state(CENTER, 0.0, span=span)
    assert evaluate_states(emap, geom, xy, yaw).distance_error[0] == pytest.approx(span - 1.2)


@pytest.mark.parametrize("slope_deg, expected", [(20.0, 0), (30.0, bit(Violation.PAYLOAD_PITCH))])
def test_payload_pitch(geom, slope_deg, expected):
    k = math.tan(math.radians(slope_deg))
    emap = build_map((8.0, 4.0), RES, terrain=lambda x, y: k * x)
    xy = closed_chain_robots(emap, geom, np.array([[4.0, 2.0]]), np.array([0.0]))
    yaw = np.full((1, 2), 0.5 * math.pi)   # side-by-side: boxes only 0.30 m along the slope
    check = evaluate_states(emap, geom, xy, yaw)
    assert int(check.violations[0]) == expected
    assert check.pitch[0] == pytest.approx(math.radians(slope_deg), abs=1e-3)
    assert abs(check.distance_error[0]) < geom.distance_tolerance


def test_joint_yaw_limit_when_configured(geom):
    emap = build_map((4.0, 4.0), RES)
    limited = dataclasses.replace(geom, max_relative_yaw=math.radians(30.0))
    assert mask_at(emap, limited, formation=SIDE_BY_SIDE) == 0
    assert mask_at(emap, limited, formation=SIDE_BY_SIDE + math.radians(25.0)) == 0
    assert mask_at(emap, limited, formation=IN_LINE) == bit(Violation.JOINT_YAW)
    assert mask_at(emap, geom, formation=IN_LINE) == 0      # free by default


def test_relative_yaw():
    psi = np.array([0.3, 0.3, 0.3, 0.3])
    robots = np.array([[0.3 + 0.5 * math.pi] * 2, [0.3 - 0.5 * math.pi] * 2,
                       [0.3, 0.3 + math.pi], [0.3 + 0.5 * math.pi + 0.1] * 2])
    rel = relative_yaw(robots, psi)
    np.testing.assert_allclose(rel[0], 0.0, atol=1e-12)     # side-by-side
    np.testing.assert_allclose(rel[1], 0.0, atol=1e-12)     # side-by-side, facing back
    np.testing.assert_allclose(np.abs(rel[2]), 0.5 * math.pi, atol=1e-12)   # in line
    np.testing.assert_allclose(rel[3], 0.1, atol=1e-12)


def test_evaluate_states_is_vectorised(geom):
    emap = with_box(0.45, (1.7, 2.3), (1.6, 2.4))
    rng = np.random.default_rng(4)
    n = 25
    states = [team_state(rng.uniform(1.0, 3.0, 2), rng.uniform(-3, 3)) for _ in range(n)]
    xy = np.concatenate([s[0] for s in states])
    yaw = np.concatenate([s[1] for s in states]) + rng.uniform(-0.3, 0.3, (n, 2))
    together = evaluate_states(emap, geom, xy, yaw).violations
    alone = [int(evaluate_states(emap, geom, xy[k:k + 1], yaw[k:k + 1]).violations[0])
             for k in range(n)]
    assert together.tolist() == alone
    assert any(alone) and not all(alone)


def test_describe():
    assert describe(0) == ""
    assert describe(bit(Violation.ROBOT_2_TERRAIN, Violation.MOUNT_DISTANCE)) == \
        "robot_2_terrain, mount_distance"


def seg(xy0, yaw0, xy1, yaw1):
    return (np.asarray(xy0, float)[None], np.asarray(yaw0, float)[None],
            np.asarray(xy1, float)[None], np.asarray(yaw1, float)[None])


@pytest.mark.parametrize("move, turn_deg, count", [
    (0.0, 0.0, 1), (0.05, 0.0, 1), (0.5, 0.0, 10), (0.51, 0.0, 11),
    (0.0, 2.0, 1), (0.0, 10.0, 5), (0.0, 10.1, 6), (0.3, 30.0, 15), (1.0, 4.0, 20),
])
def test_segment_sample_counts(move, turn_deg, count):
    xy0 = [[0.0, 0.0], [0.0, 1.2]]
    xy1 = [[0.0, 0.0], [move, 1.2]]                  # only robot 2 moves: the max counts
    yaw1 = [math.radians(turn_deg), 0.0]             # only robot 1 turns
    assert segment_sample_counts(*seg(xy0, [0.0, 0.0], xy1, yaw1)).tolist() == [count]


def test_interpolate_segments_steps_and_shorter_arc():
    xy0 = np.array([[[0.0, 0.0], [0.0, 1.2]], [[1.0, 1.0], [2.2, 1.0]]])
    xy1 = np.array([[[0.33, 0.1], [0.33, 1.3]], [[1.0, 1.0], [2.2, 1.0]]])
    yaw0 = np.array([[0.0, 0.0], [math.radians(170.0)] * 2])
    yaw1 = np.array([[0.1, 0.1], [math.radians(-170.0)] * 2])
    idx, xy, yaw = interpolate_segments(xy0, yaw0, xy1, yaw1)
    counts = segment_sample_counts(xy0, yaw0, xy1, yaw1)
    assert counts.tolist() == [7, 10]
    assert idx.tolist() == [0] * 7 + [1] * 10
    for m in range(2):
        pts = np.concatenate([xy0[m:m + 1], xy[idx == m]])
        hd = np.concatenate([yaw0[m:m + 1], yaw[idx == m]])
        assert np.linalg.norm(np.diff(pts, axis=0), axis=2).max() <= 0.05 + 1e-12
        assert np.abs(np.diff(hd, axis=0)).max() <= math.radians(2.0) + 1e-12
        np.testing.assert_allclose(pts[-1], xy1[m])                    # end included
    # 170 -> -170 deg goes through 180 deg, never through 0.
    turn = yaw[idx == 1]
    assert (np.cos(turn) < -0.98).all()
    assert abs(math.cos(turn[-1, 0]) - math.cos(math.radians(-170.0))) < 1e-12


def test_check_segments_catches_a_thin_wall_between_valid_ends(geom):
    wall = build_map((6.0, 4.0), RES,
                     terrain=lambda x, y: np.where(np.abs(x - 2.5) < 1e-6, 1.0, 0.0))
    psi = -0.5 * math.pi                    # robots side-by-side facing +x
    xy0, yaw0 = team_state((2.0, 2.0), psi)
    xy1, yaw1 = team_state((3.0, 2.0), psi)
    ends = evaluate_states(wall, geom, np.concatenate([xy0, xy1]), np.concatenate([yaw0, yaw1]))
    assert ends.valid.all()
    masks = check_segments(wall, geom, xy0, yaw0, xy1, yaw1).violations
    assert int(masks[0]) == bit(Violation.ROBOT_1_TERRAIN, Violation.ROBOT_2_TERRAIN,
                                Violation.PAYLOAD_TERRAIN)
    flat = build_map((6.0, 4.0), RES)
    assert check_segments(flat, geom, xy0, yaw0, xy1, yaw1).violations.tolist() == [0]


@pytest.mark.parametrize("turn_deg, flagged", [(20.0, False), (40.0, True)])
def test_check_segments_bounds_the_chord_of_a_payload_turn(geom, turn_deg, flagged):
    emap = build_map((4.0, 4.0), RES)
    xy0, yaw0 = team_state(CENTER, 0.0)
    xy1, yaw1 = team_state(CENTER, math.radians(turn_deg))
    out = check_segments(emap, geom, xy0, yaw0, xy1, yaw1)
    assert out.violations.tolist() == [bit(Violation.MOUNT_DISTANCE) if flagged else 0]
    chord_error = 1.2 * (1.0 - math.cos(math.radians(0.5 * turn_deg)))
    assert out.max_distance_error[0] == pytest.approx(chord_error, abs=1e-6)
