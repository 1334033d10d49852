"""The conditional denoiser eps_theta(S_k, k | c) of the paper (section III, Eqs. 1 and 8).

Two parts, both plain ``torch.nn`` modules:

* ``HeightMapEncoder``: a ResNet-18-structured CNN (BasicBlocks [2, 2, 2, 2], GroupNorm in place
  of BatchNorm so that small and distributed batches behave alike) over the local height map H,
  global average pooling, a linear layer -> the map code.
* ``ConditionalUnet1D``: a temporal 1-D U-Net over the trajectory (as ``diffusion_policy``'s
  ``ConditionalUnet1D``): Conv1d residual blocks with GroupNorm + Mish, FiLM conditioning
  (per-channel scale and bias) from a global code, strided down-sampling and transposed
  up-sampling with skip connections.

````TrajectoryDenoiser`` joins them: the global code concatenates the sinusoidal embedding of the
diffusion step k, the map code and an embedding of the start / goal poses, c = (H, x_start, x_goal).

Local terrain (``ModelConfig.local_features`` > 0, off in the first models): the map code is one
vector for the whole 16 m window, too coarse to say where a narrow gap or a low block is. A
small full-resolution CNN (``LocalTerrainNet``) turns H into a feature map at the window's own
cells, and the denoiser samples it (bilinear, ``grid_sample``) at every state of the noisy
trajectory S_k, at points along the payload axis (``local_offsets_m``: by default the two
robots and the payload centre). The samples go into the U-Net as extra input channels, so each
state sees the terrain where it is, at every diffusion step. Mapping a state to window
coordinates needs the normaliser's (x, y, cos psi, sin psi) statistics and the window's side:
model buffers (``local_frame``), set by training from the normaliser and saved in the
state dict.

Shapes (B: batch, L: horizon, C: trajectory channels, W: map side in cells), all in the
normalised space of ``cqtd.learning.normalizer``:

* trajectories ``x``: (B, L, C), channel layout ``ModelConfig.channel_names``;
* diffusion steps ``k``: (B,) int64, or a Python int for the whole batch, 0 <= k < K;
* height maps: (B, 2, W, W): channel 0 the normalised elevation (0 where unknown), channel 1
  the unknown mask (1 = unknown);
* ``start``: (B, 3) normalised (x, y) and yaw psi in rad;
* ``goal``: (B, 4) normalised (x, y), yaw psi in rad (0 where free) and has_yaw (1 or 0).
"""

import math
from typing import List, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F
from pydantic import Field, model_validator

from cqtd.config import StrictModel

#: The default trajectory channel layout: payload (x, y) in m, then cos/sin of the payload yaw
#: psi and of the two robots' headings h1, h2 (rad), all in the task's local frame.
DEFAULT_CHANNELS = ["x", "y", "cos_psi", "sin_psi", "cos_h1", "sin_h1", "cos_h2", "sin_h2"]

#: Start and goal pose features fed to the pose embedding (see ``pose_features``).
POSE_FEATURES = 9

#: The trajectory channels the local terrain sampling reads: the payload position and yaw.
LOCAL_CHANNELS = ("x", "y", "cos_psi", "sin_psi")


