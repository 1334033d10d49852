"""Per-channel normalisation of the diffusion model's inputs, fit on training data, kept as JSON.

The model works in normalised space: trajectory channels mapped affinely, per channel, to
about [-1, 1] ("minmax") or to zero mean and unit variance ("meanstd"); cos/sin channels are left
as they are by default (already in [-1, 1], and a near-constant heading would blow up a min-max
fit). The start and goal (x, y) share the trajectory's x, y statistics, so that inpainted start and
goal values land where the trajectory's own do. The elevation channel of the height map is
standardised with one scalar mean and std over its known cells; unknown (NaN or masked) cells
become 0; the mask channel passes through.

numpy only (torch tensors are accepted by ``normalize_traj`` / ``unnormalize_traj`` too), so the
planner can use it without the training code.
"""

import json
import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np

from cqtd.io.atomic import write_text_atomic

#: Samples per block when height windows are normalised (bounds the temporaries).
_HEIGHT_BLOCK = 4096

#: Bumped when the JSON layout changes.
FORMAT = "cqtd-normalizer/1"
MODES = ("minmax", "meanstd")


@dataclass(frozen=True)
class AffineStats:
    """normalised = (raw - offset) / scale along the last axis, one entry per channel."""

    offset: Tuple[float, ...]
    scale: Tuple[float, ...]

    def _arrays(self, x):
        if hasattr(x, "new_tensor"):  # a torch tensor: keep its device and dtype
            return x.new_tensor(self.offset), x.new_tensor(self.scale)
        return np.asarray(self.offset, dtype=np.float32), np.asarray(self.scale, dtype=np.float32)

    def normalize(self, x):
        offset, scale = self._arrays(x)
        return (x - offset) / scale

    def unnormalize(self, x):
        offset, scale = self._arrays(x)
        return x * scale + offset


def _fit_channels(values: np.ndarray, mode: str, identity: Sequence[int],
                  min_scale: float = 1e-4) -> AffineStats:
    """Stats of (N, C) values per channel; channels in ``identity`` get offset 0, scale 1."""
    values = values.astype(np.float64)
    if mode == "minmax":
        lo, hi = np.nanmin(values, axis=0), np.nanmax(values, axis=0)
        offset, scale = (hi + lo) / 2.0, (hi - lo) / 2.0
    else:
        offset, scale = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
    small = ~(scale > min_scale)  # constant (or all-NaN) channel: centre it, do not scale it
    scale[small] = 1.0
    offset[~np.isfinite(offset)] = 0.0
    for i in identity:
        offset[i], scale[i] = 0.0, 1.0
    return AffineStats(tuple(float(v) for v in offset), tuple(float(v) for v in scale))


