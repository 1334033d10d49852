"""A diffusion checkpoint is a folder a person can read:

    model.pt          the denoiser's state_dict (torch.save; loaded with weights_only=True)
    config.json       format version, architecture / horizon / channel layout (``ModelConfig``),
                      noise schedule and sampler (``ScheduleConfig``), and a record of the
                      training settings
    normalizer.json   the normaliser statistics (``cqtd.learning.normalizer``)
    card.md           the model card: data, training run, measured results (for people; optional
                      for loading)

``load_checkpoint`` needs no dataset; every problem is a ``CheckpointError`` naming the file and
what is wrong with it.
"""

import json
import os
from dataclasses import dataclass
from typing import Any, Dict

import torch
from pydantic import Field, ValidationError

from cqtd.config import StrictModel
from cqtd.io.atomic import replacing, write_text_atomic
from cqtd.learning.model import ModelConfig, TrajectoryDenoiser
from cqtd.learning.normalizer import Normalizer
from cqtd.learning.schedule import DiffusionSchedule, ScheduleConfig

#: The folder layout version this code writes and reads.
FORMAT = "cqtd-diffusion/1"
MODEL_FILE, CONFIG_FILE, NORMALIZER_FILE, CARD_FILE = (
    "model.pt", "config.json", "normalizer.json", "card.md")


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
    if config.format != FORMAT:
        raise CheckpointError("cannot write format %r; this code writes %r"
                              % (config.format, FORMAT))
    os.makedirs(folder, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    with replacing(os.path.join(folder, MODEL_FILE)) as tmp:
        torch.save(state, tmp)
    write_text_atomic(os.path.join(folder, CONFIG_FILE), config.model_dump_json(indent=2) + "\n")
    normalizer.save(os.path.join(folder, NORMALIZER_FILE))
    write_text_atomic(os.path.join(folder, CARD_FILE), card)


def read_config(folder: str) -> CheckpointConfig:
    """config.json of a checkpoint folder, validated."""
    path = os.path.join(folder, CONFIG_FILE)
    if not os.path.isfile(path):
        raise CheckpointError("%s: missing (every checkpoint has one)" % path)
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as err:
        raise CheckpointError("%s: not readable JSON (%s)" % (path, err)) from err
    if not isinstance(data, dict):
        raise CheckpointError("%s: expected a JSON object" % path)
    if data.get("format") != FORMAT:
        raise CheckpointError("%s: unknown format version %r; this code reads %r"
                              % (path, data.get("format"), FORMAT))
    try:
        return CheckpointConfig.model_validate(data)
    except ValidationError as err:
        raise CheckpointError("%s: invalid config: %s" % (path, " ".join(str(err).split())))\
            from err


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

    model_path = os.path.join(folder, MODEL_FILE)
    if not os.path.isfile(model_path):
        raise CheckpointError("%s: missing (the weights)" % model_path)
    try:
        state = torch.load(model_path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
        raise CheckpointError("%s: corrupt or not a state_dict (%s: %s)"
                              % (model_path, type(err).__name__, err)) from err
    if not isinstance(state, dict):
        raise CheckpointError("%s: holds a %s, expected a state_dict"
                              % (model_path, type(state).__name__))
    model = TrajectoryDenoiser(config.model)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise CheckpointError("%s does not match the architecture in %s: %s"
                              % (model_path, CONFIG_FILE, " ".join(str(err).split()))) from err
    model.to(device).eval()

    card_path = os.path.join(folder, CARD_FILE)
    card = ""
    if os.path.isfile(card_path):
        with open(card_path) as f:
            card = f.read()
    return Checkpoint(folder=folder, config=config, model=model,
                      schedule=DiffusionSchedule(config.schedule), normalizer=normalizer,
                      card=card)
