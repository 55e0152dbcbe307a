"""Sampling API of the trained prior, latency and FLOP measurement."""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from deburr.planning.ik import solve_ik
from deburr.prior.checkpoint import load_checkpoint
from deburr.prior.diffusion import DiffusionConfig, GaussianDiffusion, ddim_timesteps, guided_eps_fn
from deburr.prior.model import N_JOINTS, DiffusionTransformer, ModelConfig, canonical_tool_rotation, rotation_to_6d


def _vec(name: str, x, n: int) -> torch.Tensor:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return torch.as_tensor(a, dtype=torch.float32).unsqueeze(0)  # (1, n)


class Prior:
    """A trained diffusion motion prior: ``Prior.load(ckpt).sample(q0, v0, pos, rot)``."""

    def __init__(self, model: DiffusionTransformer, diffusion: GaussianDiffusion,
                 t_grid: np.ndarray | None = None, step: int = 0):
        self.model = model.eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.diffusion = diffusion
        self.t_grid = t_grid  # (T,) mean waypoint times of the training data [s], or None
        self.step = step
        self.encoder_calls = 0  # conditioning encodings performed (one per sample() call)

    @classmethod
    def load(cls, path: str | os.PathLike, use_ema: bool = True) -> "Prior":
        """Build the prior from a checkpoint alone (config, normalisation and weights inside)."""
        ck = load_checkpoint(path)
        mcfg = ModelConfig.from_dict(ck["config"]["model"])
        dcfg = DiffusionConfig.from_dict(ck["config"]["diffusion"])
        model = DiffusionTransformer(mcfg)
        model.load_state_dict(ck["ema"] if use_ema else ck["model"])
        t_grid = ck.get("t_grid")
        t_grid = None if t_grid is None else t_grid.numpy().astype(np.float64)
        return cls(model, GaussianDiffusion(dcfg), t_grid, int(ck["step"]))

    @property
    def n_waypoints(self) -> int:
        return self.model.cfg.n_waypoints

    def sample(
        self,
        q0,  # (7,) [rad]
        v0,  # (7,) [rad/s]
        target_pos,  # (3,) [m], tool tip in the robot base frame
        target_rot,  # (3, 3) tool orientation (or (9,) row-major)
        n_samples: int = 8,
        steps: int | None = None,
        guidance: float | None = None,
        seed: int | None = None,
        hole_id: int | None = None,
        eta: float | None = None,
        threads: int | None = 1,
    ) -> np.ndarray:
        """``n_samples`` candidate joint trajectories (n_samples, T, 7) float64 [rad].

        ``steps`` DDIM steps (default: D_s of the config, 25); ``guidance`` classifier-free
        scale (default from the config; 1 = conditional only, skips the unguided pass);
        ``seed`` makes the result reproducible (None: fresh randomness); ``threads``: torch threads of this call,
        the process's setting restored after it (None: the process's). The samples of one seed differ with the
        thread count (by up to 4e-6 rad, float32 sums split differently), which a library imported before deburr
        can change (pinocchio first: torch took 2 threads, and Scenario 3's references and its run changed), so
        the default is one.
        """
        if threads is None or threads == torch.get_num_threads():
            return self._sample(q0, v0, target_pos, target_rot, n_samples, steps, guidance, seed, hole_id, eta)
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        before = torch.get_num_threads()
        torch.set_num_threads(int(threads))
        try:
            return self._sample(q0, v0, target_pos, target_rot, n_samples, steps, guidance, seed, hole_id, eta)
        finally:
            torch.set_num_threads(before)

    @torch.inference_mode()
    def _sample(self, q0, v0, target_pos, target_rot, n_samples, steps, guidance, seed, hole_id, eta) -> np.ndarray:
        if n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {n_samples}")
        dcfg = self.diffusion.cfg
        steps = dcfg.sample_steps if steps is None else int(steps)
        guidance = dcfg.guidance if guidance is None else float(guidance)
        rot = np.asarray(target_rot, dtype=np.float64)
        if rot.shape == (9,):
            rot = rot.reshape(3, 3)
        if rot.shape != (3, 3):
            raise ValueError(f"target_rot must have shape (3, 3), got {rot.shape}")
        q0_t = _vec("q0", q0, N_JOINTS)  # (1, 7)
        v0_t = _vec("v0", v0, N_JOINTS)  # (1, 7)
        pos_t = _vec("target_pos", target_pos, 3)  # (1, 3)
        rot_t = _vec("target_rot 6D", rotation_to_6d(canonical_tool_rotation(rot)), 6)  # (1, 6)
        hole_t = None
        if self.model.cfg.n_holes > 0 and hole_id is not None:
            if not 0 <= int(hole_id) < self.model.cfg.n_holes:
                raise ValueError(f"hole_id={hole_id} out of range [0, {self.model.cfg.n_holes})")
            hole_t = torch.tensor([int(hole_id)])
        gen = torch.Generator()
        if seed is None:
            gen.seed()
        else:
            gen.manual_seed(int(seed))
        m = self.model
        # conditioning encoder: once per query, then cached for all steps and samples
        memory = m.encode(q0_t, v0_t, pos_t, rot_t, hole_t)  # (1, M, d)
        self.encoder_calls += 1
        ctx_c = m.context(memory).repeat_interleave(n_samples)  # batch n_samples
        ctx_u = m.context(m.null(1)).repeat_interleave(n_samples)  # batch n_samples
        eps_fn = guided_eps_fn(m, ctx_c, ctx_u, guidance, ddim_timesteps(self.diffusion.n_levels, steps))
        x_T = torch.randn((n_samples, self.n_waypoints, N_JOINTS), generator=gen)  # (n, T, 7)
        x0 = self.diffusion.ddim_sample(eps_fn, x_T, steps=steps, eta=eta, generator=gen)  # (n, T, 7)
        return m.denormalize_q(x0).double().numpy()  # (n, T, 7) [rad]


