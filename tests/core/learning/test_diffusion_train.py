"""Training, resuming and the checkpoint folder (cqtd.learning.train, cqtd.learning.checkpoint)."""

import json
import os
import shutil
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cqtd.learning import train as train_module  # noqa: E402
from cqtd.learning.checkpoint import (CheckpointError, load_checkpoint,  # noqa: E402
                                      read_config)
from cqtd.learning.model import ModelConfig  # noqa: E402
from cqtd.learning.schedule import (Inpainting, ScheduleConfig,  # noqa: E402
                                    conditional_sample, start_goal_pins)
from cqtd.learning.train import TrainConfig, TrainError, train  # noqa: E402

L, W = 16, 16
TINY = ModelConfig(horizon=L, map_size=W, encoder_width=4, map_code_dim=16, pose_embed_dim=16,
                   step_embed_dim=16, down_dims=[16, 32], n_groups=4)


def config(**kw):
    base = dict(model=TINY, steps=200, batch_size=16, lr=2e-3, checkpoint_every=100,
                val_every=100, val_batches=2, ema_decay=0.99)
    base.update(kw)
    return TrainConfig(**base)


def straight_lines(n, seed=0):
    """Straight payload paths from (0, 0) to a random goal on random flat-ish maps; the robots
    side by side (headings psi + pi/2)."""
    rng = np.random.default_rng(seed)
    goal_xy = rng.uniform(-3.0, 3.0, size=(n, 2))
    psi = np.arctan2(goal_xy[:, 1], goal_xy[:, 0])
    s = np.linspace(0.0, 1.0, L)[None, :, None]
    traj = np.zeros((n, L, 8), np.float32)
    traj[:, :, :2] = s * goal_xy[:, None, :]
    for c, ang in ((2, psi), (4, psi + np.pi / 2), (6, psi + np.pi / 2)):
        traj[:, :, c] = np.cos(ang)[:, None]
        traj[:, :, c + 1] = np.sin(ang)[:, None]
    height = np.zeros((n, 2, W, W), np.float32)
    height[:, 0] = rng.normal(0.0, 0.1, (n, W, W))
    start = np.stack([np.zeros(n), np.zeros(n), psi], 1).astype(np.float32)
    goal = np.stack([goal_xy[:, 0], goal_xy[:, 1], psi, np.ones(n)], 1).astype(np.float32)
    return {"height": height, "start": start, "goal": goal, "traj": traj}


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models run fastest (and alike on every machine) on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One 200-step run on 256 straight lines: (result, out_dir)."""
    torch.set_num_threads(1)
    out = str(tmp_path_factory.mktemp("run"))
    result = train(config(), straight_lines(256), straight_lines(32, seed=1), out,
                   progress=False, device="cpu")
    return result, out


def test_training_lowers_the_loss(trained):
    result, out = trained
    assert result.start_step == 0 and result.step == 200 and len(result.losses) == 200
    first, last = np.mean(result.losses[:20]), np.mean(result.losses[-20:])
    assert last < 0.7 * first, (first, last)
    assert [s for s, _ in result.val_losses] == [100, 200]
    assert result.val_losses[-1][1] < first
    with open(os.path.join(out, "train_log.jsonl")) as f:
        assert [json.loads(line)["step"] for line in f] == [100, 200]


def test_checkpoint_folder_loads_and_samples(trained):
    result, _ = trained
    ckpt = load_checkpoint(result.checkpoint_dir)
    assert sorted(os.listdir(result.checkpoint_dir)) == ["card.md", "config.json", "model.pt",
                                                         "normalizer.json"]
    assert ckpt.config.model == TINY and not ckpt.model.training
    assert "training samples: 256" in ckpt.card and "last 20" in ckpt.card
    data = straight_lines(2, seed=5)
    cond = {k: torch.from_numpy(v) for k, v in ckpt.normalizer.normalize_condition(
        data["height"], data["start"], data["goal"]).items()}
    mask, values = start_goal_pins(data["start"], data["goal"], L, TINY.channel_names)
    pins = Inpainting(torch.from_numpy(mask),
                      torch.from_numpy(ckpt.normalizer.normalize_traj(values)))
    out = conditional_sample(ckpt.model, cond, (2, L, 8), ckpt.schedule,
                             generator=torch.Generator().manual_seed(0), inpaint=pins)
    traj = ckpt.normalizer.unnormalize_traj(out.numpy())
    assert np.allclose(traj[:, 0, :2], data["start"][:, :2], atol=1e-5)
    assert np.allclose(traj[:, -1, :2], data["goal"][:, :2], atol=1e-5)


def test_ema_differs_from_the_raw_weights(trained):
    result, out = trained
    state = torch.load(os.path.join(out, "train_state.pt"), weights_only=True)
    assert state["step"] == 200
    shipped = torch.load(os.path.join(result.checkpoint_dir, "model.pt"), weights_only=True)
    assert shipped.keys() == state["model"].keys()
    for key in shipped:
        assert torch.equal(shipped[key], state["ema"][key])
    diff = max((shipped[k] - state["model"][k]).abs().max().item() for k in shipped)
    assert diff > 1e-4


def test_resume_continues_the_step_count_and_matches_one_run(tmp_path):
    data = straight_lines(64)
    short = dict(batch_size=8, checkpoint_every=10, val_every=1000)
    first = train(config(steps=20, **short), data, None, str(tmp_path / "a"), progress=False)
    assert first.step == 20
    resumed = train(config(steps=30, **short), data, None, str(tmp_path / "a"), progress=False)
    assert resumed.start_step == 20 and resumed.step == 30 and len(resumed.losses) == 30
    assert resumed.losses[:20] == first.losses
    straight = train(config(steps=30, **short), data, None, str(tmp_path / "b"), progress=False)
    assert np.allclose(resumed.losses, straight.losses, rtol=1e-4)
    a = torch.load(str(tmp_path / "a" / "model" / "model.pt"), weights_only=True)
    b = torch.load(str(tmp_path / "b" / "model" / "model.pt"), weights_only=True)
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)
    # resume=False starts afresh
    fresh = train(config(steps=5, **short), data, None, str(tmp_path / "a"), resume=False,
                  progress=False)
    assert fresh.start_step == 0 and len(fresh.losses) == 5


def test_a_time_limit_stops_with_a_saved_run_that_resumes_to_the_same_model(tmp_path):
    data = straight_lines(64)
    short = dict(batch_size=8, checkpoint_every=1000, val_every=1000)
    cut = train(config(steps=30, **short), data, None, str(tmp_path / "a"), progress=False,
                time_limit_s=0.0)                  # out of time after the first step
    assert cut.step == 1 and len(cut.losses) == 1
    assert (tmp_path / "a" / "model" / "model.pt").is_file()
    log = (tmp_path / "a" / "train_log.jsonl").read_text()
    assert '"stopped": "time limit 0 s"' in log
    resumed = train(config(steps=30, **short), data, None, str(tmp_path / "a"), progress=False)
    assert resumed.start_step == 1 and resumed.step == 30
    straight = train(config(steps=30, **short), data, None, str(tmp_path / "b"), progress=False,
                     time_limit_s=3600.0)         # never reached: the whole run
    assert straight.step == 30
    assert np.allclose(resumed.losses, straight.losses, rtol=1e-4)
    a = torch.load(str(tmp_path / "a" / "model" / "model.pt"), weights_only=True)
    b = torch.load(str(tmp_path / "b" / "model" / "model.pt"), weights_only=True)
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)


def test_resume_refuses_another_architecture(tmp_path):
    data = straight_lines(32)
    train(config(steps=2, batch_size=8), data, None, str(tmp_path), progress=False)
    other = TINY.model_copy(update={"down_dims": [16, 16]})
    with pytest.raises(TrainError, match="another model or schedule"):
        train(config(steps=4, batch_size=8, model=other), data, None, str(tmp_path),
              progress=False)


def test_bad_training_data_is_a_clear_error(tmp_path):
    data = straight_lines(8)
    bad = dict(data, traj=data["traj"][:, :10])
    with pytest.raises(TrainError, match="traj has shape"):
        train(config(steps=1), bad, None, str(tmp_path), progress=False)
    with pytest.raises(TrainError, match="fewer than one batch"):
        train(config(steps=1, batch_size=16), data, None, str(tmp_path), progress=False)


def test_mirror_trains_on_every_sample_and_its_mirror(tmp_path):
    data = straight_lines(12, seed=2)
    cfg = config(steps=2, batch_size=16, val_every=1000, mirror=True)
    with pytest.raises(TrainError, match="12 training samples are fewer than one batch"):
        train(cfg.model_copy(update={"mirror": False}), data, None, str(tmp_path / "plain"),
              progress=False)
    res = train(cfg, data, None, str(tmp_path / "mirrored"), progress=False)
    ckpt = load_checkpoint(res.checkpoint_dir)
    assert "training samples: 12" in ckpt.card and "24 in all" in ckpt.card
    # the normaliser saw x and -x: its x range is centred on 0 (the data's alone is not)
    x = data["traj"][:, :, 0]
    assert abs(x.max() + x.min()) > 0.1
    assert abs(ckpt.normalizer.traj.offset[0]) < 1e-6
    with pytest.raises(TrainError, match="mirror: cannot mirror channels"):
        names = ["x", "y", "cos_psi", "sin_psi", "cos_h1", "sin_h1", "cos_h2", "yaw_rate"]
        train(cfg.model_copy(update={"model": TINY.model_copy(update={
            "channel_names": names})}), data, None, str(tmp_path / "odd"), progress=False)


def test_batch_mirror_is_the_copy_mirror_of_the_drawn_samples():
    """mirror_mode "batch": a mirrored sample of a normalised batch is the normalised mirror
    image (trajectory.mirror_samples) of the raw sample; the others are left as they were."""
    from cqtd.learning.normalizer import Normalizer
    from cqtd.learning.trajectory import mirror_samples
    data = straight_lines(32, seed=4)
    names = TINY.channel_names
    norm = Normalizer.fit(data, names, "minmax")
    batch = {k: torch.from_numpy(v) for k, v in norm.normalize_samples(data).items()}
    mirror = train_module.BatchMirror(norm, names)
    expected = {k: torch.from_numpy(np.asarray(v, np.float32)) for k, v in norm.normalize_samples(
        mirror_samples(data, names)).items()}
    whole = mirror.mirrored(batch)
    for k in train_module.KEYS:
        torch.testing.assert_close(whole[k], expected[k], atol=1e-5, rtol=1e-5)
    # the pose normaliser's inverse is exact
    np.testing.assert_allclose(norm.unnormalize_pose(norm.normalize_pose(data["goal"])),
                               data["goal"], atol=1e-5)
    gen = torch.Generator().manual_seed(3)
    flip = torch.rand(32, generator=torch.Generator().manual_seed(3)) < 0.5
    assert 0 < int(flip.sum()) < 32
    some = mirror(batch, gen)
    for k in train_module.KEYS:
        torch.testing.assert_close(some[k][flip], expected[k][flip], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(some[k][~flip], batch[k][~flip])
    assert not torch.equal(some["traj"], batch["traj"])   # the batch given is not written


def test_mirror_in_batches_trains_without_a_copy(tmp_path):
    data = straight_lines(12, seed=2)
    cfg = config(steps=3, batch_size=12, val_every=1000, mirror=True, mirror_mode="batch")
    res = train(cfg, data, None, str(tmp_path / "batch"), progress=False)
    ckpt = load_checkpoint(res.checkpoint_dir)
    assert "training samples: 12" in ckpt.card and "probability 1/2" in ckpt.card
    # the normaliser is fitted on the samples and their mirror images, as with "copy"
    assert abs(ckpt.normalizer.traj.offset[0]) < 1e-6
    copy_res = train(cfg.model_copy(update={"mirror_mode": "copy", "batch_size": 24}), data,
                     None, str(tmp_path / "copy"), progress=False)
    assert load_checkpoint(copy_res.checkpoint_dir).normalizer.to_dict() == \
        ckpt.normalizer.to_dict()
    with pytest.raises(TrainError, match="mirror: cannot mirror channels"):
        names = ["x", "y", "cos_psi", "sin_psi", "cos_h1", "sin_h1", "cos_h2", "yaw_rate"]
        train(cfg.model_copy(update={"model": TINY.model_copy(update={
            "channel_names": names})}), data, None, str(tmp_path / "odd"), progress=False)


def test_init_from_starts_from_the_checkpoint_and_keeps_its_normaliser(trained, tmp_path):
    result, _ = trained
    short = dict(steps=20, batch_size=8, checkpoint_every=10, val_every=1000)
    data = straight_lines(64, seed=3)
    data["traj"][:, :, :2] *= 2.0  # other position ranges: a refit normaliser would differ
    out = str(tmp_path / "tuned")
    tuned = train(config(**short), data, None, out, progress=False,
                  init_from=result.checkpoint_dir)
    scratch = train(config(**short), data, None, str(tmp_path / "scratch"), progress=False)
    assert tuned.init_from == result.checkpoint_dir and scratch.init_from == ""
    assert tuned.start_step == 0 and len(tuned.losses) == 20
    assert np.mean(tuned.losses[:5]) < 0.7 * np.mean(scratch.losses[:5])
    # one step at a negligible learning rate: the shipped (EMA) weights are the init's
    still = train(config(steps=1, batch_size=8, lr=1e-12, val_every=1000), data, None,
                  str(tmp_path / "still"), progress=False, init_from=result.checkpoint_dir)
    a = torch.load(os.path.join(result.checkpoint_dir, "model.pt"), weights_only=True)
    b = torch.load(os.path.join(still.checkpoint_dir, "model.pt"), weights_only=True)
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)
    with open(os.path.join(result.checkpoint_dir, "normalizer.json")) as f:
        original = f.read()
    with open(os.path.join(out, "model", "normalizer.json")) as f:
        assert f.read() == original
    ckpt = load_checkpoint(tuned.checkpoint_dir)
    assert ckpt.config.training["init_from"] == result.checkpoint_dir
    assert "initial weights: the EMA model of `%s`" % result.checkpoint_dir in ckpt.card
    assert "initial weights: random" in load_checkpoint(scratch.checkpoint_dir).card
    # a resume continues the same run and keeps the record
    resumed = train(config(**dict(short, steps=30)), data, None, out, progress=False)
    assert resumed.start_step == 20 and resumed.init_from == result.checkpoint_dir
    assert "initial weights: the EMA model of" in load_checkpoint(resumed.checkpoint_dir).card


def test_init_from_a_checkpoint_that_does_not_fit_is_a_clear_error(trained, tmp_path):
    result, _ = trained
    data = straight_lines(16)
    other = TINY.model_copy(update={"down_dims": [16, 16]})
    with pytest.raises(TrainError, match="its model config differs from this run's in "
                                         "down_dims"):
        train(config(steps=2, batch_size=8, model=other), data, None, str(tmp_path / "a"),
              progress=False, init_from=result.checkpoint_dir)
    with pytest.raises(TrainError, match="normalizer_mode meanstd"):
        train(config(steps=2, batch_size=8, normalizer_mode="meanstd"), data, None,
              str(tmp_path / "b"), progress=False, init_from=result.checkpoint_dir)
    with pytest.raises(TrainError, match="init-from: .*no such checkpoint folder"):
        train(config(steps=2, batch_size=8), data, None, str(tmp_path / "c"), progress=False,
              init_from=str(tmp_path / "nothing"))


def test_cli_init_from_takes_the_checkpoints_architecture(trained, tmp_path, monkeypatch,
                                                          capsys):
    result, _ = trained
    splits = {"train": straight_lines(32), "validation": straight_lines(8, seed=1)}
    monkeypatch.setattr(train_module, "_load_split", lambda d, split: splits[split])
    out = str(tmp_path / "run")
    args = ["--data", str(tmp_path), "--out", out, "--steps", "3", "--batch", "8",
            "--no-progress", "--init-from", result.checkpoint_dir]
    assert train_module.main(args) == 0
    ckpt = load_checkpoint(os.path.join(out, "model"))
    assert ckpt.config.model == TINY and ckpt.config.training["init_from"] == result.checkpoint_dir
    # --resume alone goes on with the run's own architecture (not the defaults, which the
    # saved state would refuse as "another model"), and keeps its init-from record
    resumed = args[:args.index("--steps")] + ["--steps", "5", "--batch", "8", "--no-progress",
                                              "--resume"]
    assert train_module.main(resumed) == 0, capsys.readouterr().err
    ckpt = load_checkpoint(os.path.join(out, "model"))
    assert ckpt.config.model == TINY and ckpt.config.training["init_from"] == result.checkpoint_dir
    assert "steps: 5 (this run from step 3)" in ckpt.card
    assert train_module.main(["--data", str(tmp_path), "--out", str(tmp_path / "r2"),
                              "--init-from", str(tmp_path / "nothing")]) == 2
    assert "init-from:" in capsys.readouterr().err


# ----------------------------------------------------------------------------- distillation


def draw(ckpt, steps, cond, seed=0):
    """Samples of a checkpoint's model with ``steps`` DDIM steps, the planner's pins."""
    b = cond["height"].shape[0]
    mask = train_module.pin_mask(cond["goal"], (b, L, 8), TINY.channel_names)
    return conditional_sample(ckpt.model, cond, (b, L, 8), ckpt.schedule, steps=steps,
                              generator=torch.Generator().manual_seed(seed),
                              inpaint=Inpainting(mask, cond["traj"]))


def test_pin_mask_marks_what_the_planner_pins():
    goal = torch.tensor([[1.0, 2.0, 0.3, 1.0], [1.0, 2.0, 0.0, 0.0]])
    mask = train_module.pin_mask(goal, (2, L, 8), TINY.channel_names)
    assert mask[:, 0].all() and not mask[:, 1:-1].any()       # the start: pose and headings
    assert mask[:, -1, :2].all() and not mask[:, -1, 4:].any()  # the goal's position
    assert mask[0, -1, 2:4].all() and not mask[1, -1, 2:4].any()  # its yaw where it has one


def test_distillation_teaches_the_teachers_two_steps_in_one(trained, tmp_path):
    """A 5-step student of the 10-step teacher: where its one step lands comes closer to
    where the teacher's two land (the validation loss, fixed seed, falls from the teacher's
    own), and the student's checkpoint samples with 5 steps."""
    result, _ = trained
    student_cfg = config(steps=150, batch_size=16, lr=1e-4, val_every=1, val_batches=2,
                         distill_to=5, schedule=ScheduleConfig(num_inference_steps=5))
    out = str(tmp_path / "student")
    res = train(student_cfg.model_copy(update={"steps": 1, "lr": 1e-12}), straight_lines(256),
                straight_lines(32, seed=1), str(tmp_path / "still"), progress=False,
                init_from=result.checkpoint_dir)
    own = res.val_losses[0][1]  # the teacher itself taking one step for two
    res = train(student_cfg.model_copy(update={"val_every": 50}), straight_lines(256),
                straight_lines(32, seed=1), out, progress=False,
                init_from=result.checkpoint_dir)
    assert [s for s, _ in res.val_losses] == [50, 100, 150]
    assert res.val_losses[-1][1] < 0.8 * own, (res.val_losses, own)
    student = load_checkpoint(res.checkpoint_dir)
    assert student.schedule.config.num_inference_steps == 5
    assert student.config.training["distill_to"] == 5
    assert "progressive distillation of the initial model's 10-step" in student.card
    cond = {k: torch.from_numpy(v) for k, v in student.normalizer.normalize_samples(
        straight_lines(4, seed=7)).items()}
    assert torch.isfinite(draw(student, None, cond)).all()
    # a resume finds its teacher again and goes on
    more = train(student_cfg.model_copy(update={"steps": 160, "val_every": 50}),
                 straight_lines(256), None, out, progress=False)
    assert more.start_step == 150 and more.step == 160


