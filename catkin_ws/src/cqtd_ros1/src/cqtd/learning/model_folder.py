"""Model folders, training runs' resume state and model cards: the one place both trainers
(``cqtd.learning.train``, ``cqtd.learning.dqn_train``) and both model formats
(``cqtd.learning.checkpoint``, ``cqtd.planning.dqn.folder``) write and read them.

A model folder is a folder a person can read:

    model.pt      the network's state_dict (torch.save; loaded with weights_only=True)
    config.json   the format tag and what rebuilds the network (a ``StrictModel``)
    ...           files of the format's own (the diffusion model's normalizer.json)
    card.md       the model card (``model_card``): for people, optional for loading

A training run's folder holds ``train_state.pt`` -- everything a resumed run continues from
(weights, optimiser, step counters, RNG states), torch.save'd with tensors and plain Python
values only so that it loads with weights_only=True, replaced atomically -- and
``train_log.jsonl``, one JSON record a line (``RunFolder``).

Every problem is raised as the caller's error class (a ``ValueError``), naming the file and
what is wrong with it.
"""

import json
import os
from typing import Any, Callable, Dict, Iterable, Optional, Sequence, Tuple, Type, TypeVar

import numpy as np
import torch
from pydantic import ValidationError

from cqtd.config import StrictModel
from cqtd.io.atomic import replacing, write_text_atomic

MODEL_FILE, CONFIG_FILE, CARD_FILE = "model.pt", "config.json", "card.md"
STATE_FILE, LOG_FILE = "train_state.pt", "train_log.jsonl"
#: The repository root (this file is catkin_ws/src/cqtd_ros1/src/cqtd/learning/model_folder.py).
REPO_ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), *([".."] * 6)))
#: Where the shipped models are looked for instead of ``<repo>/models`` when set.
MODELS_ENV = "CQTD_MODELS_DIR"

C = TypeVar("C", bound=StrictModel)
M = TypeVar("M", bound=torch.nn.Module)


def default_model_dir(name: str) -> str:
    """``$CQTD_MODELS_DIR/<name>`` when that variable is set, else ``<repo>/models/<name>``."""
    root = os.environ.get(MODELS_ENV)
    return os.path.join(root, name) if root else os.path.join(REPO_ROOT, "models", name)


# ----------------------------------------------------------------------------- model folders


