"""Noise schedule, forward marginals and the DDIM sampler against analytic oracles."""

import math

import numpy as np
import pytest
import torch

from deburr.models.errors import ConfigError
from deburr.prior.diffusion import (DiffusionConfig, GaussianDiffusion, cosine_alpha_bar, ddim_timesteps)


def test_cosine_schedule_shape_and_monotone():
    ab = cosine_alpha_bar(100)
    assert ab.shape == (100,)
    assert torch.all(ab[1:] < ab[:-1]), "alpha_bar must decrease with the noise level"
    assert 0.99 < ab[0] < 1.0
    assert ab[-1] < 1e-3
    # closed form away from the clipped end: alpha_bar[t] = f(t+1)/f(0)
    s = 0.008
    f = lambda u: math.cos((u + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    for t in (0, 10, 50, 90):
        assert ab[t].item() == pytest.approx(f((t + 1) / 100) / f(0), rel=1e-9)
    D = GaussianDiffusion(DiffusionConfig(n_levels=100))
    assert torch.all(D.betas > 0) and torch.all(D.betas <= 0.999)


def test_ddim_timesteps():
    ts = ddim_timesteps(100, 25)
    assert len(ts) == 25 and ts[0] == 99 and ts[-1] == 0
    assert all(a > b for a, b in zip(ts, ts[1:]))
    assert ddim_timesteps(50, 50) == list(range(49, -1, -1))
    with pytest.raises(ValueError):
        ddim_timesteps(10, 11)


def test_q_sample_marginals():
    D = GaussianDiffusion(DiffusionConfig(n_levels=100))
    g = torch.Generator().manual_seed(0)
    x0 = torch.full((20000, 3), 2.0)
    for t in (0, 30, 70, 99):
        tt = torch.full((20000,), t)
        xt = D.q_sample(x0, tt, torch.randn(x0.shape, generator=g))
        ab = D.alpha_bar[t].item()
        assert xt.mean().item() == pytest.approx(2.0 * math.sqrt(ab), abs=0.02)
        assert xt.std().item() == pytest.approx(math.sqrt(1 - ab), rel=0.02, abs=2e-3)


def _gauss_eps(D, mu, s):
    """Exact E[eps | x_t] for data x0 ~ N(mu, s^2) per coordinate."""
    def eps_fn(x, t):
        ab = D.alpha_bar[t].item()
        return math.sqrt(1 - ab) * (x - math.sqrt(ab) * mu) / (ab * s * s + 1 - ab)
    return eps_fn


@pytest.mark.parametrize("steps, tol", [(25, 0.10), (100, 0.03)])
def test_ddim_reproduces_forward_marginals(steps, tol):
    """With the exact noise predictor of Gaussian data, every deterministic DDIM iterate x_t has
    (up to the discretisation error, which shrinks with the step count) the DDPM forward marginal
    N(sqrt(ab) mu, ab s^2 + 1 - ab), and the output has the data law N(mu, s^2)."""
    D = GaussianDiffusion(DiffusionConfig(n_levels=100, clip_x0=0.0))
    mu, s = 0.7, 0.3
    g = torch.Generator().manual_seed(1)
    x_T = torch.randn((40000, 2), generator=g, dtype=torch.float64)
    x0, inter = D.ddim_sample(_gauss_eps(D, mu, s), x_T, steps=steps, eta=0.0, generator=g,
                              return_intermediates=True)
    assert len(inter) == steps
    for t, xt in inter[1:]:
        ab = D.alpha_bar[t].item()
        assert xt.mean().item() == pytest.approx(math.sqrt(ab) * mu, abs=0.02), t
        assert xt.std().item() == pytest.approx(math.sqrt(ab * s * s + 1 - ab), rel=tol), t
    assert x0.mean().item() == pytest.approx(mu, abs=0.01)
    assert x0.std().item() == pytest.approx(s, rel=tol)


def test_ddpm_eta1_keeps_the_mean():
    D = GaussianDiffusion(DiffusionConfig(n_levels=100, clip_x0=0.0))
    g = torch.Generator().manual_seed(2)
    x0 = D.ddim_sample(_gauss_eps(D, -0.4, 0.2), torch.randn((20000, 2), generator=g, dtype=torch.float64),
                       steps=25, eta=1.0, generator=g)
    assert x0.mean().item() == pytest.approx(-0.4, abs=0.01)
    assert 0.1 < x0.std().item() < 0.3


def test_ddim_oracle_two_modes_both_covered():
    """Exact eps of a two-point data law: 25 DDIM steps land on the points, in equal shares."""
    D = GaussianDiffusion(DiffusionConfig(n_levels=100))
    mu = torch.stack([torch.full((8, 7), 0.5), torch.full((8, 7), -0.5)])  # (2, T, 7)

    def eps_fn(x, t):
        ab = D.alpha_bar[t].float()
        d2 = ((x[:, None] - ab.sqrt() * mu[None]) ** 2).sum((2, 3))  # (B, 2)
        w = torch.softmax(-d2 / (2 * (1 - ab)), 1)  # (B, 2) posterior of the modes
        ex0 = (w[:, :, None, None] * mu[None]).sum(1)  # (B, T, 7)
        return (x - ab.sqrt() * ex0) / (1 - ab).sqrt()

    g = torch.Generator().manual_seed(0)
    x = D.ddim_sample(eps_fn, torch.randn((400, 8, 7), generator=g), steps=25)
    err = torch.stack([((x - mu[k]) ** 2).mean((1, 2)) for k in range(2)], 1).sqrt()  # (B, 2)
    assert err.min(1).values.max() < 1e-3
    share = (err.argmin(1) == 0).float().mean().item()
    assert 0.4 < share < 0.6


def test_diffusion_config_validation_names_field():
    with pytest.raises(ConfigError, match="p_uncond"):
        DiffusionConfig(p_uncond=1.5).validate()
    with pytest.raises(ConfigError, match="sample_steps"):
        DiffusionConfig(n_levels=10, sample_steps=25).validate()
    with pytest.raises(ConfigError, match="unknown"):
        DiffusionConfig.from_dict({"n_level": 3})