def test_distillation_settings_that_cannot_work_are_clear_errors(trained, tmp_path):
    result, _ = trained
    data = straight_lines(16)

    def run(name, init_from=result.checkpoint_dir, **kw):
        train(config(steps=2, batch_size=8, **kw), data, None, str(tmp_path / name),
              progress=False, init_from=init_from)
    with pytest.raises(TrainError, match="needs init_from"):
        run("a", init_from=None, distill_to=5, schedule=ScheduleConfig(num_inference_steps=5))
    with pytest.raises(TrainError, match="num_inference_steps is 10, must be 5"):
        run("b", distill_to=5)
    with pytest.raises(TrainError, match="the teacher's 120 steps exceed K = 100"):
        run("c", distill_to=60, schedule=ScheduleConfig(num_inference_steps=60))
    with pytest.raises(TrainError, match="2 steps at least"):
        run("d", distill_to=1, schedule=ScheduleConfig(num_inference_steps=1))
    leading = ScheduleConfig(timestep_spacing="leading")  # 90, 80, ..., 0 vs 80, 60, ..., 0
    teacher = train(config(steps=2, batch_size=8, schedule=leading), data, None,
                    str(tmp_path / "leading"), progress=False)
    with pytest.raises(TrainError, match="not every other one of the teacher's"):
        run("e", init_from=teacher.checkpoint_dir, distill_to=5,
            schedule=leading.model_copy(update={"num_inference_steps": 5}))


