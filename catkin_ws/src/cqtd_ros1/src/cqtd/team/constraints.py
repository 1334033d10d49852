"""The rules of SPEC section 2 for N team states at once (paper Eqs. 4, 7, 13; 2-3, 10-11).

``evaluate_states`` applies every rule to every state and says which hold; ``check_segments``
samples straight segments between states the way SPEC section 5.1 prescribes (robots' xy
linear, headings along the shorter arc, <= 0.05 m and <= 2 deg per step) and applies the
rules at each sample. Planners and the plan checker share these two functions, so a plan a
planner builds from checked segments is valid by construction.
"""

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Optional

import numpy as np

from cqtd.angles import angle_diff
from cqtd.calibration import TeamGeometry
from cqtd.team.cell_scan import payload_gaps, robot_steps
from cqtd.team.kinematics import team_pose
from cqtd.terrain.elevation_map import ElevationMap

#: SPEC section 5.1 sampling: at most this far (m) and this much turn (rad) between samples.
SAMPLE_STEP_M = 0.05
SAMPLE_STEP_RAD = math.radians(2.0)


class Violation(IntEnum):
    """Bit positions of the rules a state can break (``StateCheck.violations``)."""

    ROBOT_1_TERRAIN = 0     # robot 1's box hits terrain / NaN / leaves the map (Eq. 7)
    ROBOT_2_TERRAIN = 1     # robot 2's box
    PAYLOAD_TERRAIN = 2     # terrain within the clearance under the payload (Eqs. 4, 13)
    MOUNT_DISTANCE = 3      # | |m_a - m_b| - D | beyond tolerance (Eqs. 2-3)
    PAYLOAD_PITCH = 4       # |z_b - z_a| > D sin(max pitch)
    JOINT_YAW = 5           # a robot's heading beyond the ball-joint limit (when configured)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class StateCheck:
    """Per-state outcome of ``evaluate_states`` (arrays lead with N).

    Attributes:
        violations: [N] int bit mask of ``Violation`` values; 0 = the state is valid.
        distance_error: [N] |m_a - m_b| - D, m (NaN where heights are unknown).
        pitch: [N] payload pitch, rad.
        robot_step: [N, 2] largest |H(cell) - z_r| under each robot's box, m.
        payload_gap: [N] least gap between the payload's bottom and the terrain, m
            (minus the required clearance: < 0 is a collision).
    """

    violations: np.ndarray
    distance_error: np.ndarray
    pitch: np.ndarray
    robot_step: np.ndarray
    payload_gap: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.violations == 0


def describe(mask: int) -> str:
    """The names of the rules in a violation bit mask, comma-separated ("" if none)."""
    return ", ".join(v.name.lower() for v in Violation if mask & (1 << v))


def describe_start(emap: ElevationMap, geom: TeamGeometry, robots_xy: np.ndarray,
                   robot_yaw: np.ndarray, mask: int) -> str:
    """Why a start state (robots_xy [2, 2], robot_yaw [2]) breaks the rules in ``mask``, naming
    unknown terrain as such: a robot whose footprint touches unknown (NaN) cells or leaves the
    map is not "in collision", the map does not know what is under it. "on unknown terrain
    (...)" or "in collision: <rules>"."""
    unknown, hits = [], []
    for i in range(2):
        if not mask & (1 << (Violation.ROBOT_1_TERRAIN + i)):
            continue
        half_l = 0.5 * float(geom.footprint_length[i])
        heights, _, inside, leaves = emap.cells_in_rectangles(
            np.array([robots_xy[i, 0]]), np.array([robots_xy[i, 1]]),
            np.array([robot_yaw[i]]), np.array([-half_l]), np.array([half_l]),
            0.5 * float(geom.footprint_width[i]))
        h = heights[0][inside[0]]
        n = int(np.sum(~np.isfinite(h)))
        if n or leaves[0]:
            unknown.append("robot %d: %d of the %d cells under its footprint unknown%s" % (
                i + 1, n, h.size, ", it reaches off the map" if leaves[0] else ""))
        else:
            hits.append(Violation(Violation.ROBOT_1_TERRAIN + i).name.lower())
    rest = mask & ~((1 << Violation.ROBOT_1_TERRAIN) | (1 << Violation.ROBOT_2_TERRAIN))
    if rest:
        hits.append(describe(rest))
    if unknown:
        return "on unknown terrain (%s)%s" % ("; ".join(unknown), "; also: " + ", ".join(hits)
                                              if hits else "")
    return "in collision: " + ", ".join(hits)