def pin_start(q: np.ndarray, q0: np.ndarray, lower: np.ndarray | None = None,
              upper: np.ndarray | None = None) -> np.ndarray:
    """A sampled path (T, 7) started exactly at q0: the start offset blended out linearly along the path, and, with
    the joint limits ``lower`` / ``upper`` [rad], kept within them. (The sampler's clipped prediction keeps a sample
    inside its training data's range, which reaches the limits of joints 1, 3 and 7; the blended offset alone pushed
    3 % of the shipped prior's samples up to 4 mrad past a limit, late in the path where the offset has faded.)"""
    out = q + np.linspace(1.0, 0.0, len(q))[:, None] * (q0 - q[0])
    if lower is not None or upper is not None:
        out = np.clip(out, lower, upper)
    return out


# [rad] the end of a refined candidate keeps the last joint this far from its limits: the tool's roll about its axis
# is free (the tip lies on the axis of joint 7), and the contact phases that follow move joint 7 with the rest of the
# wrist. Ending at a limit, the descent of Scenario 3's hole 3 drifted 10-19 mm off its axis (every usable
# candidate of the prior there ended within 0.013 rad of joint 7's limit)
ROLL_MARGIN = 0.5


def refine_candidate(robot, q: np.ndarray, q_rest: np.ndarray, target, q_end: np.ndarray | None = None) -> np.ndarray:
    """A sampled path made exact at both ends, keeping its shape: the start pinned to the rest state
    (:func:`pin_start`), the end moved to the IK solution nearest to the sample's own last waypoint (a local solve
    from there, so the sample's approach strategy is kept), and its last joint (the tool's free roll) brought
    ROLL_MARGIN inside its limits where it ended closer; those corrections blended in linearly, and the path kept
    within the joint limits. ``q_end`` given (a configuration at ``target``): the path ends there instead (a
    transition between two holes ending in the posture the arm deburrs the next hole in)."""
    q = pin_start(np.asarray(q, dtype=float), q_rest, robot.q_lower, robot.q_upper)
    n = len(q)
    if q_end is not None:
        q_end = np.asarray(q_end, dtype=float).copy()
    else:
        q_end, ok = solve_ik(robot, target, q[-1], max_iter=50)
        if not ok:
            q_end = q[-1].copy()
        lo, hi = robot.q_lower[-1] + ROLL_MARGIN, robot.q_upper[-1] - ROLL_MARGIN
        if lo < hi:
            q_end[-1] = min(max(q_end[-1], lo), hi)
    q += np.linspace(0.0, 1.0, n)[:, None] * (q_end - q[-1])
    return np.clip(q, robot.q_lower, robot.q_upper)