def test_cli_distill_to(trained, tmp_path, monkeypatch, capsys):
    result, _ = trained
    splits = {"train": straight_lines(32), "validation": straight_lines(8, seed=1)}
    monkeypatch.setattr(train_module, "_load_split", lambda d, split: splits[split])
    out = str(tmp_path / "run")
    args = ["--data", str(tmp_path), "--out", out, "--steps", "3", "--batch", "8",
            "--no-progress", "--init-from", result.checkpoint_dir, "--distill-to", "5"]
    assert train_module.main(args) == 0
    ckpt = load_checkpoint(os.path.join(out, "model"))
    assert ckpt.config.schedule.num_inference_steps == 5
    assert ckpt.config.training["distill_to"] == 5
    assert train_module.main(["--data", str(tmp_path), "--out", str(tmp_path / "r2"),
                              "--distill-to", "5"]) == 2
    assert "--distill-to needs --init-from" in capsys.readouterr().err
    # a teacher whose sampler lists its own steps: the student's follow the spacing rule
    listed = str(tmp_path / "listed")
    shutil.copytree(result.checkpoint_dir, listed)
    edit_config(listed, lambda c: c["schedule"].update(num_inference_steps=2, timesteps=[60, 20]))
    out3 = str(tmp_path / "r3")
    assert train_module.main(["--data", str(tmp_path), "--out", out3, "--steps", "2", "--batch",
                              "8", "--no-progress", "--init-from", listed,
                              "--distill-to", "5"]) == 0
    student = load_checkpoint(os.path.join(out3, "model"))
    assert student.config.schedule.timesteps is None
    assert student.schedule.timesteps == [99, 79, 59, 39, 19]