def evaluate_states(emap: ElevationMap, geom: TeamGeometry, robots_xy: np.ndarray,
                    robot_yaw: np.ndarray) -> StateCheck:
    """Apply SPEC section 2 to N team states.

    Args:
        robots_xy: [N, 2, 2] robots' (x, y), m.
        robot_yaw: [N, 2] robots' headings, rad.
    """
    pose = team_pose(emap, geom, robots_xy, robot_yaw)
    n = pose.payload.shape[0]
    mask = np.zeros(n, dtype=np.int64)
    steps = np.zeros((n, 2))

    # Robots: every cell under the box within step height of the robot's height (Eq. 7).
    # The cell loops run compiled (``cell_scan``), bit-equal to ``cells_in_rectangles``.
    e = emap.elevation
    ox, oy = float(emap.origin[0]), float(emap.origin[1])
    res = float(emap.resolution)
    x0, x1, y0, y1 = (float(v) for v in emap.extent)
    for i in range(2):
        cx = np.ascontiguousarray(pose.robots_xy[:, i, 0], dtype=np.float64)
        cy = np.ascontiguousarray(pose.robots_xy[:, i, 1], dtype=np.float64)
        yaw = np.ascontiguousarray(pose.robot_yaw[:, i], dtype=np.float64)
        step, leaves = robot_steps(
            e, ox, oy, res, x0, x1, y0, y1, cx, cy, np.cos(yaw), np.sin(yaw),
            np.full(n, -0.5 * geom.footprint_length[i]),
            np.full(n, 0.5 * geom.footprint_length[i]), float(0.5 * geom.footprint_width[i]),
            np.ascontiguousarray(pose.robot_z[:, i], dtype=np.float64))
        bad = leaves | ~(step <= geom.step_height[i])
        steps[:, i] = step
        mask |= bad.astype(np.int64) << Violation(i)

    # Payload: the box's bottom is the (extended) segment m_a - m_b; cells under its footprint
    # must stay `clearance` below the axis height at their axial fraction t (Eqs. 4, 13).
    a = pose.mounts[:, 0]
    b = pose.mounts[:, 1]
    ab = b[:, :2] - a[:, :2]
    length = np.hypot(ab[:, 0], ab[:, 1])
    safe_len = np.where(length > 1e-9, length, 1e-9)
    t_over = geom.overhang / geom.mount_distance
    psi = np.ascontiguousarray(pose.payload[:, 3], dtype=np.float64)
    min_gap, first_finite, leaves = payload_gaps(
        e, ox, oy, res, x0, x1, y0, y1, np.ascontiguousarray(a[:, 0]),
        np.ascontiguousarray(a[:, 1]), np.cos(psi), np.sin(psi), -t_over * safe_len,
        (1.0 + t_over) * safe_len, float(0.5 * geom.payload_width),
        np.ascontiguousarray(a[:, 2]), np.ascontiguousarray(b[:, 2]), safe_len,
        float(geom.clearance))
    bad_payload = leaves | ~(min_gap >= 0.0) | ~first_finite
    mask |= bad_payload.astype(np.int64) << Violation.PAYLOAD_TERRAIN

    # Kinematic constraint (3-D mount distance) and payload pitch.
    dist_err = pose.mount_distance - geom.mount_distance
    mask |= (~(np.abs(dist_err) <= geom.distance_tolerance)).astype(np.int64) \
        << Violation.MOUNT_DISTANCE
    dz = b[:, 2] - a[:, 2]
    mask |= (~(np.abs(dz) <= geom.mount_distance * math.sin(geom.max_pitch))).astype(np.int64) \
        << Violation.PAYLOAD_PITCH

    if geom.max_relative_yaw is not None:
        rel = relative_yaw(pose.robot_yaw, pose.payload[:, 3])
        bad = (np.abs(rel) > geom.max_relative_yaw).any(axis=1)
        mask |= bad.astype(np.int64) << Violation.JOINT_YAW

    return StateCheck(mask, dist_err, pose.payload[:, 4], steps, min_gap)


