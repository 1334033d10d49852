"""The diffusion model, its schedule, the sampler and the normaliser (cqtd.learning.model,
cqtd.learning.schedule, cqtd.learning.normalizer)."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cqtd.learning.model import ModelConfig, TrajectoryDenoiser, parameter_counts  # noqa: E402
from cqtd.learning.normalizer import Normalizer  # noqa: E402
from cqtd.learning.schedule import (DiffusionSchedule, Inpainting, ScheduleConfig,  # noqa: E402
                                    conditional_sample, start_goal_pins)

TINY = ModelConfig(horizon=16, map_size=16, encoder_width=4, map_code_dim=16, pose_embed_dim=16,
                   step_embed_dim=16, down_dims=[16, 32], n_groups=4)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models run fastest (and alike on every machine) on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny_model(seed=0):
    torch.manual_seed(seed)
    return TrajectoryDenoiser(TINY).eval()


def condition(b, cfg=TINY, seed=1):
    g = torch.Generator().manual_seed(seed)
    height = torch.randn(b, 2, cfg.map_size, cfg.map_size, generator=g)
    height[:, 1] = 0.0
    start = torch.tensor([[-0.5, 0.2, 0.3]]).repeat(b, 1)
    goal = torch.tensor([[0.6, -0.4, 1.2, 1.0]]).repeat(b, 1)
    return {"height": height, "start": start, "goal": goal}


# ----------------------------------------------------------------------------- model


@pytest.mark.parametrize("cfg", [TINY, ModelConfig()], ids=["tiny", "default"])
def test_denoiser_shapes(cfg):
    torch.manual_seed(0)
    model = TrajectoryDenoiser(cfg)
    b = 2
    cond = condition(b, cfg)
    code = model.encode(cond["height"], cond["start"], cond["goal"])
    assert code.shape == (b, cfg.map_code_dim + cfg.pose_embed_dim)
    x = torch.randn(b, cfg.horizon, cfg.channels)
    with torch.no_grad():
        eps = model.denoise(x, torch.tensor([3, 70]), code)
        eps_int = model.denoise(x, 5, code)
        eps_fwd = model(x, 5, cond["height"], cond["start"], cond["goal"])
    assert eps.shape == (b, cfg.horizon, cfg.channels) and torch.isfinite(eps).all()
    assert torch.allclose(eps_int, eps_fwd)
    assert not torch.allclose(eps, eps_int)  # the step embedding reaches the output
    total, enc, unet = parameter_counts(model)
    assert 0 < enc < total and 0 < unet < total


def test_denoiser_rejects_wrong_shapes():
    model = tiny_model()
    cond = condition(1)
    with pytest.raises(ValueError, match="trajectory shape"):
        model(torch.zeros(1, 15, 8), 0, cond["height"], cond["start"], cond["goal"])
    with pytest.raises(ValueError, match="height map shape"):
        model.encode(torch.zeros(1, 2, 8, 8), cond["start"], cond["goal"])


def test_condition_changes_the_output():
    model = tiny_model()
    cond = condition(1)
    x = torch.randn(1, 16, 8)
    with torch.no_grad():
        a = model(x, 10, cond["height"], cond["start"], cond["goal"])
        b = model(x, 10, -cond["height"], cond["start"], cond["goal"])
        c = model(x, 10, cond["height"], cond["start"], cond["goal"] * 0.5)
    assert not torch.allclose(a, b) and not torch.allclose(a, c)


@pytest.mark.parametrize("bad, match", [
    ({"horizon": 18, "down_dims": [16, 32, 64]}, "divisible by 2"),
    ({"kernel_size": 4}, "odd"),
    ({"down_dims": [10, 32]}, "n_groups"),
    ({"channel_names": ["x", "x"]}, "duplicates"),
    ({"unknown_key": 1}, "Extra inputs"),
])
def test_model_config_rejects(bad, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**dict(TINY.model_dump(), **bad))


def test_model_config_json_roundtrip():
    assert ModelConfig.model_validate_json(TINY.model_dump_json()) == TINY
    assert TINY.channels == 8


# ----------------------------------------------------------------------------- schedule


def test_cosine_schedule_and_forward_noising():
    s = DiffusionSchedule(ScheduleConfig())
    assert s.betas.shape == (100,)
    assert (s.betas > 0).all() and (s.betas <= 0.999).all()
    assert (s.betas[1:] >= s.betas[:-1]).all()          # squared cosine: increasing
    abar = s.alphas_cumprod
    assert abar[0] > 0.999 and abar[-1] < 1e-3          # nearly clean -> nearly pure noise
    x0 = torch.ones(4, 16, 8)
    noise = torch.randn(4, 16, 8, generator=torch.Generator().manual_seed(0))
    k = torch.tensor([0, 10, 50, 99])
    xk = s.add_noise(x0, noise, k)
    for i in range(4):
        expect = math.sqrt(abar[k[i]]) * x0[i] + math.sqrt(1 - abar[k[i]]) * noise[i]
        assert torch.allclose(xk[i], expect.float(), atol=1e-6)


def test_timestep_spacing():
    s = DiffusionSchedule(ScheduleConfig())
    s.set_timesteps(10)
    assert s.timesteps == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert s.previous_timestep(9) == -1
    lead = DiffusionSchedule(ScheduleConfig(timestep_spacing="leading"))
    lead.set_timesteps(10)
    assert lead.timesteps == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    with pytest.raises(ValueError, match="num_inference_steps"):
        s.set_timesteps(101)


def test_explicit_timesteps_serve_their_own_step_count():
    s = DiffusionSchedule(ScheduleConfig(num_inference_steps=4, timesteps=[87, 61, 37, 11]))
    assert s.timesteps == [87, 61, 37, 11] and s.previous_timestep(11) == -1
    s.set_timesteps(8)  # another count: the spacing rule
    assert s.timesteps == [99, 87, 74, 61, 49, 37, 24, 11]
    s.set_timesteps(4)
    assert s.timesteps == [87, 61, 37, 11]
    for bad, match in (([87, 61, 37], "3 steps, num_inference_steps is 4"),
                       ([87, 61, 61, 11], "descend strictly"),
                       ([100, 61, 37, 11], "within 0..K-1 = 99"),
                       ([87, 61, 37, -1], "within")):
        with pytest.raises(ValueError, match=match):
            ScheduleConfig(num_inference_steps=4, timesteps=bad)


def test_ddim_jump_is_the_deterministic_step_row_by_row():
    """Per-row steps (distillation's): each row as ``step`` with eta 0 would take it."""
    s = DiffusionSchedule(ScheduleConfig(num_inference_steps=4))  # 99, 74, 49, 24
    gen = torch.Generator().manual_seed(2)
    x, eps = torch.randn(3, 16, 8, generator=gen), torch.randn(3, 16, 8, generator=gen)
    k, prev = torch.tensor([99, 49, 24]), torch.tensor([74, 24, -1])
    out = s.ddim_jump(eps, k, x, prev)
    for i in range(3):
        one = s.step(eps[i:i + 1], int(k[i]), x[i:i + 1], eta=0.0).prev_sample
        assert torch.allclose(out[i:i + 1], one, atol=1e-5)
    assert s.abar_at(torch.tensor([-1, 0])).flatten().tolist() == pytest.approx(
        [1.0, float(s.alphas_cumprod[0])])


class OracleDenoiser(torch.nn.Module):
    """Knows S_0, so returns the exact eps of any S_k: the sampler must then give S_0 back."""

    def __init__(self, x0, schedule):
        super().__init__()
        self.x0, self.schedule = x0, schedule
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def encode(self, height, start, goal):
        return torch.zeros(height.shape[0], 1)

    def denoise(self, x, k, code):
        abar = float(self.schedule.alphas_cumprod[k])
        return (x - math.sqrt(abar) * self.x0) / math.sqrt(1 - abar)


@pytest.mark.parametrize("steps", [1, 3, 10])
def test_sampler_with_exact_noise_returns_the_clean_trajectory(steps):
    s = DiffusionSchedule(ScheduleConfig())
    x0 = torch.rand(2, 16, 8, generator=torch.Generator().manual_seed(3)) * 1.6 - 0.8
    out = conditional_sample(OracleDenoiser(x0, s), condition(2), x0.shape, s, steps=steps,
                             generator=torch.Generator().manual_seed(0))
    assert torch.allclose(out, x0, atol=1e-3)  # float32 / sqrt(abar_99) amplifies rounding


def test_a_warm_start_runs_only_the_late_steps_and_keeps_the_schedule():
    s = DiffusionSchedule(ScheduleConfig())
    x0 = torch.rand(2, 16, 8, generator=torch.Generator().manual_seed(3)) * 1.6 - 0.8
    oracle = OracleDenoiser(x0, s)
    seen = []
    denoise = oracle.denoise
    oracle.denoise = lambda x, k, code: seen.append(k) or denoise(x, k, code)
    out = conditional_sample(oracle, condition(2), x0.shape, s, steps=10,
                             generator=torch.Generator().manual_seed(0),
                             x_init=torch.zeros_like(x0), init_step=40)
    assert seen and max(seen) <= 40 and seen == sorted(seen, reverse=True)
    assert len(s.timesteps) == 10                 # the schedule itself is left as it was
    assert torch.allclose(out, x0, atol=1e-3)     # the exact denoiser still lands on S_0


#: Recorded once (torch 2.13 CPU) from the tiny seeded model; any change to the network, the
#: schedule or the sampler's arithmetic moves them.
#: tiny_model(0).denoise(randn seed 5, k = 50, code of condition(2)): eps[0, 0, :]
GOLDEN_EPS = [-0.131214, 0.045581, 0.191069, -0.350296, -0.382108, -0.027878, -0.491706, 0.028794]
#: golden_sample(clip=False), 3 DDIM steps (k = 99, 66, 32), seed 0: out[0, 1, :], out[1, 8, :]
GOLDEN_STATE_1 = [-11.1199, -3013.2913, 142.4709, 636.9542, 385.4896, 2388.8965, 3031.5593,
                  -206.0342]
GOLDEN_STATE_8 = [-900.3429, 1852.2958, 363.7891, 1933.8794, 2070.5483, 2461.7734, 140.8984,
                  2323.2932]


def golden_sample(eta=0.0, clip=True):
    cond = condition(2)
    mask, values = start_goal_pins(cond["start"].numpy(), cond["goal"].numpy(), 16,
                                   TINY.channel_names)
    inpaint = Inpainting(torch.from_numpy(mask), torch.from_numpy(values))
    s = DiffusionSchedule(ScheduleConfig(num_inference_steps=3, clip_sample=clip))
    out = conditional_sample(tiny_model(0), cond, (2, 16, 8), s, steps=3,
                             generator=torch.Generator().manual_seed(0), inpaint=inpaint,
                             eta=eta)
    return out, mask, values


def test_denoiser_golden_values():
    cond = condition(2)
    model = tiny_model(0)
    x = torch.randn(2, 16, 8, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        eps = model(x, 50, cond["height"], cond["start"], cond["goal"])
    assert np.allclose(eps[0, 0].numpy(), GOLDEN_EPS, atol=1e-5)


def test_sampler_golden_values():
    out, _, _ = golden_sample(clip=False)  # unclipped: every entry carries the network's output
    assert np.allclose(out[0, 1].numpy(), GOLDEN_STATE_1, rtol=1e-4, atol=1e-3)
    assert np.allclose(out[1, 8].numpy(), GOLDEN_STATE_8, rtol=1e-4, atol=1e-3)


def test_sampler_is_deterministic_and_pins_start_and_goal():
    out, mask, values = golden_sample()
    assert out.shape == (2, 16, 8) and torch.isfinite(out).all()
    assert out.abs().max() <= 1.0 + 1e-6  # clipped S_0 estimate, normalised units
    again, _, _ = golden_sample()
    assert torch.equal(out, again)
    # start: x, y, cos psi, sin psi of state 0; goal (with yaw): the same of state L-1
    assert mask.sum() == 2 * 8 and mask[:, 0, :4].all() and mask[:, -1, :4].all()
    assert torch.equal(out[torch.from_numpy(mask)], torch.from_numpy(values[mask]))
    assert out[0, 0, 2].item() == pytest.approx(math.cos(0.3), abs=1e-6)
    assert out[0, -1, :2].tolist() == pytest.approx([0.6, -0.4], abs=1e-6)


def test_one_condition_serves_the_whole_batch():
    """A batch-1 condition is encoded once and used for every trajectory: the same samples
    as that condition repeated."""
    one = {k: v[:1] for k, v in condition(2).items()}
    cond = {k: v.repeat(2, *([1] * (v.ndim - 1))) for k, v in one.items()}
    s = DiffusionSchedule(ScheduleConfig(num_inference_steps=3))

    def draw(c):
        return conditional_sample(tiny_model(0), c, (2, 16, 8), s, steps=3,
                                  generator=torch.Generator().manual_seed(0))
    assert torch.allclose(draw(one), draw(cond), atol=1e-5)


def test_a_batch_1_code_is_broadcast_by_the_denoiser():
    """Step embedding and FiLM computed once for the batch: the same noise estimate as the
    code repeated, with one k or one per row."""
    model = tiny_model(0)
    cond = condition(1)
    x = torch.randn(3, 16, 8, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        code = model.encode(cond["height"], cond["start"], cond["goal"])
        full = model.denoise(x, 50, code.expand(3, -1))
        assert torch.allclose(model.denoise(x, 50, code), full, atol=1e-6)
        assert torch.allclose(model.denoise(x, torch.full((3,), 50), code), full, atol=1e-6)


def test_stochastic_sampling_is_seeded():
    a, _, _ = golden_sample(eta=1.0)
    b, _, _ = golden_sample(eta=1.0)
    c, _, _ = golden_sample(eta=0.0)
    assert torch.equal(a, b) and not torch.allclose(a, c)


def test_goal_without_yaw_leaves_the_final_yaw_free():
    start = np.array([[0.0, 0.0, 0.5]])
    goal = np.array([[2.0, 1.0, 0.0, 0.0]])
    mask, values = start_goal_pins(start, goal, 16, TINY.channel_names)
    assert mask[0, 0, :4].all() and mask[0, -1, :2].all() and not mask[0, -1, 2:].any()
    assert values[0, -1, :2].tolist() == [2.0, 1.0]
    assert not mask[:, 1:-1].any() and not mask[..., 4:].any()  # robot headings stay free
    mask, _ = start_goal_pins(start, goal, 16, TINY.channel_names, pin_goal=False)
    assert not mask[0, -1].any()


def test_guidance_lowers_its_cost():
    cond = condition(2)
    s = DiffusionSchedule(ScheduleConfig())

    def cost(x0):  # sum of squared lateral offsets, per sample
        return (x0[..., 1] ** 2).sum(dim=1)

    kwargs = dict(steps=5, generator=None)
    plain = conditional_sample(tiny_model(0), cond, (2, 16, 8), s,
                               **dict(kwargs, generator=torch.Generator().manual_seed(0)))
    guided = conditional_sample(tiny_model(0), cond, (2, 16, 8), s, guidance=cost,
                                guidance_scale=0.2, guidance_steps=2,
                                **dict(kwargs, generator=torch.Generator().manual_seed(0)))
    assert cost(guided).sum() < 0.8 * cost(plain).sum()


# ----------------------------------------------------------------------------- normaliser


def samples(n=20, seed=0):
    rng = np.random.default_rng(seed)
    traj = rng.normal(size=(n, 16, 8)).astype(np.float32)
    traj[..., 0] = traj[..., 0] * 3.0 + 5.0
    traj[..., 2:] = np.clip(traj[..., 2:], -1, 1)
    height = rng.normal(1.0, 0.2, size=(n, 2, 16, 16)).astype(np.float32)
    height[:, 1] = 0.0
    height[0, 0, 0, 0] = np.nan
    height[1, 1, 2, 2] = 1.0   # masked: ignored by the fit, zero after normalising
    height[1, 0, 2, 2] = 50.0
    start = np.zeros((n, 3), np.float32)
    goal = np.concatenate([traj[:, -1, :2], np.zeros((n, 1)), np.ones((n, 1))],
                          axis=1).astype(np.float32)
    return {"traj": traj, "height": height, "start": start, "goal": goal}


@pytest.mark.parametrize("mode", ["minmax", "meanstd"])
def test_normalizer_fit_roundtrip_and_json(mode, tmp_path):
    data = samples()
    norm = Normalizer.fit(data, TINY.channel_names, mode)
    z = norm.normalize_traj(data["traj"])
    if mode == "minmax":
        assert z[..., :2].min() == pytest.approx(-1, abs=1e-5)
        assert z[..., :2].max() == pytest.approx(1, abs=1e-5)
    else:
        assert abs(z[..., 0].mean()) < 1e-4 and z[..., 0].std() == pytest.approx(1, abs=1e-3)
    assert np.array_equal(z[..., 2:], data["traj"][..., 2:])  # cos/sin unscaled
    assert np.allclose(norm.unnormalize_traj(z), data["traj"], atol=1e-5)
    zt = norm.normalize_traj(torch.from_numpy(data["traj"]))
    assert torch.is_tensor(zt) and np.allclose(zt.numpy(), z, atol=1e-6)
    path = str(tmp_path / "normalizer.json")
    norm.save(path)
    back = Normalizer.load(path)
    assert back.to_dict() == norm.to_dict()
    # start/goal xy share the trajectory's x, y statistics
    g = norm.normalize_pose(data["goal"])
    assert np.allclose(g[:, :2], z[:, -1, :2], atol=1e-5) and np.array_equal(g[:, 2:],
                                                                             data["goal"][:, 2:])


def test_normalizer_height_handles_unknown_cells():
    data = samples()
    norm = Normalizer.fit(data, TINY.channel_names)
    assert norm.height.offset[0] == pytest.approx(1.0, abs=0.02)  # the 50 m masked cell ignored
    h = norm.normalize_height(data["height"])
    assert np.isfinite(h).all()
    assert h[0, 0, 0, 0] == 0.0 and h[0, 1, 0, 0] == 1.0  # NaN -> 0, marked unknown
    assert h[1, 0, 2, 2] == 0.0 and h[1, 1, 2, 2] == 1.0
    assert abs(h[:, 0].mean()) < 0.05


def test_normalizer_height_in_blocks_and_in_place(monkeypatch):
    """Blocks and in-place writing change no value: the same windows as one whole-array pass,
    a copy by default, the caller's float32 array itself with inplace."""
    import cqtd.learning.normalizer as normalizer_module

    data = samples()
    norm = Normalizer.fit(data, TINY.channel_names)
    height = np.repeat(data["height"], 7, axis=0)        # 7 x the samples: several blocks
    whole = norm.normalize_height(height)
    monkeypatch.setattr(normalizer_module, "_HEIGHT_BLOCK", 3)
    blocks = norm.normalize_height(height)
    assert np.array_equal(blocks, whole) and blocks is not height
    assert not np.array_equal(height, whole, equal_nan=True)   # the input is untouched
    mine = height.copy()
    out = norm.normalize_height(mine, inplace=True)
    assert np.shares_memory(out, mine) and np.array_equal(mine, whole)
    again = norm.normalize_samples(dict(data, height=data["height"].astype(np.float64)),
                                   inplace=True)       # not float32: a copy all the same
    assert np.array_equal(again["height"], norm.normalize_height(data["height"]))


def test_normalizer_rejects_bad_json():
    norm = Normalizer.fit(samples(), TINY.channel_names)
    d = norm.to_dict()
    with pytest.raises(ValueError, match="format"):
        Normalizer.from_dict(dict(d, format="cqtd-normalizer/99"))
    bad = dict(d, traj={"offset": d["traj"]["offset"][:3], "scale": d["traj"]["scale"]})
    with pytest.raises(ValueError, match="entries"):
        Normalizer.from_dict(bad)
    with pytest.raises(ValueError, match="missing"):
        Normalizer.from_dict({k: v for k, v in d.items() if k != "height"})
