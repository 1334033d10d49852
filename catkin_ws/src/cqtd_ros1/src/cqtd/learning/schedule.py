"""The diffusion noise schedule and the sampler, apart from the denoiser.

Forward process (paper, section III): q(S_k | S_{k-1}) = N(sqrt(1 - beta_k) S_{k-1}, beta_k I),
k = 1..K, so that S_k = sqrt(abar_k) S_0 + sqrt(1 - abar_k) eps with abar_k = prod_{j<=k} (1 - beta_j)
(``DiffusionSchedule.add_noise``; the training target of Eq. 1 / Eq. 8 is that eps).

Reverse process: the paper's S_{k-1} = alpha_k (S_k - gamma_k eps_theta(S_k, k | c)) + sigma_k z.
``DiffusionSchedule.step`` implements it in the DDIM form (Song et al. 2021, Eq. 12), with
alpha_k = sqrt(abar_prev / abar_k), gamma_k = sqrt(1 - abar_k) - sqrt(abar_k (1 - abar_prev -
sigma_k^2) / abar_prev); eta = 0 is deterministic DDIM, eta = 1 with all K steps is DDPM
(ancestral sampling). The structure follows ``diffusers``' ``scheduling_ddim.py``
(``set_timesteps``, ``step``); indices here are 0-based: k = 0..K-1.

``conditional_sample`` writes the sampling loop out (as ``diffusion_policy``'s
``conditional_sample``), pins start and goal by inpainting (``jannerm/diffuser``'s
``apply_conditioning``) and optionally guides the last steps with the gradient of a cost.
"""

import math
from dataclasses import dataclass
from typing import Callable, List, Literal, Optional, Sequence

import numpy as np
import torch
from pydantic import Field, model_validator

from cqtd.config import StrictModel


class ScheduleConfig(StrictModel):
    """Noise schedule and sampler settings (stored in config.json)."""

    num_train_steps: int = Field(100, ge=2, le=10000, description="K, diffusion steps")
    beta_schedule: Literal["squaredcos_cap_v2", "linear"] = Field(
        "squaredcos_cap_v2", description="squared cosine (Nichol & Dhariwal) or linear betas")
    beta_start: float = Field(1e-4, gt=0.0, lt=1.0, description="linear schedule only")
    beta_end: float = Field(2e-2, gt=0.0, lt=1.0, description="linear schedule only")
    max_beta: float = Field(0.999, gt=0.0, lt=1.0, description="cap of the cosine betas")
    clip_sample: bool = Field(True, description="clip the predicted S_0 to +-clip_range")
    clip_range: float = Field(1.0, gt=0.0, description="normalised units")
    num_inference_steps: int = Field(10, ge=1, le=10000, description="DDIM steps at sampling")
    eta: float = Field(0.0, ge=0.0, le=1.0, description="DDIM noise (0 deterministic, 1 DDPM)")
    timestep_spacing: Literal["trailing", "leading"] = Field(
        "trailing", description="trailing starts sampling at k = K-1 (Lin et al. 2024)")
    timesteps: Optional[List[int]] = Field(
        None, description="the sampler's steps k, descending, for num_inference_steps (as "
                          "many as it says); None, or another step count asked for: spaced "
                          "by timestep_spacing")

    @model_validator(mode="after")
    def _timesteps_fit(self) -> "ScheduleConfig":
        t = self.timesteps
        if t is not None:
            if len(t) != self.num_inference_steps:
                raise ValueError("timesteps %s: %d steps, num_inference_steps is %d"
                                 % (t, len(t), self.num_inference_steps))
            if any(a <= b for a, b in zip(t, t[1:])) or not all(
                    0 <= k < self.num_train_steps for k in t):
                raise ValueError("timesteps %s must descend strictly within 0..K-1 = %d"
                                 % (t, self.num_train_steps - 1))
        return self


def make_betas(config: ScheduleConfig) -> torch.Tensor:
    """beta_k for k = 0..K-1, (K,) float64."""
    k = config.num_train_steps
    if config.beta_schedule == "linear":
        return torch.linspace(config.beta_start, config.beta_end, k, dtype=torch.float64)

    def alpha_bar(t: float) -> float:  # squared cosine, s = 0.008
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    return torch.tensor([min(1.0 - alpha_bar((i + 1) / k) / alpha_bar(i / k), config.max_beta)
                         for i in range(k)], dtype=torch.float64)