class ModelConfig(StrictModel):
    """Architecture of the denoiser and the data shapes it is built for (stored in config.json)."""

    horizon: int = Field(64, ge=2, le=4096, description="L, states per trajectory")
    channel_names: List[str] = Field(default_factory=lambda: list(DEFAULT_CHANNELS),
                                     min_length=1,
                                     description="C names, the trajectory channel layout")
    map_size: int = Field(64, ge=8, le=1024, description="W, cells per side of the height map")
    map_channels: int = Field(2, ge=1, le=16, description="elevation + unknown mask")
    encoder_width: int = Field(16, ge=1, le=512,
                               description="ResNet base width (64 in ResNet-18; 16 for CPU)")
    map_code_dim: int = Field(128, ge=1, le=4096, description="map code size")
    pose_embed_dim: int = Field(64, ge=1, le=4096, description="start/goal embedding size")
    step_embed_dim: int = Field(64, ge=2, le=4096, description="sinusoidal step embedding size")
    down_dims: List[int] = Field(default_factory=lambda: [64, 128, 256], min_length=1,
                                 description="U-Net channel widths per level")
    kernel_size: int = Field(5, ge=1, le=31, description="Conv1d kernel (odd)")
    n_groups: int = Field(8, ge=1, le=64, description="GroupNorm groups (U-Net and encoder)")
    local_features: int = Field(0, ge=0, le=256,
                                description="F, channels of the full-resolution terrain features "
                                            "sampled at each state (0 = off: the map code only)")
    local_offsets_m: List[float] = Field(
        default_factory=lambda: [-0.6, 0.0, 0.6], min_length=1, max_length=16,
        description="m along the payload axis from its centre where each state samples the "
                    "terrain features (default: robot 1, the payload centre, robot 2 for "
                    "SPEC 2's D = 1.20 m)")
    local_layers: int = Field(3, ge=1, le=8,
                              description="3x3 convolutions of the terrain feature net "
                                          "(receptive field 2 layers + 1 cells)")

    @property
    def channels(self) -> int:
        """C, the number of trajectory channels."""
        return len(self.channel_names)

    @model_validator(mode="after")
    def _consistent(self) -> "ModelConfig":
        if self.kernel_size % 2 != 1:
            raise ValueError("kernel_size %d must be odd" % self.kernel_size)
        if self.step_embed_dim % 2:
            raise ValueError("step_embed_dim %d must be even" % self.step_embed_dim)
        if len(set(self.channel_names)) != len(self.channel_names):
            raise ValueError("channel_names has duplicates: %s" % self.channel_names)
        levels = 2 ** (len(self.down_dims) - 1)
        if self.horizon % levels:
            raise ValueError("horizon %d must be divisible by 2^(len(down_dims) - 1) = %d"
                             % (self.horizon, levels))
        for d in self.down_dims:
            if d % self.n_groups:
                raise ValueError("down_dims entry %d is not divisible by n_groups %d"
                                 % (d, self.n_groups))
        if self.local_features:
            missing = [n for n in LOCAL_CHANNELS if n not in self.channel_names]
            if missing:
                raise ValueError("local_features needs the trajectory channels %s (missing %s)"
                                 % (list(LOCAL_CHANNELS), missing))
        return self

    @property
    def local_channels(self) -> int:
        """Extra U-Net input channels: F features at each of the sample points (0 when off)."""
        return self.local_features * len(self.local_offsets_m)


def _encoder_groups(channels: int, n_groups: int) -> int:
    """GroupNorm groups for `channels` encoder channels: n_groups where it divides, else the gcd."""
    return math.gcd(channels, n_groups)


# ----------------------------------------------------------------------------- map encoder