# ----------------------------------------------------------------------------- loading errors


@pytest.fixture
def folder(trained, tmp_path):
    """A copy of the trained checkpoint folder to break."""
    dst = str(tmp_path / "ckpt")
    shutil.copytree(trained[0].checkpoint_dir, dst)
    return dst


def edit_config(folder, fn):
    path = os.path.join(folder, "config.json")
    with open(path) as f:
        data = json.load(f)
    fn(data)
    with open(path, "w") as f:
        json.dump(data, f)


def test_missing_folder(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint folder"):
        load_checkpoint(str(tmp_path / "nowhere"))


@pytest.mark.parametrize("name", ["model.pt", "normalizer.json", "config.json"])
def test_each_missing_file_is_named(folder, name):
    os.remove(os.path.join(folder, name))
    with pytest.raises(CheckpointError, match=name.replace(".", r"\.") + ": missing"):
        load_checkpoint(folder)


def test_card_is_optional(folder):
    os.remove(os.path.join(folder, "card.md"))
    assert load_checkpoint(folder).card == ""


def test_corrupt_weights(folder):
    path = os.path.join(folder, "model.pt")
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)
    with pytest.raises(CheckpointError, match=r"model\.pt: corrupt"):
        load_checkpoint(folder)
    with open(path, "wb") as f:
        f.write(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"model\.pt: corrupt"):
        load_checkpoint(folder)


