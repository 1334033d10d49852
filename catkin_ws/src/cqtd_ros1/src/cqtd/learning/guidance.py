"""Differentiable versions of the SPEC section 2 costs, for guiding and repairing samples.

The checker's rules (``team.constraints.evaluate_states``) are exact but piecewise constant;
guidance needs gradients. ``CostField`` turns one elevation map into smooth fields once per
task, and ``trajectory_cost`` scores a batch of raw trajectories (B, L, C) in a task frame:

* **robot traversability** (Eq. 7): ``robot_clearance`` is the signed distance (m) from each
  cell to the nearest *blocking* cell -- unknown, off the map, or rough: max - min height over a
  robot-width neighbourhood above the step height h_step. Points along each robot's long
  axis (centre and both ends) pay ``relu(margin - distance)^2``.
* **payload collision** (Eqs. 4, 13): at points along the payload axis, the terrain
  (max-filtered over the payload's half-width) must stay ``clearance`` below the axis, whose
  height runs linearly from mount a to mount b (robot heights from the map + h_m):
  ``relu(H + clearance + margin - bottom)^2``.
* **payload pitch**: ``relu(|z_b - z_a| - D sin(max pitch) + margin)^2``.
* **segment turn** (SPEC 5.1): the payload may turn about 20 deg per segment; more pays.

The robots stand at centre -+ D/2 (cos psi, sin psi) (the planar form of Eq. 2); the exact
closed-chain span is restored when the planner decodes the trajectory. Fields are sampled
bilinearly (``torch.nn.functional.grid_sample``) in the map frame.
"""

import math
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from cqtd.calibration import TeamGeometry
from cqtd.learning.trajectory import Channel, LocalFrame
from cqtd.terrain.elevation_map import ElevationMap

#: Height (m) given to unknown and off-map cells in the payload field: above any payload.
_BLOCKED_HEIGHT = 50.0
#: Axial fractions along the payload (mount a = 0, mount b = 1; the box overhangs a little).
_PAYLOAD_T = (-0.06, 0.12, 0.31, 0.5, 0.69, 0.88, 1.06)
#: Points along each robot's long axis, as fractions of its half-length.
_ROBOT_U = (-1.0, -0.5, 0.0, 0.5, 1.0)


@dataclass
class CostWeights:
    """Weights and margins of ``trajectory_cost`` (m where a margin)."""

    robot: float = 1.0
    payload: float = 1.0
    pitch: float = 1.0
    turn: float = 1.0
    robot_margin_m: float = 0.25
    payload_margin_m: float = 0.04
    pitch_margin_m: float = 0.03
    max_turn_rad: float = math.radians(14.0)

    def __post_init__(self) -> None:
        negative = [n for n in ("robot", "payload", "pitch", "turn") if getattr(self, n) < 0]
        if negative:
            raise ValueError("cost weights must be >= 0: %s" % ", ".join(
                "%s = %g" % (n, getattr(self, n)) for n in negative))


