"""DDPM training objective, cosine noise schedule and DDIM sampler with classifier-free guidance.

Conventions: noise levels are integers t = 0..K-1; ``alpha_bar[t]`` is the signal fraction of
level t (``alpha_bar[0]`` close to 1, ``alpha_bar[K-1]`` close to 0) and the forward marginal is

    q(x_t | x_0) = N( sqrt(alpha_bar[t]) x_0, (1 - alpha_bar[t]) I ).

The network predicts the noise eps. A DDIM pass with S steps visits S levels from K-1 down to 0
and finally returns the predicted clean sample.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Callable

import torch

from deburr.models.errors import ConfigError


@dataclass
class DiffusionConfig:
    n_levels: int = 100  # K, number of DDPM noise levels
    schedule: str = "cosine"  # "cosine" (Nichol & Dhariwal) or "linear"
    cosine_s: float = 0.008
    max_beta: float = 0.999
    p_uncond: float = 0.1  # rate at which the conditioning is replaced by the null memory in training
    sample_steps: int = 25  # D_s, DDIM steps at inference
    guidance: float = 1.5  # classifier-free guidance scale w (1 = purely conditional)
    eta: float = 0.0  # DDIM stochasticity (0: deterministic given the initial noise)
    clip_x0: float = 1.0  # clip predicted x0 to [-c, c] in normalised units (data range is [-1, 1]; <= 0 disables)

    def validate(self) -> "DiffusionConfig":
        def need(cond: bool, field: str, allowed: str) -> None:
            if not cond:
                raise ConfigError(f"diffusion.{field} = {getattr(self, field)!r}: must be {allowed}")

        need(isinstance(self.n_levels, int) and 2 <= self.n_levels <= 10000, "n_levels", "an integer in [2, 10000]")
        need(self.schedule in ("cosine", "linear"), "schedule", "'cosine' or 'linear'")
        need(0 < self.cosine_s < 1, "cosine_s", "in (0, 1)")
        need(0 < self.max_beta < 1, "max_beta", "in (0, 1)")
        need(0 <= self.p_uncond < 1, "p_uncond", "in [0, 1)")
        need(isinstance(self.sample_steps, int) and 1 <= self.sample_steps <= self.n_levels, "sample_steps",
             f"an integer in [1, n_levels={self.n_levels}]")
        need(0 <= self.guidance <= 20, "guidance", "in [0, 20]")
        need(0 <= self.eta <= 1, "eta", "in [0, 1]")
        need(math.isfinite(self.clip_x0), "clip_x0", "a finite number (<= 0 disables clipping)")
        return self

    @classmethod
    def from_dict(cls, d: dict) -> "DiffusionConfig":
        known = {f.name for f in fields(cls)}
        bad = set(d) - known
        if bad:
            raise ConfigError(f"diffusion: unknown field(s) {sorted(bad)}; allowed: {sorted(known)}")
        return cls(**d).validate()

    def to_dict(self) -> dict:
        return asdict(self)


def cosine_alpha_bar(n_levels: int, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """alpha_bar (K,) float64 of the cosine schedule f(u) = cos^2((u + s)/(1 + s) pi/2), betas clipped."""
    u = torch.arange(n_levels + 1, dtype=torch.float64) / n_levels  # (K+1,)
    f = torch.cos((u + s) / (1 + s) * math.pi / 2) ** 2  # (K+1,)
    betas = (1 - f[1:] / f[:-1]).clamp(min=0.0, max=max_beta)  # (K,)
    return torch.cumprod(1 - betas, 0)  # (K,)


def linear_alpha_bar(n_levels: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> torch.Tensor:
    """alpha_bar (K,) float64 of the linear DDPM schedule, betas scaled to K levels."""
    scale = 1000.0 / n_levels
    betas = torch.linspace(scale * beta_start, min(scale * beta_end, 0.999), n_levels, dtype=torch.float64)
    return torch.cumprod(1 - betas, 0)  # (K,)


def ddim_timesteps(n_levels: int, steps: int) -> list[int]:
    """``steps`` distinct, decreasing noise levels from K-1 to 0 (evenly spaced)."""
    if not 1 <= steps <= n_levels:
        raise ValueError(f"steps={steps} must be in [1, n_levels={n_levels}]")
    if steps == 1:
        return [n_levels - 1]
    ts = torch.linspace(n_levels - 1, 0, steps, dtype=torch.float64).round().long().tolist()
    return ts


EpsFn = Callable[[torch.Tensor, int], torch.Tensor]  # (x (B, ...), level t shared by the batch) -> eps (B, ...)


class GaussianDiffusion:
    """Noise schedule, forward process, epsilon-matching loss and DDIM reverse process."""

    def __init__(self, cfg: DiffusionConfig):
        self.cfg = cfg.validate()
        if cfg.schedule == "cosine":
            ab = cosine_alpha_bar(cfg.n_levels, cfg.cosine_s, cfg.max_beta)
        else:
            ab = linear_alpha_bar(cfg.n_levels)
        self.alpha_bar = ab  # (K,) float64
        self.betas = 1 - ab / torch.cat([ab.new_ones(1), ab[:-1]])  # (K,)
        self.sqrt_ab = ab.sqrt().float()  # (K,)
        self.sqrt_1mab = (1 - ab).sqrt().float()  # (K,)

    @property
    def n_levels(self) -> int:
        return self.cfg.n_levels

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward marginal sample x_t = sqrt(ab) x0 + sqrt(1 - ab) eps; x0, noise (B, ...), t (B,)."""
        shape = (-1,) + (1,) * (x0.dim() - 1)
        return self.sqrt_ab[t].view(shape) * x0 + self.sqrt_1mab[t].view(shape) * noise

    def training_loss(
        self,
        model,
        x0: torch.Tensor,  # (B, T, 7) normalised clean trajectories
        memory: torch.Tensor,  # (B, M, d) conditioning memory
        generator: torch.Generator,
        p_uncond: float | None = None,
        t: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        drop: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Mean squared error between the true and predicted noise (scalar)."""
        B = x0.shape[0]
        p = self.cfg.p_uncond if p_uncond is None else p_uncond
        if t is None:
            t = torch.randint(0, self.n_levels, (B,), generator=generator)  # (B,)
        if noise is None:
            noise = torch.randn(x0.shape, generator=generator)  # (B, T, 7)
        if drop is None:
            drop = torch.rand(B, generator=generator) < p  # (B,)
        memory = torch.where(drop[:, None, None], model.null(B), memory)  # (B, M, d)
        x_t = self.q_sample(x0, t, noise)  # (B, T, 7)
        eps = model(x_t, t, memory)  # (B, T, 7)
        return F_mse(eps, noise)

    def ddim_step(
        self, x: torch.Tensor, eps: torch.Tensor, t: int, t_prev: int, eta: float = 0.0,
        generator: torch.Generator | None = None, clip_x0: float = 0.0,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One DDIM update from level t to t_prev (-1: clean). Returns (x_prev, x0_pred)."""
        ab = float(self.alpha_bar[t])
        ab_prev = float(self.alpha_bar[t_prev]) if t_prev >= 0 else 1.0
        x0 = (x - math.sqrt(1 - ab) * eps) / math.sqrt(ab)  # (B, ...)
        if clip_x0 > 0:
            x0 = x0.clamp(-clip_x0, clip_x0)
            eps = (x - math.sqrt(ab) * x0) / math.sqrt(1 - ab)
        if t_prev < 0:
            return x0, x0
        sigma = eta * math.sqrt((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev))
        x_prev = math.sqrt(ab_prev) * x0 + math.sqrt(max(1 - ab_prev - sigma**2, 0.0)) * eps
        if sigma > 0:
            x_prev = x_prev + sigma * torch.randn(x.shape, generator=generator, dtype=x.dtype)
        return x_prev, x0

    @torch.no_grad()
    def ddim_sample(
        self,
        eps_fn: EpsFn,
        x_T: torch.Tensor,  # (B, ...) initial noise
        steps: int | None = None,
        eta: float | None = None,
        generator: torch.Generator | None = None,
        clip_x0: float | None = None,
        return_intermediates: bool = False,
    ):
        """DDIM reverse pass over ``steps`` levels; returns x_0 (B, ...) [and [(t, x_t), ...]]."""
        steps = self.cfg.sample_steps if steps is None else steps
        eta = self.cfg.eta if eta is None else eta
        clip = self.cfg.clip_x0 if clip_x0 is None else clip_x0
        ts = ddim_timesteps(self.n_levels, steps)
        x = x_T
        inter = [(ts[0], x)]
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else -1
            eps = eps_fn(x, t)  # (B, ...)
            x, _ = self.ddim_step(x, eps, t, t_prev, eta, generator, clip)
            if t_prev >= 0:
                inter.append((t_prev, x))
        if return_intermediates:
            return x, inter
        return x


def guided_eps_fn(model, ctx_cond, ctx_null, guidance: float, levels: list[int]) -> EpsFn:
    """Classifier-free guided noise eps_u + w (eps_c - eps_u), guided and unguided in ONE forward.

    ``ctx_cond``/``ctx_null`` are DenoiserContexts of batch B, cached once per query. The
    adaLN modulation of every level in ``levels`` is computed up front in one batched call, so a
    denoising step runs only the decoder blocks. w = 1 (purely conditional) and w = 0 (purely
    unconditional) skip the pass they do not need.
    """
    from deburr.prior.model import DenoiserContext

    w = float(guidance)
    if w == 1.0:
        ctx, two = ctx_cond, False
    elif w == 0.0:
        ctx, two = ctx_null, False
    else:
        ctx, two = DenoiserContext.cat([ctx_cond, ctx_null]), True  # batch 2B
    Bx = ctx.batch
    S = len(levels)
    t_all = torch.tensor(levels, dtype=torch.long).repeat_interleave(Bx)  # (S*Bx,)
    mods = model.modulation(t_all, ctx.cond.repeat(S, 1))  # (S*Bx, 6L+2, d)
    mods = mods.view(S, Bx, *mods.shape[1:])  # (S, Bx, 6L+2, d)
    mod_of = {t: mods[i] for i, t in enumerate(levels)}

    def eps_fn(x: torch.Tensor, t: int) -> torch.Tensor:
        if not two:
            return model.denoise_mod(x, mod_of[t], ctx.kv)  # (B, T, 7)
        eps = model.denoise_mod(torch.cat([x, x]), mod_of[t], ctx.kv)  # (2B, T, 7)
        eps_c, eps_u = eps.chunk(2)  # (B, T, 7) each
        return torch.lerp(eps_u, eps_c, w)  # eps_u + w (eps_c - eps_u)

    return eps_fn


def F_mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.mean((a - b) ** 2)