def test_weights_that_do_not_fit_the_config(folder):
    edit_config(folder, lambda d: d["model"].update(down_dims=[16, 16]))
    with pytest.raises(CheckpointError, match=r"model\.pt does not match .*config\.json.*size"):
        load_checkpoint(folder)


def test_unknown_format_and_invalid_config(folder):
    edit_config(folder, lambda d: d.update(format="cqtd-diffusion/9"))
    with pytest.raises(CheckpointError, match="unknown format version 'cqtd-diffusion/9'"):
        load_checkpoint(folder)
    edit_config(folder, lambda d: d.update(format="cqtd-diffusion/1"))
    edit_config(folder, lambda d: d["model"].update(horizon=15))
    with pytest.raises(CheckpointError, match=r"config\.json: invalid config.*horizon"):
        load_checkpoint(folder)
    with open(os.path.join(folder, "config.json"), "w") as f:
        f.write("{not json")
    with pytest.raises(CheckpointError, match="not readable JSON"):
        read_config(folder)


def test_normalizer_channels_must_match(folder):
    edit_config(folder, lambda d: d["model"].update(
        channel_names=["x", "y", "c", "s", "c1", "s1", "c2", "s2"]))
    with pytest.raises(CheckpointError, match=r"normalizer\.json: channels"):
        load_checkpoint(folder)