class CostField:
    """The smooth fields of one elevation map (torch float32, [1, 1, ny, nx]).

    Attributes:
        height: bilinear terrain height (unknown filled with the nearest known height).
        payload_height: height max-filtered over the payload's half-width; unknown and
            off-map cells high above any payload.
        robot_clearance: signed distance (m) to the nearest cell a robot must not cover
            (negative inside such cells: the distance out of them).
    """

    def __init__(self, emap: ElevationMap, geom: TeamGeometry) -> None:
        self.geom = geom
        self.resolution = float(emap.resolution)
        self.origin = np.asarray(emap.origin, dtype=np.float64)
        elev = np.asarray(emap.elevation, dtype=np.float64)
        unknown = ~np.isfinite(elev)
        if unknown.all():
            filled = np.zeros_like(elev)
        elif unknown.any():
            idx = ndimage.distance_transform_edt(unknown, return_distances=False,
                                                 return_indices=True)
            filled = elev[tuple(idx)]
        else:
            filled = elev
        res = self.resolution
        # A one-cell blocked border: footprints leaving the map collide (SPEC 5.4).
        pad_h = np.pad(np.where(unknown, _BLOCKED_HEIGHT, filled), 1,
                       constant_values=_BLOCKED_HEIGHT)
        half_w = max(1, int(math.ceil(0.5 * geom.payload_width / res)))
        self._payload = ndimage.maximum_filter(pad_h, size=2 * half_w + 1, mode="nearest")
        rw = max(1, int(math.ceil(0.5 * float(np.min(geom.footprint_width)) / res)))
        rough = (ndimage.maximum_filter(filled, size=2 * rw + 1, mode="nearest")
                 - ndimage.minimum_filter(filled, size=2 * rw + 1, mode="nearest"))
        # flat tops of obstacles are not rough, but a robot cannot get up there either: cells
        # more than two step heights above the lowest ground within ~1.2 m count as blocked
        low = ndimage.minimum_filter(filled, size=2 * int(math.ceil(0.6 / res)) + 1,
                                     mode="nearest")
        step = float(np.min(geom.step_height))
        blocked = np.pad(unknown | (rough > step) | (filled - low > 2.0 * step), 1,
                         constant_values=True)
        # signed: negative inside blocked areas, so the gradient leads out of them too
        self._clear = (ndimage.distance_transform_edt(~blocked)
                       - ndimage.distance_transform_edt(blocked)) * res
        self._height = np.pad(filled, 1, mode="edge")
        self.height = self._tensor(self._height)
        self.payload_height = self._tensor(self._payload)
        self.robot_clearance = self._tensor(self._clear)
        #: the three, stacked as channels (robot clearance, height, payload height)
        self.stacked = torch.cat((self.robot_clearance, self.height, self.payload_height), dim=1)
        self._shape = self._height.shape  # padded (ny + 2, nx + 2)
        #: robot clearance (m) on the map's own cells, numpy [ny, nx]
        self.clearance_m = self._clear[1:-1, 1:-1]
        self._affines = {}  # type: Dict[Tuple[Optional[LocalFrame], torch.dtype], torch.Tensor]
        self._team = {}  # type: Dict[torch.dtype, Dict[str, torch.Tensor]]

    @staticmethod
    def _tensor(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None, None]

    def grid_affine(self, frame: Optional[LocalFrame] = None) -> np.ndarray:
        """(3, 2) ``A``: points p (..., 2) in ``frame`` (None: the map frame) -> the
        ``grid_sample`` coordinates ``p @ A[:2] + A[2]`` (column, row in [-1, 1], align_corners)
        on the padded fields."""
        ny, nx = self._shape
        to_map = np.eye(3)
        if frame is not None:
            c, s = math.cos(frame.origin[2]), math.sin(frame.origin[2])
            to_map = np.array([[c, -s, frame.origin[0]], [s, c, frame.origin[1]], [0, 0, 1.0]])
        res = self.resolution
        to_grid = np.array([  # map (x, y, 1) -> (column, row); +1 cell: the padding
            [2.0 / (res * (nx - 1)), 0.0, 2.0 * (1.0 - self.origin[0] / res) / (nx - 1) - 1.0],
            [0.0, 2.0 / (res * (ny - 1)), 2.0 * (1.0 - self.origin[1] / res) / (ny - 1) - 1.0]])
        return (to_grid @ to_map).T

    def sample_points(self, field: torch.Tensor, points: torch.Tensor,
                      frame: Optional[LocalFrame] = None) -> torch.Tensor:
        """Bilinear ``field`` ([1, K, ny+2, nx+2]: one of the fields, or ``stacked``) at
        ``points`` (..., 2) in ``frame`` (None: the map frame) -> (K, ...)."""
        aff = self._affines.get((frame, points.dtype))
        if aff is None:  # one per frame: the guidance and repair sample the same frame often
            aff = torch.from_numpy(self.grid_affine(frame)).to(points.dtype)
            self._affines[(frame, points.dtype)] = aff
        grid = torch.addmm(aff[2], points.reshape(-1, 2), aff[:2])
        out = F.grid_sample(field.to(points.dtype), grid.reshape(1, 1, -1, 2), mode="bilinear",
                            padding_mode="border", align_corners=True)
        return out.reshape((field.shape[1],) + tuple(points.shape[:-1]))

    def team_points(self, dtype: torch.dtype) -> Dict[str, torch.Tensor]:
        """The team's constants for ``trajectory_cost`` as tensors of ``dtype`` (made once):
        ``side`` (2, 1) mount offsets along the payload axis, ``body`` (2, U, 1) offsets along
        each robot's long axis, ``t`` (T,) payload axis fractions, ``mount_z`` (2,) h_m."""
        team = self._team.get(dtype)
        if team is None:
            geom = self.geom
            d = float(geom.mount_distance)
            half = torch.tensor([0.5 * float(v) for v in geom.footprint_length], dtype=dtype)
            team = {"side": torch.tensor([-0.5 * d, 0.5 * d], dtype=dtype)[:, None],
                    "body": (half[:, None] * torch.tensor(_ROBOT_U, dtype=dtype))[..., None],
                    "t": torch.tensor(_PAYLOAD_T, dtype=dtype),
                    "mount_z": torch.tensor([float(v) for v in geom.mount_height], dtype=dtype)}
            self._team[dtype] = team
        return team