class BasicBlock(nn.Module):
    """ResNet BasicBlock (two 3x3 convolutions, identity or 1x1 projection shortcut), GroupNorm."""

    def __init__(self, c_in: int, c_out: int, stride: int, n_groups: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.norm1 = nn.GroupNorm(_encoder_groups(c_out, n_groups), c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.norm2 = nn.GroupNorm(_encoder_groups(c_out, n_groups), c_out)
        self.shortcut = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False),
                nn.GroupNorm(_encoder_groups(c_out, n_groups), c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return F.relu(out + self.shortcut(x))


class HeightMapEncoder(nn.Module):
    """ResNet-18 structure: 7x7/2 stem + 3x3/2 max-pool, four stages of two BasicBlocks
    (widths w, 2w, 4w, 8w; strides 1, 2, 2, 2), global average pooling, linear.

    (B, map_channels, W, W) -> (B, map_code_dim).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        w, g = config.encoder_width, config.n_groups
        self.stem = nn.Sequential(
            nn.Conv2d(config.map_channels, w, 7, stride=2, padding=3, bias=False),
            nn.GroupNorm(_encoder_groups(w, g), w), nn.ReLU(),
            nn.MaxPool2d(3, stride=2, padding=1))
        stages = []
        c_in = w
        for i, c_out in enumerate((w, 2 * w, 4 * w, 8 * w)):
            stride = 1 if i == 0 else 2
            stages += [BasicBlock(c_in, c_out, stride, g), BasicBlock(c_out, c_out, 1, g)]
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self.head = nn.Linear(c_in, config.map_code_dim)

    def forward(self, height: torch.Tensor) -> torch.Tensor:
        h = self.stages(self.stem(height))
        return self.head(h.mean(dim=(2, 3)))


class LocalTerrainNet(nn.Module):
    """Full-resolution terrain features: ``local_layers`` 3x3 convolutions (GroupNorm, Mish),
    no striding, so feature [i, j] describes the terrain around window cell [i, j].

    (B, map_channels, W, W) -> (B, local_features, W, W).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        f, layers, c_in = config.local_features, [], config.map_channels
        for _ in range(config.local_layers):
            layers += [nn.Conv2d(c_in, f, 3, padding=1), nn.GroupNorm(_encoder_groups(f, 4), f),
                       nn.Mish()]
            c_in = f
        self.net = nn.Sequential(*layers)

    def forward(self, height: torch.Tensor) -> torch.Tensor:
        return self.net(height)


class Condition(tuple):
    """What ``TrajectoryDenoiser.encode`` returns with local terrain on: (code (B, D), terrain
    features (B, F, W, W), window centre (B, 2) in task-frame metres). ``expand(n, -1)`` and
    ``shape`` behave as the plain code tensor's, so the sampler treats both alike."""

    __slots__ = ()

    def __new__(cls, code: torch.Tensor, features: torch.Tensor, centre: torch.Tensor):
        return super().__new__(cls, (code, features, centre))

    @property
    def shape(self):
        return self[0].shape

    def expand(self, n: int, *_rest) -> "Condition":
        code, feat, centre = self
        return Condition(code.expand(n, -1), feat.expand(n, -1, -1, -1), centre.expand(n, -1))


# ----------------------------------------------------------------------------- 1-D U-Net


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal embedding of the diffusion step: (B,) -> (B, dim)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=k.device, dtype=torch.float32)
                         * (-math.log(10000.0) / max(half - 1, 1)))
        arg = k.float()[:, None] * freq[None, :]
        return torch.cat((arg.sin(), arg.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, (B, c_in, T) -> (B, c_out, T)."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
                                   nn.GroupNorm(n_groups, c_out), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM between them: out = scale(code) * h + bias(code), plus a
    residual (1x1 convolution where the widths differ). x (B, c_in, T), code (B, D) -> (B, c_out, T).
    """

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int,
                 n_groups: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, kernel_size, n_groups),
                                     Conv1dBlock(c_out, c_out, kernel_size, n_groups)])
        self.c_out = c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        film = self.cond_encoder(code).reshape(code.shape[0], 2, self.c_out, 1)
        out = film[:, 0] * out + film[:, 1]
        out = self.blocks[1](out)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Temporal U-Net: (B, C, T) trajectory and (B, cond_dim) code -> (B, C, T) noise estimate.

    Levels follow ``down_dims``: each has two residual blocks and, except the last, a stride-2
    down-sampling; the up path mirrors it (two blocks and a transposed-convolution
    up-sampling per down-sampling), concatenating the skip of the same resolution.
    """

    def __init__(self, channels: int, cond_dim: int, down_dims: List[int], kernel_size: int,
                 n_groups: int, extra_in: int = 0) -> None:
        super().__init__()
        dims = [channels + extra_in] + list(down_dims)
        pairs = list(zip(dims[:-1], dims[1:]))

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                block(c_in, c_out), block(c_out, c_out),
                nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity()]))
        mid = dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(pairs[1:]):  # each undoes one down-sampling
            self.up.append(nn.ModuleList([
                block(2 * c_out, c_in), block(c_in, c_in),
                nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1)]))
        start = down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(start, start, kernel_size, n_groups),
                                   nn.Conv1d(start, channels, 1))

    def forward(self, x: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        skips = []
        for res1, res2, downsample in self.down:
            x = res2(res1(x, code), code)
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, code)
        for res1, res2, upsample in self.up:
            x = torch.cat((x, skips.pop()), dim=1)
            x = res2(res1(x, code), code)
            x = upsample(x)
        return self.final(x)