def flops_per_sample(prior: Prior, steps: int = 25, guidance: float | None = None, batch: int = 8) -> float:
    """Floating-point operations per sampled trajectory (matmuls + attention, torch flop counter)."""
    from torch.utils.flop_counter import FlopCounterMode

    q0, v0, pos, rot = _dummy_query(prior)
    with FlopCounterMode(display=False) as fc:
        prior.sample(q0, v0, pos, rot, n_samples=batch, steps=steps, guidance=guidance, seed=0)
    return fc.get_total_flops() / batch


def analytic_flops_per_sample(prior: Prior, steps: int = 25, guidance: float | None = None) -> float:
    """Matmul FLOPs (2 per multiply-add) of the denoising loop per sample, ignoring the encoder
    (run once per query) and elementwise ops. Cross-check for :func:`flops_per_sample`."""
    c = prior.model.cfg
    d, N, M, L = c.d_model, c.n_tokens, prior.model.n_cond, c.n_dec_layers
    g = prior.diffusion.cfg.guidance if guidance is None else guidance
    passes = 1 if g in (0.0, 1.0) else 2
    per_block = (
        N * (3 * d * d + d * d)  # self-attn qkv + out
        + 2 * N * N * d  # self-attn scores + weighted sum
        + N * (d * d + d * d)  # cross-attn q + out (memory k/v cached)
        + 2 * N * M * d  # cross-attn scores + weighted sum
        + N * 2 * c.ff_mult * d * d  # MLP
    )
    per_step = (
        L * per_block
        + N * c.waypoints_per_token * N_JOINTS * d * 2  # token in + head
        + 2 * d * d + d * (6 * L + 2) * d  # timestep MLP + adaLN modulation
    )
    return 2.0 * per_step * steps * passes


def _dummy_query(prior: Prior):
    m = prior.model
    q0 = m.q_mean.double().numpy()
    return q0, np.zeros(N_JOINTS), m.pos_mean.double().numpy(), np.eye(3)


def measure_latency(
    prior: Prior,
    batch: int,
    steps: int = 25,
    repeats: int = 50,
    warmup: int = 5,
    guidance: float | None = None,
    threads: int | None = 2,
) -> dict:
    """Wall-clock latency of one ``prior.sample`` call (encoder + ``steps`` DDIM steps) at ``batch``.

    Returns ``{"p50_ms", "p99_ms", "mean_ms", "min_ms", "batch", "steps", "guidance",
    "threads", "flops_per_sample", "ddim_levels"}``.
    """
    if threads is not None:
        torch.set_num_threads(threads)
    q0, v0, pos, rot = _dummy_query(prior)
    for i in range(warmup):
        prior.sample(q0, v0, pos, rot, n_samples=batch, steps=steps, guidance=guidance, seed=i, threads=None)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        prior.sample(q0, v0, pos, rot, n_samples=batch, steps=steps, guidance=guidance, seed=i, threads=None)
        times.append((time.perf_counter() - t0) * 1e3)
    ts = np.asarray(times)
    g = prior.diffusion.cfg.guidance if guidance is None else guidance
    return {
        "p50_ms": float(np.percentile(ts, 50)),
        "p99_ms": float(np.percentile(ts, 99)),
        "mean_ms": float(ts.mean()),
        "min_ms": float(ts.min()),
        "batch": batch,
        "steps": steps,
        "guidance": float(g),
        "threads": torch.get_num_threads(),
        "flops_per_sample": flops_per_sample(prior, steps, guidance, batch),
        "ddim_levels": ddim_timesteps(prior.diffusion.n_levels, steps),
    }