class Normalizer:
    """Statistics of one training set: trajectory (C channels), elevation (one channel)."""

    def __init__(self, mode: str, channel_names: Sequence[str], traj: AffineStats,
                 height: AffineStats, position_channels: Tuple[int, int] = (0, 1)) -> None:
        if mode not in MODES:
            raise ValueError("normalizer mode %r: expected one of %s" % (mode, MODES))
        if len(traj.offset) != len(channel_names) or len(traj.scale) != len(channel_names):
            raise ValueError("trajectory stats have %d/%d entries for %d channels"
                             % (len(traj.offset), len(traj.scale), len(channel_names)))
        if len(height.offset) != 1 or len(height.scale) != 1:
            raise ValueError("height stats must have one entry (the elevation channel)")
        if any(not math.isfinite(v) for v in traj.offset + traj.scale + height.offset
               + height.scale) or min(traj.scale + height.scale) <= 0.0:
            raise ValueError("normalizer stats must be finite with positive scales")
        self.mode = mode
        self.channel_names = list(channel_names)
        self.traj = traj
        self.height = height
        self.position_channels = (int(position_channels[0]), int(position_channels[1]))

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, samples: Dict[str, np.ndarray], channel_names: Sequence[str],
            mode: str = "minmax", identity_channels: Optional[Sequence[str]] = None) -> "Normalizer":
        """Fit on samples {"traj": (N, L, C), "height": (N, 2, W, W), ...}.

        identity_channels: names left unscaled; None: every "cos_*" / "sin_*" channel.
        """
        if mode not in MODES:
            raise ValueError("normalizer mode %r: expected one of %s" % (mode, MODES))
        names = list(channel_names)
        traj = np.asarray(samples["traj"])
        if traj.ndim != 3 or traj.shape[2] != len(names):
            raise ValueError("traj has shape %s, expected (N, L, %d)" % (traj.shape, len(names)))
        if identity_channels is None:
            identity_channels = [n for n in names if n.startswith(("cos_", "sin_"))]
        identity = [names.index(n) for n in identity_channels]
        traj_stats = _fit_channels(traj.reshape(-1, traj.shape[2]), mode, identity)
        elevation = _known_elevation(np.asarray(samples["height"]))
        height_stats = _fit_channels(elevation.reshape(-1, 1), "meanstd", [])
        position = (names.index("x") if "x" in names else 0, names.index("y") if "y" in names else 1)
        return cls(mode, names, traj_stats, height_stats, position)

    # ------------------------------------------------------------------ applying
    def normalize_traj(self, traj):
        """(..., C) raw trajectory -> normalised (numpy or torch)."""
        return self.traj.normalize(traj)

    def unnormalize_traj(self, traj):
        """(..., C) normalised trajectory -> raw (m, cos/sin) (numpy or torch)."""
        return self.traj.unnormalize(traj)

    def normalize_height(self, height: np.ndarray, inplace: bool = False) -> np.ndarray:
        """(N, 2, W, W) elevation (m, NaN unknown) + unknown mask -> normalised, finite, float32.

        A float32 copy of ``height`` (with ``inplace``, a float32 ``height`` itself, overwritten
        and returned), normalised in blocks of ``_HEIGHT_BLOCK`` samples: a training set's
        windows are gigabytes (8 GB for the families and plain datasets together), and
        whole-array temporaries would need as much again."""
        height = np.asarray(height, dtype=np.float32) if inplace \
            else np.array(height, dtype=np.float32)
        for a in range(0, len(height), _HEIGHT_BLOCK):
            block = height[a:a + _HEIGHT_BLOCK]   # a view: written in place
            elev = (block[:, 0] - self.height.offset[0]) / self.height.scale[0]
            unknown = ~np.isfinite(elev)
            if block.shape[1] > 1:
                unknown |= block[:, 1] > 0.5
            block[:, 0] = np.where(unknown, 0.0, elev)
            if block.shape[1] > 1:
                block[:, 1] = unknown.astype(np.float32)
        return height

    def normalize_pose(self, pose: np.ndarray) -> np.ndarray:
        """(N, 3) start or (N, 4) goal: (x, y) normalised like the trajectory's x, y; the rest kept."""
        pose = np.array(pose, dtype=np.float32)
        for col, ch in enumerate(self.position_channels):
            pose[:, col] = (pose[:, col] - self.traj.offset[ch]) / self.traj.scale[ch]
        return pose

    def unnormalize_pose(self, pose: np.ndarray) -> np.ndarray:
        """The inverse of ``normalize_pose``: (N, 3) or (N, 4) normalised -> raw (m, rad)."""
        pose = np.array(pose, dtype=np.float32)
        for col, ch in enumerate(self.position_channels):
            pose[:, col] = pose[:, col] * self.traj.scale[ch] + self.traj.offset[ch]
        return pose

    def normalize_condition(self, height: np.ndarray, start: np.ndarray,
                            goal: np.ndarray) -> Dict[str, np.ndarray]:
        """The model's condition c, normalised: {"height", "start", "goal"} float32 arrays."""
        return {"height": self.normalize_height(height),
                "start": self.normalize_pose(start), "goal": self.normalize_pose(goal)}

    def normalize_samples(self, samples: Dict[str, np.ndarray], inplace: bool = False
                          ) -> Dict[str, np.ndarray]:
        """Training samples {"height", "start", "goal", "traj"} -> normalised float32 copies
        (``inplace``: a float32 "height" overwritten instead of copied, the largest array)."""
        out = {"height": self.normalize_height(samples["height"], inplace),
               "start": self.normalize_pose(samples["start"]),
               "goal": self.normalize_pose(samples["goal"])}
        out["traj"] = np.asarray(self.normalize_traj(np.asarray(samples["traj"], np.float32)),
                                 dtype=np.float32)
        return out

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> Dict[str, Any]:
        return {"format": FORMAT, "mode": self.mode, "channel_names": self.channel_names,
                "position_channels": list(self.position_channels),
                "traj": {"offset": list(self.traj.offset), "scale": list(self.traj.scale)},
                "height": {"offset": list(self.height.offset), "scale": list(self.height.scale)}}

    @classmethod
    def from_dict(cls, data: Dict[str, Any]) -> "Normalizer":
        """Inverse of ``to_dict``; a ValueError says what is wrong."""
        if not isinstance(data, dict):
            raise ValueError("expected a JSON object")
        if data.get("format") != FORMAT:
            raise ValueError("format %r, this code reads %r" % (data.get("format"), FORMAT))
        try:
            return cls(data["mode"], data["channel_names"],
                       AffineStats(tuple(data["traj"]["offset"]), tuple(data["traj"]["scale"])),
                       AffineStats(tuple(data["height"]["offset"]),
                                   tuple(data["height"]["scale"])),
                       tuple(data["position_channels"]))
        except (KeyError, TypeError) as err:
            raise ValueError("missing or malformed entry: %r" % (err,)) from err

    def save(self, path: str) -> None:
        """Write JSON atomically (a temporary file, then rename)."""
        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str) -> "Normalizer":
        with open(path) as f:
            return cls.from_dict(json.load(f))


def _known_elevation(height: np.ndarray) -> np.ndarray:
    """The finite elevation values of (N, 2, W, W) height maps whose mask says known."""
    elev = height[:, 0]
    known = np.isfinite(elev)
    if height.shape[1] > 1:
        known &= height[:, 1] <= 0.5
    return elev[known]
