"""The ``dqn`` Q-network and its input encoding."""

from typing import List

import numpy as np
import torch
import torch.nn as nn
from pydantic import Field

from cqtd.config import StrictModel
from cqtd.planning.dqn.actions import N_ACTIONS, N_FEATURES
from cqtd.planning.dqn.mdp import MDPConfig


class NetworkConfig(StrictModel):
    """The Q-network's architecture (stored in config.json)."""

    conv_channels: List[int] = Field(default_factory=lambda: [16, 32, 32], min_length=1,
                                     max_length=4, description="stride-2 3x3 conv widths")
    feature_dim: int = Field(64, ge=1, le=1024, description="embedding of the features")
    hidden_dim: int = Field(256, ge=1, le=4096, description="hidden layer of the heads")


class QNetwork(nn.Module):
    """Q(s, .) for a batch of observations: a small CNN over the height patch, an MLP over the
    features, joined into a dueling head (Q = V + A - mean A).

    Inputs: ``patch`` (B, 2, W, W) float (relative height / height_clip, unknown mask) and
    ``features`` (B, N_FEATURES) float. Output: (B, N_ACTIONS) Q-values.
    """

    def __init__(self, mdp: MDPConfig, net: NetworkConfig):
        super().__init__()
        layers: List[nn.Module] = []
        width, side = 2, mdp.patch_cells
        for c in net.conv_channels:
            layers += [nn.Conv2d(width, c, 3, stride=2, padding=1), nn.ReLU()]
            width, side = c, (side + 1) // 2
        self.conv = nn.Sequential(*layers, nn.Flatten())
        self.features = nn.Sequential(nn.Linear(N_FEATURES, net.feature_dim), nn.ReLU())
        joined = width * side * side + net.feature_dim
        self.value = nn.Sequential(nn.Linear(joined, net.hidden_dim), nn.ReLU(),
                                   nn.Linear(net.hidden_dim, 1))
        self.advantage = nn.Sequential(nn.Linear(joined, net.hidden_dim), nn.ReLU(),
                                       nn.Linear(net.hidden_dim, N_ACTIONS))

    def forward(self, patch: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        z = torch.cat([self.conv(patch), self.features(features)], dim=1)
        a = self.advantage(z)
        return self.value(z) + a - a.mean(dim=1, keepdim=True)


def patch_tensor(patch: np.ndarray) -> torch.Tensor:
    """The network's (B, 2, W, W) float input from int8 patches (B, W, W) (-128 = unknown)."""
    q = torch.from_numpy(np.ascontiguousarray(patch)).float()
    unknown = (q == -128.0).float()
    return torch.stack([q * (1.0 - unknown) / 127.0, unknown], dim=1)