def write_model_folder(folder: str, net: torch.nn.Module, config: StrictModel, fmt: str,
                       card: str, error: Type[ValueError],
                       extra: Sequence[Tuple[str, Callable[[str], None]]] = ()) -> None:
    """Write a model folder (created if needed): model.pt, config.json, each ``(file name,
    writer(path))`` of ``extra``, card.md; each file is replaced atomically. ``config.format``
    must be ``fmt``, the layout this code writes."""
    if config.format != fmt:
        raise error("cannot write format %r; this code writes %r" % (config.format, fmt))
    os.makedirs(folder, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    with replacing(os.path.join(folder, MODEL_FILE)) as tmp:
        torch.save(state, tmp)
    write_text_atomic(os.path.join(folder, CONFIG_FILE), config.model_dump_json(indent=2) + "\n")
    for name, write in extra:
        write(os.path.join(folder, name))
    write_text_atomic(os.path.join(folder, CARD_FILE), card)


def read_folder_config(folder: str, config_cls: Type[C], fmt: str, error: Type[ValueError],
                       kind: str) -> C:
    """config.json of a model folder, validated as ``config_cls`` of format ``fmt``; ``kind``
    names the folder in the message when the file is missing ("every <kind> has one")."""
    path = os.path.join(folder, CONFIG_FILE)
    if not os.path.isfile(path):
        raise error("%s: missing (every %s has one)" % (path, kind))
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as err:
        raise error("%s: not readable JSON (%s)" % (path, err)) from err
    if not isinstance(data, dict):
        raise error("%s: expected a JSON object" % path)
    if data.get("format") != fmt:
        raise error("%s: unknown format version %r; this code reads %r"
                    % (path, data.get("format"), fmt))
    try:
        return config_cls.model_validate(data)
    except ValidationError as err:
        raise error("%s: invalid config: %s" % (path, " ".join(str(err).split()))) from err


def load_weights(folder: str, net: M, error: Type[ValueError]) -> M:
    """``net`` (built from the folder's config) with model.pt's state_dict loaded strictly;
    a missing, corrupt or ill-fitting file is an ``error`` naming it."""
    path = os.path.join(folder, MODEL_FILE)
    if not os.path.isfile(path):
        raise error("%s: missing (the weights)" % path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
        raise error("%s: corrupt or not a state_dict (%s: %s)"
                    % (path, type(err).__name__, err)) from err
    if not isinstance(state, dict):
        raise error("%s: holds a %s, expected a state_dict" % (path, type(state).__name__))
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise error("%s does not match the architecture in %s: %s"
                    % (path, CONFIG_FILE, " ".join(str(err).split()))) from err
    return net


def read_card(folder: str) -> str:
    """card.md of a model folder ("" when it has none)."""
    path = os.path.join(folder, CARD_FILE)
    if not os.path.isfile(path):
        return ""
    with open(path) as f:
        return f.read()


# ----------------------------------------------------------------------------- model cards


def model_card(title: str, intro: Sequence[str],
               sections: Sequence[Tuple[str, Sequence[str]]]) -> str:
    """A model card in Markdown: ``# title``, the intro lines, then per section ``## name``
    and its items as a bullet list; a blank line after each part."""
    lines = ["# " + title, ""] + list(intro) + [""]
    for name, items in sections:
        lines += ["## " + name] + ["- " + item for item in items] + [""]
    return "\n".join(lines)


def mean_or_na(values: Sequence[float]) -> str:
    """The mean to 4 decimals, "n/a" for no values (cards' loss summaries)."""
    return "%.4f" % float(np.mean(values)) if len(values) else "n/a"


# ----------------------------------------------------------------------------- training runs


def capture_rng(numpy_rng: Optional[np.random.Generator] = None,
                generators: Iterable[torch.Generator] = ()) -> Dict[str, Any]:
    """The RNG states a resumed run restores (``restore_rng``): torch's global one
    ("torch_rng"), ``generators``' ("generator", a list) and ``numpy_rng``'s ("numpy_rng",
    JSON), the parts given."""
    out = {"torch_rng": torch.get_rng_state()}  # type: Dict[str, Any]
    gens = [g.get_state() for g in generators]
    if gens:
        out["generator"] = gens
    if numpy_rng is not None:
        out["numpy_rng"] = json.dumps(numpy_rng.bit_generator.state)
    return out


def restore_rng(state: Dict[str, Any], numpy_rng: Optional[np.random.Generator] = None,
                generator: Optional[torch.Generator] = None, rank: int = 0) -> None:
    """Set the RNGs from a ``capture_rng`` record: torch's global one, ``generator`` from the
    record's ``rank``-th (the first where it holds fewer: a run resumed on more processes)
    and ``numpy_rng``."""
    if generator is not None:
        gens = state["generator"]
        generator.set_state(gens[rank] if rank < len(gens) else gens[0])
    if numpy_rng is not None:
        numpy_rng.bit_generator.state = json.loads(state["numpy_rng"])
    torch.set_rng_state(state["torch_rng"])


class RunFolder:
    """A training run's folder: ``train_state.pt`` to resume from and ``train_log.jsonl``.

    ``error`` is the trainer's error class; ``flag`` the command-line option that names the
    folder (for the message that refuses to overwrite a run).
    """

    def __init__(self, path: str, error: Type[ValueError], flag: str = "--out"):
        self.path, self.error, self.flag = path, error, flag
        self.state_path = os.path.join(path, STATE_FILE)
        self.log_path = os.path.join(path, LOG_FILE)

    def has_state(self) -> bool:
        return os.path.isfile(self.state_path)

    def refuse_overwrite(self, resume: bool) -> None:
        """A fresh start (not ``resume``) must not overwrite a saved state."""
        if not resume and self.has_state():
            raise self.error("%s holds a training state; pass --resume or choose another %s"
                             % (self.path, self.flag))

    def load_state(self) -> Optional[Dict[str, Any]]:
        """The saved state (None where there is none); an unreadable one is an error."""
        if not self.has_state():
            return None
        try:
            return torch.load(self.state_path, map_location="cpu", weights_only=True)
        except Exception as err:
            raise self.error("%s: cannot resume, unreadable (%s); delete it to start afresh"
                             % (self.state_path, err)) from err

    def save_state(self, state: Dict[str, Any]) -> None:
        """Replace train_state.pt atomically (the folder is created if needed)."""
        os.makedirs(self.path, exist_ok=True)
        with replacing(self.state_path) as tmp:
            torch.save(state, tmp)

    def clear_log(self) -> None:
        """A fresh start: the old run's log goes with its state."""
        if os.path.isfile(self.log_path):
            os.remove(self.log_path)

    def log(self, record: Dict[str, Any]) -> None:
        """Append one JSON line to train_log.jsonl."""
        with open(self.log_path, "a") as f:
            f.write(json.dumps(record) + "\n")