def relative_yaw(robot_yaw: np.ndarray, payload_yaw: np.ndarray) -> np.ndarray:
    """Each robot's heading relative to side-by-side (payload yaw + pi/2), folded mod pi.

    [N, 2] in [-pi/2, pi/2): 0 = side-by-side (facing either way), +-pi/2 = in line.
    """
    rel = angle_diff(robot_yaw, np.asarray(payload_yaw)[:, None] + 0.5 * math.pi)
    return (rel + 0.5 * math.pi) % math.pi - 0.5 * math.pi


def segment_sample_counts(xy0: np.ndarray, yaw0: np.ndarray, xy1: np.ndarray,
                          yaw1: np.ndarray) -> np.ndarray:
    """Steps per segment [M] so that no robot moves > 0.05 m or turns > 2 deg per step.

    Args: start/end robots' xy [M, 2, 2] (m) and headings [M, 2] (rad).
    """
    dist = np.linalg.norm(xy1 - xy0, axis=2).max(axis=1)
    turn = np.abs(angle_diff(yaw1, yaw0)).max(axis=1)
    steps = np.maximum(np.ceil(dist / SAMPLE_STEP_M - 1e-9), np.ceil(turn / SAMPLE_STEP_RAD - 1e-9))
    return np.maximum(steps, 1).astype(np.int64)


def interpolate_segments(xy0: np.ndarray, yaw0: np.ndarray, xy1: np.ndarray, yaw1: np.ndarray,
                         counts: Optional[np.ndarray] = None):
    """SPEC section 5.1 samples of M segments, start excluded, end included.

    Returns ``(segment_index [S], xy [S, 2, 2], yaw [S, 2])``, S = sum of the counts.
    """
    if counts is None:
        counts = segment_sample_counts(xy0, yaw0, xy1, yaw1)
    seg = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    k = np.arange(int(counts.sum())) - np.repeat(starts, counts) + 1
    s = (k / np.repeat(counts, counts))[:, None]
    xy = xy0[seg] + s[..., None] * (xy1[seg] - xy0[seg])
    yaw = yaw0[seg] + s * angle_diff(yaw1[seg], yaw0[seg])
    return seg, xy, yaw


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class SegmentCheck:
    """Per-segment outcome of ``check_segments`` (arrays [M]).

    Attributes:
        violations: bit masks of ``Violation`` OR-ed over each segment's samples; 0 = valid.
        max_distance_error: the largest | |m_a - m_b| - D | over each segment's samples, m.
    """

    violations: np.ndarray
    max_distance_error: np.ndarray


def check_segments(emap: ElevationMap, geom: TeamGeometry, xy0: np.ndarray, yaw0: np.ndarray,
                   xy1: np.ndarray, yaw1: np.ndarray) -> SegmentCheck:
    """Apply SPEC section 2 along M straight segments, sampled as SPEC section 5.1 says.

    Args: the segments' start and end robots' xy [M, 2, 2] (m) and headings [M, 2] (rad).
    The start states are not re-checked (they are the previous segment's end).
    """
    xy0 = np.asarray(xy0, dtype=np.float64).reshape(-1, 2, 2)
    xy1 = np.asarray(xy1, dtype=np.float64).reshape(-1, 2, 2)
    yaw0 = np.asarray(yaw0, dtype=np.float64).reshape(-1, 2)
    yaw1 = np.asarray(yaw1, dtype=np.float64).reshape(-1, 2)
    seg, xy, yaw = interpolate_segments(xy0, yaw0, xy1, yaw1)
    samples = evaluate_states(emap, geom, xy, yaw)
    masks = np.zeros(len(xy0), dtype=np.int64)
    np.bitwise_or.at(masks, seg, samples.violations)
    err = np.zeros(len(xy0))
    np.maximum.at(err, seg, np.nan_to_num(np.abs(samples.distance_error), nan=np.inf))
    return SegmentCheck(masks, err)