# ----------------------------------------------------------------------------- the denoiser


def pose_features(start: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Start (B, 3) and goal (B, 4) -> (B, 9) continuous features: start (x, y, cos psi,
    sin psi), goal (x, y, has_yaw cos psi, has_yaw sin psi, has_yaw). Angles go in as cos/sin
    so that psi and psi + 2 pi look alike."""
    has = goal[:, 3:4]
    return torch.cat((start[:, :2], torch.cos(start[:, 2:3]), torch.sin(start[:, 2:3]),
                      goal[:, :2], has * torch.cos(goal[:, 2:3]), has * torch.sin(goal[:, 2:3]),
                      has), dim=-1)


class TrajectoryDenoiser(nn.Module):
    """eps_theta(S_k, k | c), c = (H, x_start, x_goal) (paper Eq. 1).

    ``encode(height, start, goal)`` -> (B, map_code_dim + pose_embed_dim) condition code, done
    once per sampling call; ``denoise(x, k, cond_code)`` -> (B, L, C) noise estimate, once per
    diffusion step; ``forward`` does both.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        d = config.step_embed_dim
        self.step_encoder = nn.Sequential(SinusoidalPosEmb(d), nn.Linear(d, 4 * d), nn.Mish(),
                                          nn.Linear(4 * d, d))
        self.map_encoder = HeightMapEncoder(config)
        self.pose_encoder = nn.Sequential(nn.Linear(POSE_FEATURES, config.pose_embed_dim),
                                          nn.Mish(),
                                          nn.Linear(config.pose_embed_dim, config.pose_embed_dim))
        cond_dim = d + config.map_code_dim + config.pose_embed_dim
        self.unet = ConditionalUnet1D(config.channels, cond_dim, config.down_dims,
                                      config.kernel_size, config.n_groups,
                                      extra_in=config.local_channels)
        if config.local_features:
            self.local_net = LocalTerrainNet(config)
            names = list(config.channel_names)
            self._local_idx = [names.index(n) for n in LOCAL_CHANNELS]
            self.register_buffer("local_offsets", torch.tensor(config.local_offsets_m,
                                                               dtype=torch.float32))
            # (offset, scale) of x, y, cos psi, sin psi as the normaliser maps them, and the
            # window side (m): set by ``set_local_frame``, kept in the state dict
            self.register_buffer("local_frame", torch.tensor([[0.0, 0.0, 0.0, 0.0],
                                                              [1.0, 1.0, 1.0, 1.0]]))
            self.register_buffer("local_window_m", torch.tensor(16.0))

    def set_local_frame(self, traj_offset, traj_scale, window_m: float) -> None:
        """The normaliser's per-channel trajectory (offset, scale) and the height window's side
        (m), which map a normalised state to its place in the window (local terrain only)."""
        if not self.config.local_features:
            return
        idx = self._local_idx
        frame = torch.tensor([[float(traj_offset[i]) for i in idx],
                              [float(traj_scale[i]) for i in idx]])
        self.local_frame.copy_(frame)
        self.local_window_m.fill_(float(window_m))

    def local_terrain(self, x: torch.Tensor, features: torch.Tensor,
                      centre: torch.Tensor) -> torch.Tensor:
        """Terrain features at each state's sample points: x (B, L, C) normalised, features
        (B, F, W, W), centre (B, 2) m -> (B, F * P, L), P = len(local_offsets_m); points
        outside the window read 0."""
        off, scale = self.local_frame[0], self.local_frame[1]
        pose = x[..., self._local_idx] * scale + off  # (B, L, 4): x, y (m), cos, sin
        heading = pose[..., 2:4] / pose[..., 2:4].norm(dim=-1, keepdim=True).clamp_min(1e-6)
        pts = (pose[..., None, 0:2] + self.local_offsets[None, None, :, None]
               * heading[..., None, :])  # (B, L, P, 2) task-frame m
        grid = (pts - centre[:, None, None, :]) / (0.5 * self.local_window_m)
        # grid_sample: x indexes columns (task-frame x), y rows (task-frame y), as the window
        sampled = F.grid_sample(features, grid.to(features.dtype), mode="bilinear",
                                padding_mode="zeros", align_corners=False)  # (B, F, L, P)
        b, f, length, p = sampled.shape
        return sampled.permute(0, 1, 3, 2).reshape(b, f * p, length)

    def encode(self, height: torch.Tensor, start: torch.Tensor,
               goal: torch.Tensor) -> torch.Tensor:
        """Condition code of c: (B, 2, W, W), (B, 3), (B, 4) -> (B, map_code_dim + pose_embed_dim)."""
        expected = (self.config.map_channels, self.config.map_size, self.config.map_size)
        if tuple(height.shape[1:]) != expected:
            raise ValueError("height map shape %s, the model expects (B, %d, %d, %d)"
                             % (tuple(height.shape), *expected))
        code = torch.cat((self.map_encoder(height), self.pose_encoder(pose_features(start, goal))),
                         dim=-1)
        if not self.config.local_features:
            return code
        # the window is centred on the start-goal midpoint; the task frame starts at the start
        goal_xy = goal[:, :2] * self.local_frame[1, :2] + self.local_frame[0, :2]
        start_xy = start[:, :2] * self.local_frame[1, :2] + self.local_frame[0, :2]
        return Condition(code, self.local_net(height), 0.5 * (start_xy + goal_xy))

    def denoise(self, x: torch.Tensor, k, cond_code: torch.Tensor) -> torch.Tensor:
        """Noise estimate for S_k: x (B, L, C), k (B,) or int, code (B, D) -> (B, L, C).

        A code of batch 1 with one k for all serves the whole batch: the step embedding and
        every FiLM scale and bias are computed once and broadcast (the sampler's case)."""
        expected = (self.config.horizon, self.config.channels)
        if tuple(x.shape[1:]) != expected:
            raise ValueError("trajectory shape %s, the model expects (B, %d, %d)"
                             % (tuple(x.shape), *expected))
        k = torch.as_tensor(k, device=x.device)
        if k.ndim == 0:
            k = k.expand(cond_code.shape[0])
        elif cond_code.shape[0] == 1 and k.shape[0] > 1:
            cond_code = cond_code.expand(k.shape[0], -1)
        inp = x.transpose(1, 2)
        if isinstance(cond_code, Condition):
            cond_code, features, centre = cond_code
            if features.shape[0] != x.shape[0]:  # one condition for the whole batch
                features = features.expand(x.shape[0], -1, -1, -1)
                centre = centre.expand(x.shape[0], -1)
            inp = torch.cat((inp, self.local_terrain(x, features, centre)), dim=1)
        elif self.config.local_features:
            raise ValueError("this model samples local terrain: pass the Condition that "
                             "encode() returns")
        code = torch.cat((self.step_encoder(k), cond_code), dim=-1)
        return self.unet(inp, code).transpose(1, 2)

    def forward(self, x: torch.Tensor, k, height: torch.Tensor, start: torch.Tensor,
                goal: torch.Tensor) -> torch.Tensor:
        return self.denoise(x, k, self.encode(height, start, goal))


def parameter_counts(model: TrajectoryDenoiser) -> Tuple[int, int, int]:
    """(total, map encoder, U-Net) trainable parameter counts (the local terrain net, when
    there is one, counts in the total only)."""
    def count(m: nn.Module) -> int:
        return sum(p.numel() for p in m.parameters() if p.requires_grad)
    return count(model), count(model.map_encoder), count(model.unet)
