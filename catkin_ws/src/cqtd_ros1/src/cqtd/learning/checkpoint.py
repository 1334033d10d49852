"""A diffusion checkpoint is a folder a person can read:

    model.pt          the denoiser's state_dict (torch.save; loaded with weights_only=True)
    config.json       format version, architecture / horizon / channel layout (``ModelConfig``),
                      noise schedule and sampler (``ScheduleConfig``), and a record of the
                      training settings
    normalizer.json   the normaliser statistics (``cqtd.learning.normalizer``)
    card.md           the model card: data, training run, measured results (for people; optional
                      for loading)

``load_checkpoint`` needs no dataset; every problem is a ``CheckpointError`` naming the file and
what is wrong with it. The folder's common parts are written and read by
``cqtd.learning.model_folder``.
"""

import os
from dataclasses import dataclass
from typing import Any, Dict

import torch
from pydantic import Field

from cqtd.config import StrictModel
from cqtd.learning.model import ModelConfig, TrajectoryDenoiser
from cqtd.learning.model_folder import (load_weights, read_card, read_folder_config,
                                        write_model_folder)
from cqtd.learning.normalizer import Normalizer
from cqtd.learning.schedule import DiffusionSchedule, ScheduleConfig

#: The folder layout version this code writes and reads.
FORMAT = "cqtd-diffusion/1"
NORMALIZER_FILE = "normalizer.json"


class CheckpointError(ValueError):
    """A checkpoint folder that is missing, incomplete, corrupt or incompatible."""


class ConditionConfig(StrictModel):
    """How the height-map condition H was cut from a map (``trajectory.height_window``): the
    planner must cut it the same way as the dataset did. Its cells per side are
    ``ModelConfig.map_size``."""

    window_m: float = Field(16.0, gt=0.0, le=200.0, description="m, side of the window")
    unknown_fill_m: float = Field(0.0, ge=-10.0, le=10.0,
                                  description="m relative to z_ref, unknown / off-map cells")


class CheckpointConfig(StrictModel):
    """config.json."""

    format: str = Field(FORMAT, description="layout version, " + FORMAT)
    model: ModelConfig
    schedule: ScheduleConfig
    condition: ConditionConfig = Field(default_factory=ConditionConfig)
    training: Dict[str, Any] = Field(default_factory=dict,
                                     description="record of the training settings")


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A loaded checkpoint: the denoiser (eval mode, on ``device``), its schedule, normaliser."""

    folder: str
    config: CheckpointConfig
    model: TrajectoryDenoiser
    schedule: DiffusionSchedule
    normalizer: Normalizer
    card: str


def save_checkpoint(folder: str, model: torch.nn.Module, config: CheckpointConfig,
                    normalizer: Normalizer, card: str = "") -> None:
    """Write the checkpoint folder (created if needed); each file is replaced atomically."""
    write_model_folder(folder, model, config, FORMAT, card, CheckpointError,
                       extra=[(NORMALIZER_FILE, normalizer.save)])


def read_config(folder: str) -> CheckpointConfig:
    """config.json of a checkpoint folder, validated."""
    return read_folder_config(folder, CheckpointConfig, FORMAT, CheckpointError, "checkpoint")


def load_checkpoint(folder: str, device="cpu") -> Checkpoint:
    """Load a checkpoint folder onto ``device`` (str or torch.device), checking compatibility."""
    if not os.path.isdir(folder):
        raise CheckpointError("%s: no such checkpoint folder" % folder)
    config = read_config(folder)

    norm_path = os.path.join(folder, NORMALIZER_FILE)
    if not os.path.isfile(norm_path):
        raise CheckpointError("%s: missing (the model needs its normaliser)" % norm_path)
    try:
        normalizer = Normalizer.load(norm_path)
    except (OSError, ValueError) as err:
        raise CheckpointError("%s: %s" % (norm_path, err)) from err
    if normalizer.channel_names != config.model.channel_names:
        raise CheckpointError("%s: channels %s do not match config.json's %s"
                              % (norm_path, normalizer.channel_names, config.model.channel_names))

    model = load_weights(folder, TrajectoryDenoiser(config.model), CheckpointError)
    model.to(device).eval()
    return Checkpoint(folder=folder, config=config, model=model,
                      schedule=DiffusionSchedule(config.schedule), normalizer=normalizer,
                      card=read_card(folder))
