"""Local terrain in the denoiser (cqtd.learning.model, ``ModelConfig.local_features``): each state
of the noisy trajectory reads full-resolution terrain features where the robots and the payload
are, and the trained model keeps what it needs to find those places (the local frame buffers)."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cqtd.learning.checkpoint import load_checkpoint  # noqa: E402
from cqtd.learning.model import Condition, ModelConfig, TrajectoryDenoiser  # noqa: E402
from cqtd.learning.schedule import DiffusionSchedule, ScheduleConfig, conditional_sample  # noqa: E402
from cqtd.learning.train import TrainConfig, train  # noqa: E402

pytestmark = pytest.mark.core

W = 16
LOCAL = ModelConfig(horizon=16, map_size=W, encoder_width=4, map_code_dim=16, pose_embed_dim=16,
                    step_embed_dim=16, down_dims=[16, 32], n_groups=4, local_features=4)


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def model(cfg=LOCAL, seed=0):
    torch.manual_seed(seed)
    m = TrajectoryDenoiser(cfg).eval()
    m.set_local_frame([0.0] * 8, [1.0] * 8, 16.0)  # metres in, metres out; 1 m cells
    return m


def state(x, y, psi, length=16):
    """(1, L, 8): the payload standing at (x, y) with yaw psi for the whole horizon."""
    s = torch.zeros(1, length, 8)
    s[..., 0], s[..., 1] = x, y
    s[..., 2], s[..., 3] = math.cos(psi), math.sin(psi)
    s[..., 4], s[..., 6] = 1.0, 1.0
    return s


def bump(i, j):
    """(1, 1, W, W) features: 1 at window cell [row i, column j], 0 elsewhere."""
    f = torch.zeros(1, 1, W, W)
    f[0, 0, i, j] = 1.0
    return f


def cell_centre(i, j, window_m=16.0):
    """Task-frame (x, y) of window cell [i, j] around a centre at (0, 0) (trajectory.window_cell_centers)."""
    r = window_m / W
    return (j - (W - 1) / 2.0) * r, (i - (W - 1) / 2.0) * r


def test_each_point_reads_the_cell_it_stands_on():
    m = model()
    cx, cy = cell_centre(9, 4)  # row 9 = +y, column 4 = -x of the centre
    # payload 0.6 m ahead of the cell along +x: robot 1 (offset -0.6) stands on its centre
    got = m.local_terrain(state(cx + 0.6, cy, 0.0), bump(9, 4), torch.zeros(1, 2))
    assert got.shape == (1, 3, 16)
    np.testing.assert_allclose(got[0, :, 0].numpy(), [1.0, 0.4, 0.0], atol=1e-6)
    # the same with the payload turned to +y: robot 1 is 0.6 m behind along y
    got = m.local_terrain(state(cx, cy + 0.6, math.pi / 2), bump(9, 4), torch.zeros(1, 2))
    np.testing.assert_allclose(got[0, :, 0].numpy(), [1.0, 0.4, 0.0], atol=1e-6)
    # the window centre moves the cells: the same place in the task frame is another cell
    got = m.local_terrain(state(cx + 0.6 + 2.0, cy - 1.0, 0.0), bump(9, 4),
                          torch.tensor([[2.0, -1.0]]))
    np.testing.assert_allclose(got[0, :, 0].numpy(), [1.0, 0.4, 0.0], atol=1e-6)
    # outside the window: zero
    got = m.local_terrain(state(30.0, 0.0, 0.0), torch.ones(1, 1, W, W), torch.zeros(1, 2))
    assert float(got.abs().max()) == 0.0


def test_the_normaliser_frame_maps_normalised_states_to_metres():
    m = model()
    offset, scale = [1.0, -2.0, 0, 0, 0, 0, 0, 0], [4.0, 4.0, 1, 1, 1, 1, 1, 1]
    m.set_local_frame(offset, scale, 32.0)  # 2 m cells now
    cx, cy = cell_centre(9, 4, 32.0)
    x_n = state((cx + 0.6 - 1.0) / 4.0, (cy + 2.0) / 4.0, 0.0)
    got = m.local_terrain(x_n, bump(9, 4), torch.zeros(1, 2))
    np.testing.assert_allclose(got[0, :, 0].numpy(), [1.0, 0.7, 0.4], atol=1e-6)


def test_condition_batch_one_serves_the_whole_batch():
    m = model()
    g = torch.Generator().manual_seed(3)
    height = torch.randn(1, 2, W, W, generator=g)
    start, goal = torch.tensor([[0.0, 0.0, 0.2]]), torch.tensor([[3.0, 1.0, 0.5, 1.0]])
    code = m.encode(height, start, goal)
    assert isinstance(code, Condition) and code.shape == (1, 32)
    np.testing.assert_allclose(code[2].numpy(), [[1.5, 0.5]])  # the start-goal midpoint
    x = torch.randn(3, 16, 8, generator=g)
    with torch.no_grad():
        one = m.denoise(x, 50, code)
        full = m.denoise(x, 50, code.expand(3, -1))
    assert torch.allclose(one, full, atol=1e-6)
    with pytest.raises(ValueError, match="local terrain"):
        m.denoise(x, 50, code[0])


def test_the_terrain_under_the_trajectory_changes_the_output_and_trains():
    m = model()
    height = torch.randn(1, 2, W, W, generator=torch.Generator().manual_seed(4))
    start, goal = torch.tensor([[0.0, 0.0, 0.0]]), torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    x = state(0.0, 0.0, 0.0)
    with torch.no_grad():
        code = m.encode(height, start, goal)
        a = m.denoise(x, 10, code)
        # same global code, other local features: only the sampled terrain differs
        b = m.denoise(x, 10, Condition(code[0], code[1] + 1.0, code[2]))
    assert not torch.allclose(a, b)
    m.train()
    loss = m(x, torch.tensor([10]), height, start, goal).square().mean()
    loss.backward()
    assert all(p.grad is not None and float(p.grad.abs().sum()) > 0
               for p in m.local_net.parameters())


def test_trained_model_keeps_its_frame_and_samples(tmp_path):
    rng = np.random.default_rng(0)
    n, L = 64, 16
    goal_xy = rng.uniform(-3.0, 3.0, (n, 2))
    psi = np.arctan2(goal_xy[:, 1], goal_xy[:, 0])
    traj = np.zeros((n, L, 8), np.float32)
    traj[:, :, :2] = np.linspace(0, 1, L)[None, :, None] * goal_xy[:, None, :]
    for c, ang in ((2, psi), (4, psi), (6, psi)):
        traj[:, :, c], traj[:, :, c + 1] = np.cos(ang)[:, None], np.sin(ang)[:, None]
    data = {"height": np.zeros((n, 2, W, W), np.float32), "traj": traj,
            "start": np.stack([np.zeros(n), np.zeros(n), psi], 1).astype(np.float32),
            "goal": np.stack([goal_xy[:, 0], goal_xy[:, 1], psi, np.ones(n)], 1).astype(np.float32)}
    data["height"][:, 0] = rng.normal(0.0, 0.1, (n, W, W))
    cfg = TrainConfig(model=LOCAL, steps=20, batch_size=16, checkpoint_every=20, val_every=20,
                      val_batches=1, condition={"window_m": 12.0, "unknown_fill_m": 0.0})
    result = train(cfg, data, None, str(tmp_path), progress=False, device="cpu")
    ckpt = load_checkpoint(result.checkpoint_dir)
    frame = ckpt.model.local_frame.numpy()
    norm = ckpt.normalizer.traj
    np.testing.assert_allclose(frame[0], [norm.offset[i] for i in (0, 1, 2, 3)], rtol=1e-6)
    np.testing.assert_allclose(frame[1], [norm.scale[i] for i in (0, 1, 2, 3)], rtol=1e-6)
    assert float(ckpt.model.local_window_m) == 12.0
    cond = {"height": torch.zeros(1, 2, W, W), "start": torch.zeros(1, 3),
            "goal": torch.tensor([[0.5, 0.5, 0.0, 1.0]])}
    sched = DiffusionSchedule(ScheduleConfig(num_train_steps=20, num_inference_steps=4))
    out = conditional_sample(ckpt.model, cond, (5, L, 8), sched,
                             generator=torch.Generator().manual_seed(0))
    assert out.shape == (5, L, 8) and torch.isfinite(out).all()


def test_a_model_without_local_terrain_extends_to_one_that_computes_the_same():
    from cqtd.learning.train import extend_state_dict

    plain = model(LOCAL.model_copy(update={"local_features": 0}), seed=1)
    local = model(seed=2)
    local.load_state_dict(extend_state_dict(local, plain.state_dict()))
    g = torch.Generator().manual_seed(5)
    height = torch.randn(2, 2, W, W, generator=g)
    start, goal = torch.randn(2, 3, generator=g), torch.randn(2, 4, generator=g)
    x = torch.randn(2, 16, 8, generator=g)
    with torch.no_grad():
        want = plain(x, torch.tensor([5, 60]), height, start, goal)
        got = local(x, torch.tensor([5, 60]), height, start, goal)
    assert torch.allclose(got, want, atol=1e-6)
    # and the new weights are there to train: the terrain net reaches the output once they move
    with torch.no_grad():
        first = local.unet.down[0][0].blocks[0].block[0].weight
        first[:, 8:] = 0.1
        moved = local(x, torch.tensor([5, 60]), height, start, goal)
    assert not torch.allclose(moved, want, atol=1e-4)