# ----------------------------------------------------------------------------- CLI


def test_cli_trains_and_refuses_to_overwrite(tmp_path, monkeypatch, capsys):
    splits = {"train": straight_lines(32), "validation": straight_lines(8, seed=1)}
    monkeypatch.setattr(train_module, "_load_split", lambda d, split: splits[split])
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"model": json.loads(TINY.model_dump_json()), "val_every": 2}))
    out = str(tmp_path / "run")
    args = ["--data", str(tmp_path), "--out", out, "--steps", "3", "--batch", "8",
            "--config", str(cfg), "--no-progress"]
    assert train_module.main(args) == 0
    assert load_checkpoint(os.path.join(out, "model")).config.training["steps"] == 3
    assert train_module.main(args) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert train_module.main(args[:5] + ["5"] + args[6:] + ["--resume"]) == 0
    assert torch.load(os.path.join(out, "train_state.pt"), weights_only=True)["step"] == 5


def test_cli_without_the_dataset_module(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "cqtd.learning.dataset", None)  # import now fails
    assert train_module.main(["--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "load_shards is not available" in capsys.readouterr().err


def test_dataset_arrays_become_training_samples():
    n = 3
    arrays = {"height_map": np.zeros((n, 2, W, W), np.float32),
              "trajectory": np.ones((n, L, 8), np.float32),
              "goal_local": np.array([[2.0, 1.0, 0.5], [3.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
                                     np.float32),
              "goal_has_yaw": np.array([True, False, True]),
              "start": np.full((n, 3), 7.0), "map_seed": np.arange(n)}
    s = train_module.samples_from_dataset(arrays)
    assert sorted(s) == ["goal", "height", "start", "traj"]
    assert np.array_equal(s["start"], np.zeros((n, 3)))  # task frame: the start is the origin
    assert s["goal"].tolist()[1] == [3.0, 0.0, 0.0, 0.0] and s["goal"][0, 3] == 1.0
    assert s["traj"].dtype == np.float32 and s["traj"].shape == (n, L, 8)
    with pytest.raises(TrainError, match="goal_local"):
        train_module.samples_from_dataset({"height_map": arrays["height_map"],
                                           "trajectory": arrays["trajectory"],
                                           "goal_has_yaw": arrays["goal_has_yaw"]})