@dataclass(frozen=True)
class StepOutput:
    """One reverse step: prev_sample S_{k-1} and pred_original_sample (the estimate of S_0),
    both (B, L, C)."""

    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor


class DiffusionSchedule:
    """Betas, cumulative alphas, forward noising and the DDIM/DDPM reverse step."""

    def __init__(self, config: ScheduleConfig) -> None:
        self.config = config
        self.num_train_steps = config.num_train_steps
        self.betas = make_betas(config)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)  # abar_k, float64
        self.timesteps = []  # type: List[int]
        self.set_timesteps(config.num_inference_steps)

    # ------------------------------------------------------------------ forward process
    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """S_k = sqrt(abar_k) S_0 + sqrt(1 - abar_k) eps: x0, noise (B, L, C), k (B,) int64."""
        abar = self.alphas_cumprod.to(x0.device)[k].to(x0.dtype).reshape(-1, 1, 1)
        return abar.sqrt() * x0 + (1.0 - abar).sqrt() * noise

    # ------------------------------------------------------------------ reverse process
    def set_timesteps(self, num_inference_steps: int) -> None:
        """Choose the descending steps k the sampler visits (``self.timesteps``)."""
        n, k = num_inference_steps, self.num_train_steps
        if not 1 <= n <= k:
            raise ValueError("num_inference_steps %d must be in 1..K = %d" % (n, k))
        if self.config.timesteps is not None and n == len(self.config.timesteps):
            self.timesteps = list(self.config.timesteps)
            return
        if self.config.timestep_spacing == "trailing":
            steps = np.round(np.arange(k, 0, -k / n)).astype(np.int64) - 1
        else:
            steps = (np.arange(0, n) * (k // n)).round()[::-1].astype(np.int64)
        self.timesteps = [int(s) for s in steps]

    def previous_timestep(self, k: int) -> int:
        """The step after k in ``self.timesteps`` (-1 after the last: abar = 1, S_0 itself)."""
        i = self.timesteps.index(k)
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1

    def _abar(self, k: int) -> float:
        return float(self.alphas_cumprod[k]) if k >= 0 else 1.0

    def predict_x0(self, eps: torch.Tensor, k: int, x_k: torch.Tensor) -> torch.Tensor:
        """S_0 estimate (DDIM Eq. 9): (S_k - sqrt(1 - abar_k) eps) / sqrt(abar_k)."""
        abar = self._abar(k)
        return (x_k - math.sqrt(1.0 - abar) * eps) / math.sqrt(abar)

    def eps_from_x0(self, x0: torch.Tensor, k: int, x_k: torch.Tensor) -> torch.Tensor:
        """The eps for which ``predict_x0`` gives x0 (inverse of Eq. 9)."""
        abar = self._abar(k)
        return (x_k - math.sqrt(abar) * x0) / math.sqrt(1.0 - abar)

    def step(self, eps: torch.Tensor, k: int, x_k: torch.Tensor, eta: Optional[float] = None,
             generator: Optional[torch.Generator] = None) -> StepOutput:
        """One reverse step S_k -> S_{k_prev} (DDIM Eq. 12; the paper's
        S_{k-1} = alpha_k (S_k - gamma_k eps_theta) + sigma_k z).

        eps: (B, L, C) the denoiser's output at (x_k, k); eta: None for the config's.
        """
        eta = self.config.eta if eta is None else eta
        k_prev = self.previous_timestep(k)
        abar, abar_prev = self._abar(k), self._abar(k_prev)
        x0 = self.predict_x0(eps, k, x_k)
        if self.config.clip_sample:
            r = self.config.clip_range
            x0 = x0.clamp(-r, r)
            eps = self.eps_from_x0(x0, k, x_k)  # keep the direction consistent with the clip
        # sigma_k (DDIM Eq. 16): eta * sqrt((1 - abar_prev) / (1 - abar) * (1 - abar / abar_prev))
        sigma = eta * math.sqrt((1.0 - abar_prev) / (1.0 - abar) * (1.0 - abar / abar_prev))
        direction = math.sqrt(max(1.0 - abar_prev - sigma ** 2, 0.0)) * eps
        prev = math.sqrt(abar_prev) * x0 + direction
        if sigma > 0.0:
            z = torch.randn(x_k.shape, generator=generator, device=x_k.device, dtype=x_k.dtype)
            prev = prev + sigma * z
        return StepOutput(prev_sample=prev, pred_original_sample=x0)

    # ------------------------------------------------------------------ per-row steps
    def abar_at(self, k: torch.Tensor) -> torch.Tensor:
        """abar_k per row of a (B,) int64 tensor of steps (-1: 1, S_0 itself): (B, 1, 1)."""
        table = torch.cat((self.alphas_cumprod, torch.ones(1, dtype=self.alphas_cumprod.dtype)))
        return table.to(k.device)[k].reshape(-1, 1, 1)  # index -1 is the appended 1

    def ddim_jump(self, eps: torch.Tensor, k: torch.Tensor, x_k: torch.Tensor,
                  k_prev: torch.Tensor) -> torch.Tensor:
        """Deterministic DDIM (``step`` with eta 0, the S_0 estimate clipped the same way)
        from step k to step k_prev, each a (B,) int64 tensor, one pair per row (-1: S_0)."""
        a, a_prev = self.abar_at(k).to(x_k.dtype), self.abar_at(k_prev).to(x_k.dtype)
        x0 = (x_k - (1.0 - a).sqrt() * eps) / a.sqrt()
        if self.config.clip_sample:
            r = self.config.clip_range
            x0 = x0.clamp(-r, r)
            eps = (x_k - a.sqrt() * x0) / (1.0 - a).sqrt()
        return a_prev.sqrt() * x0 + (1.0 - a_prev).sqrt() * eps


# ----------------------------------------------------------------------------- inpainting


@dataclass(frozen=True)
class Inpainting:
    """Known entries of the trajectory: mask (B, L, C) bool, values (B, L, C) normalised.
    Calling it overwrites the masked entries of x (B, L, C) with the values (diffuser's
    ``apply_conditioning``)."""

    mask: torch.Tensor
    values: torch.Tensor

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(self.mask, self.values.to(x.dtype), x)

    def to(self, device) -> "Inpainting":
        return Inpainting(self.mask.to(device), self.values.to(device))


def start_goal_pins(start: np.ndarray, goal: np.ndarray, horizon: int,
                    channel_names: Sequence[str], pin_goal: bool = True):
    """Raw-space start/goal pins of a (B, L, C) trajectory: (mask, values) numpy arrays.

    start: (B, 3) payload (x, y, psi) at state 0; goal: (B, 4) (x, y, psi, has_yaw) at state L-1
    (m, rad, local frame). The first state's x, y, cos_psi, sin_psi are pinned; the last state's
    x, y when ``pin_goal``, and its cos_psi, sin_psi where has_yaw. Channels missing from
    ``channel_names`` are left free. Normalise ``values`` with the trajectory normaliser before
    building an ``Inpainting``.
    """
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    b, c = start.shape[0], len(channel_names)
    mask = np.zeros((b, horizon, c), dtype=bool)
    values = np.zeros((b, horizon, c), dtype=np.float32)
    index = {name: i for i, name in enumerate(channel_names)}

    def pin(state: int, name: str, value: np.ndarray, where: np.ndarray) -> None:
        if name in index:
            mask[where, state, index[name]] = True
            values[where, state, index[name]] = value[where]

    everyone = np.ones(b, dtype=bool)
    pin(0, "x", start[:, 0], everyone)
    pin(0, "y", start[:, 1], everyone)
    pin(0, "cos_psi", np.cos(start[:, 2]), everyone)
    pin(0, "sin_psi", np.sin(start[:, 2]), everyone)
    if pin_goal:
        pin(horizon - 1, "x", goal[:, 0], everyone)
        pin(horizon - 1, "y", goal[:, 1], everyone)
        has_yaw = goal[:, 3] > 0.5
        pin(horizon - 1, "cos_psi", np.cos(goal[:, 2]), has_yaw)
        pin(horizon - 1, "sin_psi", np.sin(goal[:, 2]), has_yaw)
    return mask, values


# ----------------------------------------------------------------------------- sampling


def _cost_gradient(cost_fn: Callable[[torch.Tensor], torch.Tensor],
                   x0: torch.Tensor) -> torch.Tensor:
    """d sum(cost(x0)) / d x0 for a cost (B,) of the predicted S_0 (B, L, C)."""
    with torch.enable_grad():
        x0 = x0.detach().requires_grad_(True)
        cost = cost_fn(x0)
        (grad,) = torch.autograd.grad(cost.sum(), x0)
    return grad


@torch.no_grad()
def conditional_sample(model, cond: dict, shape, schedule: DiffusionSchedule,
                       steps: Optional[int] = None, generator: Optional[torch.Generator] = None,
                       inpaint: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
                       guidance: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
                       guidance_scale: float = 0.1, guidance_steps: int = 3,
                       eta: Optional[float] = None, guidance_iters: int = 1,
                       guidance_max_step=None, x_init: Optional[torch.Tensor] = None,
                       init_step: Optional[int] = None) -> torch.Tensor:
    """Draw S_0 ~ p(S | c) by the reverse process, in normalised space.

    model: a ``TrajectoryDenoiser`` (``encode``, ``denoise``); cond: {"height": (B, 2, W, W),
    "start": (B, 3), "goal": (B, 4)} normalised tensors on the model's device (or batch 1:
    one condition, encoded once, for all B); shape: (B, L, C);
    steps: DDIM steps (None: the config's); generator: seeds the prior and any eta noise;
    inpaint: x -> x with the known entries overwritten (e.g. an ``Inpainting``), applied before
    every step and to the result; guidance: cost (B,) of the predicted S_0, its gradient
    (times ``guidance_scale``) moves S_0 during the last ``guidance_steps`` steps,
    ``guidance_iters`` times per step (the known entries re-pinned after each move); each
    move is clamped elementwise to +-``guidance_max_step`` (a float or a (C,) tensor, in
    normalised units) when given, so a steep cost cannot throw S_0 across the map.
    x_init, init_step: start from S_k = q(S_k | S_0 = x_init) at step ``init_step`` instead of
    from N(0, I) at the first step (SDEdit-style warm start; only the sampler's steps at or
    below ``init_step`` are run).
    Returns (B, L, C).
    """
    param = next(model.parameters())
    schedule.set_timesteps(schedule.config.num_inference_steps if steps is None else steps)
    code = model.encode(cond["height"], cond["start"], cond["goal"])  # c, once (batch 1:
    # one condition for the whole batch, broadcast by the denoiser)
    # p(S_K) = N(0, I)
    x = torch.randn(tuple(shape), generator=generator, device=param.device, dtype=param.dtype)
    timesteps = list(schedule.timesteps)
    if x_init is not None and init_step is not None:
        timesteps = [k for k in timesteps if k <= init_step] or timesteps[-1:]
        k0 = torch.full((x.shape[0],), timesteps[0], dtype=torch.long, device=x.device)
        x = schedule.add_noise(x_init.to(x.dtype), x, k0)
    n = len(timesteps)
    for i, k in enumerate(timesteps):
        if inpaint is not None:
            x = inpaint(x)  # start/goal pinned (apply_conditioning)
        eps = model.denoise(x, k, code)  # eps_theta(S_k, k | c)
        if guidance is not None and i >= n - guidance_steps:
            # cost guidance on the S_0 estimate; eps re-derived so the step moves towards it
            x0 = schedule.predict_x0(eps, k, x)
            for _ in range(guidance_iters):
                move = guidance_scale * _cost_gradient(guidance, x0)
                if guidance_max_step is not None:
                    m = torch.as_tensor(guidance_max_step, dtype=move.dtype,
                                        device=move.device)
                    move = torch.maximum(torch.minimum(move, m), -m)
                x0 = x0 - move
                if inpaint is not None:
                    x0 = inpaint(x0)
            eps = schedule.eps_from_x0(x0, k, x)
        x = schedule.step(eps, k, x, eta=eta, generator=generator).prev_sample  # S_{k-1}
    if inpaint is not None:
        x = inpaint(x)
    return x