def trajectory_cost(traj: torch.Tensor, field: CostField, frame: LocalFrame,
                    weights: CostWeights = CostWeights()) -> torch.Tensor:
    """Cost (B,) of raw trajectories (B, L, C) in ``frame`` (0 = no rule near breaking).

    Every field is sampled in one ``grid_sample`` call over all the points (the robots' axis
    points, their centres, the payload's axis points), and every rule's violations go
    through one ``relu``: each rule costs ``w relu(v)^2 = relu(sqrt(w) v)^2``. The repair calls
    this tens of times per task on a few candidates, where the count of tensor operations is
    the cost.
    """
    geom = field.geom
    d = float(geom.mount_distance)
    b, n = traj.shape[0], traj.shape[1]
    team = field.team_points(traj.dtype)
    # unit vectors of the payload axis and the two headings: (B, L, 3, 2)
    pairs = traj[..., Channel.COS_PSI:Channel.SIN_H2 + 1].reshape(b, n, 3, 2)
    unit = pairs / (torch.sqrt((pairs * pairs).sum(-1, keepdim=True)) + 1e-6)
    axis, heading = unit[:, :, 0], unit[:, :, 1:]
    centre = traj[..., Channel.X:Channel.Y + 1]
    robots = centre[:, :, None] + team["side"] * axis[:, :, None]            # (B, L, 2, 2)
    # points on each robot's long axis (B, L, 2, U, 2), then on the payload's (B, L, T, 2)
    body = robots[:, :, :, None] + team["body"] * heading[:, :, :, None]
    t = team["t"]
    along = robots[:, :, None, 0] + t[:, None] * (robots[:, :, 1] - robots[:, :, 0])[:, :, None]
    n_body = 2 * len(_ROBOT_U)
    pts = torch.cat((body.reshape(b, n, n_body, 2), robots, along), dim=2)    # (B, L, P, 2)
    out = field.sample_points(field.stacked, pts, frame)                       # (3, B, L, P)
    clear = out[0, :, :, :n_body]
    z = out[1, :, :, n_body:n_body + 2] + team["mount_z"]
    za, zb = z[..., 0], z[..., 1]
    terrain = out[2, :, :, n_body + 2:]
    # the payload bottom's height above the terrain along its axis
    above = za[..., None] + t * (zb - za)[..., None] - terrain
    # payload turn per segment: the angle between consecutive (cos, sin) psi vectors
    cp, sp = axis[..., 0], axis[..., 1]
    cross = cp[:, :-1] * sp[:, 1:] - sp[:, :-1] * cp[:, 1:]
    dot = cp[:, :-1] * cp[:, 1:] + sp[:, :-1] * sp[:, 1:]
    violation = torch.cat((
        math.sqrt(weights.robot) * (weights.robot_margin_m - clear).reshape(b, -1),
        math.sqrt(weights.payload) * (weights.payload_margin_m + float(geom.clearance)
                                      - above).reshape(b, -1),
        math.sqrt(weights.pitch) * (torch.abs(zb - za) + weights.pitch_margin_m
                                    - d * math.sin(float(geom.max_pitch))),
        math.sqrt(weights.turn) * (torch.abs(torch.atan2(cross, dot)) - weights.max_turn_rad)),
        dim=1)
    r = F.relu(violation)
    return (r * r).sum(1)
