"""cqtd.learning.model_folder: the model folders, run folders (resume state, log) and model
cards that both trainers and both model formats share."""

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cqtd.learning import model_folder  # noqa: E402
from cqtd.learning.model_folder import (RunFolder, capture_rng, load_weights,  # noqa: E402
                                        mean_or_na, model_card, read_card, read_folder_config,
                                        restore_rng, write_model_folder)
from cqtd.planning.dqn.folder import FORMAT, DQNConfig, DQNModelError  # noqa: E402


class Oops(ValueError):
    """The caller's error class."""


def test_a_model_folder_round_trips_with_its_extra_files_and_card(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    folder = str(tmp_path / "m")
    write_model_folder(folder, net, DQNConfig(), FORMAT, "# card\n", Oops,
                       extra=[("extra.txt", lambda p: open(p, "w").write("x"))])
    assert sorted(os.listdir(folder)) == ["card.md", "config.json", "extra.txt", "model.pt"]
    assert read_card(folder) == "# card\n"
    assert read_folder_config(folder, DQNConfig, FORMAT, Oops, "thing") == DQNConfig()
    other = load_weights(folder, torch.nn.Linear(3, 2), Oops)
    for a, b in zip(net.state_dict().values(), other.state_dict().values()):
        assert torch.equal(a, b)
    os.remove(os.path.join(folder, "card.md"))
    assert read_card(folder) == ""


def test_model_folder_problems_are_the_callers_error_naming_the_file(tmp_path):
    folder = str(tmp_path / "m")
    with pytest.raises(Oops, match="cannot write format 'x/1'"):
        write_model_folder(folder, torch.nn.Linear(1, 1), DQNConfig(format="x/1"), FORMAT, "",
                           Oops)
    write_model_folder(folder, torch.nn.Linear(3, 2), DQNConfig(), FORMAT, "", Oops)
    with pytest.raises(Oops, match=r"model\.pt does not match the architecture in config\.json"):
        load_weights(folder, torch.nn.Linear(3, 4), Oops)
    with pytest.raises(Oops, match="unknown format version 'cqtd-dqn/1'; this code reads 'y/2'"):
        read_folder_config(folder, DQNConfig, "y/2", Oops, "thing")
    with open(os.path.join(folder, "model.pt"), "wb") as f:
        f.write(b"not a pickle")
    with pytest.raises(Oops, match=r"model\.pt: corrupt or not a state_dict"):
        load_weights(folder, torch.nn.Linear(3, 2), Oops)
    torch.save([1, 2], os.path.join(folder, "model.pt"))
    with pytest.raises(Oops, match=r"model\.pt: holds a list, expected a state_dict"):
        load_weights(folder, torch.nn.Linear(3, 2), Oops)
    os.remove(os.path.join(folder, "model.pt"))
    with pytest.raises(Oops, match=r"model\.pt: missing \(the weights\)"):
        load_weights(folder, torch.nn.Linear(3, 2), Oops)
    os.remove(os.path.join(folder, "config.json"))
    with pytest.raises(Oops, match=r"config\.json: missing \(every thing has one\)"):
        read_folder_config(folder, DQNConfig, FORMAT, Oops, "thing")
    assert issubclass(DQNModelError, ValueError)


def test_a_run_folder_resumes_refuses_to_overwrite_and_logs(tmp_path):
    run = RunFolder(str(tmp_path / "run"), Oops, flag="--run-dir")
    assert run.load_state() is None and not run.has_state()
    run.refuse_overwrite(resume=False)                  # nothing there yet
    run.save_state({"step": 3, "w": torch.arange(4), "note": "x"})
    state = run.load_state()
    assert state["step"] == 3 and state["note"] == "x" and torch.equal(state["w"], torch.arange(4))
    run.refuse_overwrite(resume=True)
    with pytest.raises(Oops, match="holds a training state; pass --resume or choose another "
                                   "--run-dir"):
        run.refuse_overwrite(resume=False)
    run.log({"a": 1})
    run.log({"b": 2.5})
    with open(run.log_path) as f:
        assert [json.loads(line) for line in f] == [{"a": 1}, {"b": 2.5}]
    run.clear_log()
    assert not os.path.exists(run.log_path)
    run.clear_log()                                     # no log: nothing to do
    with open(run.state_path, "wb") as f:
        f.write(b"\x00 truncated")
    with pytest.raises(Oops, match="(?s)cannot resume, unreadable .*delete it to start afresh"):
        run.load_state()


def test_the_rng_states_restore_the_same_draws(tmp_path):
    torch.manual_seed(1)
    gens = [torch.Generator().manual_seed(7), torch.Generator().manual_seed(8)]
    rng = np.random.default_rng(3)
    run = RunFolder(str(tmp_path), Oops)
    run.save_state(capture_rng(numpy_rng=rng, generators=gens))  # through torch.save: weights_only
    want = (torch.rand(3), torch.rand(2, generator=gens[1]), rng.random(4))
    state = run.load_state()
    other_gen, other_rng = torch.Generator(), np.random.default_rng(99)
    restore_rng(state, numpy_rng=other_rng, generator=other_gen, rank=1)
    got = (torch.rand(3), torch.rand(2, generator=other_gen), other_rng.random(4))
    assert torch.equal(want[0], got[0]) and torch.equal(want[1], got[1])
    assert np.array_equal(want[2], got[2])
    restore_rng(state, generator=other_gen, rank=5)     # more processes now: the first state
    assert torch.equal(torch.rand(2, generator=other_gen),
                       torch.rand(2, generator=torch.Generator().manual_seed(7)))
    assert sorted(capture_rng()) == ["torch_rng"]


def test_model_card_layout():
    card = model_card("T", ["intro one", "intro two"], [("A", ["x", "y"]), ("B", [])])
    assert card == "# T\n\nintro one\nintro two\n\n## A\n- x\n- y\n\n## B\n"
    assert mean_or_na([]) == "n/a" and mean_or_na([1.0, 2.0]) == "1.5000"


def test_default_model_dir(monkeypatch, tmp_path):
    monkeypatch.delenv(model_folder.MODELS_ENV, raising=False)
    assert model_folder.default_model_dir("cqtd") == os.path.join(model_folder.REPO_ROOT,
                                                                  "models", "cqtd")
    assert os.path.isfile(os.path.join(model_folder.REPO_ROOT, "models", "cqtd", "model.pt"))
    monkeypatch.setenv(model_folder.MODELS_ENV, str(tmp_path))
    assert model_folder.default_model_dir("dqn") == os.path.join(str(tmp_path), "dqn")
