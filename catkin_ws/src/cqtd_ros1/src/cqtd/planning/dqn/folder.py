"""A ``dqn`` model is a folder a person can read (``<repo>/models/dqn`` by default, or
``$CQTD_MODELS_DIR/dqn``), written and read by ``cqtd.learning.model_folder``:

    model.pt      the Q-network's state_dict (torch.save; loaded with weights_only=True)
    config.json   format tag ``cqtd-dqn/1``, the MDP (``MDPConfig``), the network
                  (``NetworkConfig``) and a record of the training settings and results
    card.md       the model card: training run, hardware, measured validation success

Every problem loading it is a ``DQNModelError`` naming the file.
"""

import os
from typing import Any, Dict, Tuple

import torch.nn as nn
from pydantic import Field

from cqtd.config import StrictModel
from cqtd.learning import model_folder
from cqtd.planning.dqn.mdp import MDPConfig
from cqtd.planning.dqn.network import NetworkConfig, QNetwork

#: The folder layout version this code writes and reads.
FORMAT = "cqtd-dqn/1"


class DQNModelError(ValueError):
    """A DQN model folder that is missing, incomplete, corrupt or incompatible."""

class DQNConfig(StrictModel):
    """config.json of a DQN model folder."""

    format: str = Field(FORMAT, description="layout version, " + FORMAT)
    mdp: MDPConfig = Field(default_factory=MDPConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    training: Dict[str, Any] = Field(default_factory=dict,
                                     description="record of the training settings and results")

def default_model_dir() -> str:
    """``$CQTD_MODELS_DIR/dqn`` when that variable is set, else ``<repo>/models/dqn``."""
    return model_folder.default_model_dir("dqn")


def save_model(folder: str, net: nn.Module, config: DQNConfig, card: str = "") -> None:
    """Write a DQN model folder (created if needed); each file is replaced atomically."""
    model_folder.write_model_folder(folder, net, config, FORMAT, card, DQNModelError)


def read_config(folder: str) -> DQNConfig:
    """config.json of a DQN model folder, validated."""
    return model_folder.read_folder_config(folder, DQNConfig, FORMAT, DQNModelError,
                                           "DQN model folder")


def load_model(folder: str) -> Tuple[QNetwork, DQNConfig]:
    """The Q-network (eval mode, cpu) and config of a model folder, checked for compatibility."""
    if not os.path.isdir(folder):
        raise DQNModelError("%s: no such DQN model folder (train one with "
                            "`python -m cqtd.learning.dqn_train --out %s`)" % (folder, folder))
    config = read_config(folder)
    net = model_folder.load_weights(folder, QNetwork(config.mdp, config.network), DQNModelError)
    return net.eval(), config
