"""Training of the diffusion prior: DDPM epsilon loss, EMA, held-out validation, resumable checkpoints.

``train(data_path, out_ckpt, config, seed)`` is deterministic given the seed (and thread count),
and resumable: when ``out_ckpt`` exists it continues from the saved step with the saved optimiser,
EMA, random-generator states and data split, so an interrupted run ends where an uninterrupted
one would.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel
from tqdm import tqdm

from deburr.models.errors import ConfigError
from deburr.prior.checkpoint import FORMAT, load_checkpoint, save_atomic
from deburr.prior.config import PriorConfig, TrainConfig, as_config
from deburr.prior.data import load_dataset
from deburr.prior.diffusion import GaussianDiffusion
from deburr.prior.model import DiffusionTransformer, canonical_tool_rotation, rotation_to_6d


class _Tensors:
    """Training arrays as float32 tensors: normalised trajectories and raw conditioning."""

    def __init__(self, data: dict, idx: np.ndarray, model: DiffusionTransformer):
        f = lambda a: torch.as_tensor(np.ascontiguousarray(a[idx]), dtype=torch.float32)  # noqa: E731
        with torch.no_grad():
            self.x0 = model.normalize_q(f(data["q"]))  # (N, T, 7)
        self.q0 = f(data["q0"])  # (N, 7)
        self.v0 = f(data["v0"])  # (N, 7)
        self.pos = f(data["target_pos"])  # (N, 3)
        rot = canonical_tool_rotation(data["target_rot"][idx])  # (N, 3, 3) roll about the tool axis removed
        self.rot6d = torch.as_tensor(rotation_to_6d(rot), dtype=torch.float32)  # (N, 6)
        self.hole = torch.as_tensor(data["hole_id"][idx], dtype=torch.long)  # (N,)
        self.n = len(idx)

    def cond(self, model: DiffusionTransformer, sel: torch.Tensor) -> torch.Tensor:
        hole = self.hole[sel] if model.cfg.n_holes > 0 else None
        return model.encode(self.q0[sel], self.v0[sel], self.pos[sel], self.rot6d[sel], hole)  # (B, M, d)


def _lr(step: int, tc: TrainConfig) -> float:
    if tc.warmup > 0 and step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    span = max(tc.steps - tc.warmup, 1)
    frac = min(max(step - tc.warmup, 0) / span, 1.0)
    return tc.lr * (tc.lr_min_ratio + (1 - tc.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * frac)))


def _ema(model: torch.nn.Module, decay: float) -> AveragedModel:
    """Exponential moving average of ``model``'s weights (torch's AveragedModel), with a warm-up: after n
    updates the decay is min(decay, (1 + n) / (10 + n)), so that early weights are forgotten quickly."""

    def avg(avg_p: torch.Tensor, p: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        d = min(decay, (1.0 + float(n)) / (10.0 + float(n)))
        return torch.lerp(avg_p, p, 1.0 - d)

    return AveragedModel(model, avg_fn=avg, use_buffers=True)


@torch.no_grad()
def validation_loss(model: DiffusionTransformer, diffusion: GaussianDiffusion, val: _Tensors,
                    repeats: int, seed: int) -> float:
    """Conditional epsilon-MSE on the held-out split with noise and levels fixed by ``seed``."""
    gen = torch.Generator().manual_seed(seed)
    total, count = 0.0, 0
    for _ in range(repeats):
        for start in range(0, val.n, 512):
            sel = torch.arange(start, min(start + 512, val.n))
            B = len(sel)
            t = torch.randint(0, diffusion.n_levels, (B,), generator=gen)
            noise = torch.randn(val.x0[sel].shape, generator=gen)
            loss = diffusion.training_loss(model, val.x0[sel], val.cond(model, sel), gen,
                                           t=t, noise=noise, drop=torch.zeros(B, dtype=torch.bool))
            total += float(loss) * B
            count += B
    return total / count


def _check_resume(ck: dict, cfg: PriorConfig, seed: int, path: Path) -> None:
    old = ck["config"]
    new = cfg.to_dict()
    for sec in ("model", "diffusion"):
        for k, v in new[sec].items():
            if sec == "model" and k == "n_waypoints":
                continue
            if old[sec].get(k) != v:
                raise ConfigError(
                    f"{path}: cannot resume, {sec}.{k} = {v!r} differs from the checkpoint's {old[sec].get(k)!r}"
                )
    for k, v in new["train"].items():
        if k not in TrainConfig.RESUMABLE and old["train"].get(k) != v:
            raise ConfigError(f"{path}: cannot resume, train.{k} = {v!r} differs from the checkpoint's {old['train'].get(k)!r}")
    if int(ck["seed"]) != int(seed):
        raise ConfigError(f"{path}: cannot resume, seed {seed} differs from the checkpoint's {int(ck['seed'])}")


def train(
    data_path: str | os.PathLike,
    out_ckpt: str | os.PathLike,
    config: PriorConfig | dict | str | os.PathLike | None = None,
    seed: int = 0,
    *,
    stop_after: int | None = None,
    progress: bool = True,
) -> dict:
    """Train (or resume training) the prior on dataset directory ``data_path``.

    ``config``: PriorConfig, dict, YAML path or None (defaults); ``model.n_waypoints`` is taken
    from the dataset. The checkpoint at ``out_ckpt`` is written every ``train.ckpt_every`` steps,
    at the end, on ``stop_after`` (stop once that global step is reached, as if interrupted) and on
    KeyboardInterrupt. If ``out_ckpt`` exists, training resumes from it (same seed and config
    required; ``train.steps`` may be raised to train longer).

    Returns ``{"step", "loss", "val_loss", "ckpt", "n_train", "n_val", "resumed"}``.
    """
    cfg = as_config(copy.deepcopy(config) if not isinstance(config, (str, os.PathLike)) else config)
    tc = cfg.train
    out_ckpt = Path(out_ckpt)
    torch.set_num_threads(tc.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)

    ck = load_checkpoint(out_ckpt) if out_ckpt.exists() else None
    if ck is not None:
        _check_resume(ck, cfg, seed, out_ckpt)
        names = list(ck["split"]["train"]) + list(ck["split"]["val"])
        data = load_dataset(data_path, names=names)
        n_tr = len(ck["split"]["train"])
        tr_idx, va_idx = np.arange(n_tr), np.arange(n_tr, len(names))
    else:
        data = load_dataset(data_path)
        N = len(data["names"])
        perm = np.random.default_rng(seed).permutation(N)
        n_val = 0 if N < 2 or tc.val_fraction == 0 else max(1, int(round(tc.val_fraction * N)))
        va_idx, tr_idx = np.sort(perm[:n_val]), np.sort(perm[n_val:])

    n_wp = data["q"].shape[1]
    if n_wp % cfg.model.waypoints_per_token != 0:
        raise ConfigError(
            f"model.waypoints_per_token = {cfg.model.waypoints_per_token} must divide the dataset's N_wp = {n_wp}"
        )
    cfg.model = dataclasses.replace(cfg.model, n_waypoints=n_wp).validate()

    torch.manual_seed(seed)
    model = DiffusionTransformer(cfg.model)
    diffusion = GaussianDiffusion(cfg.diffusion)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    gen = torch.Generator().manual_seed(seed + 1)
    if ck is None:
        model.set_normalization(data["q"][tr_idx], data["v0"][tr_idx], data["target_pos"][tr_idx])
        ema = _ema(model, tc.ema_decay)
        step = 0
        history = {"step": [], "loss": [], "val_step": [], "val_loss": []}
    else:
        model.load_state_dict(ck["model"])
        ema = _ema(model, tc.ema_decay)
        ema.module.load_state_dict(ck["ema"])
        ema.n_averaged.fill_(int(ck["step"]))
        opt.load_state_dict(ck["optimizer"])
        gen.set_state(ck["rng"]["generator"])
        torch.set_rng_state(ck["rng"]["torch"])
        step = int(ck["step"])
        history = {k: list(v) for k, v in ck["history"].items()}
    for p in ema.module.parameters():
        p.requires_grad_(False)
    train_t = _Tensors(data, tr_idx, model)
    val_t = _Tensors(data, va_idx, model) if len(va_idx) else None
    split = {"train": [str(n) for n in data["names"][tr_idx]], "val": [str(n) for n in data["names"][va_idx]]}
    t_grid = torch.as_tensor(data["t"][tr_idx].mean(0), dtype=torch.float32)  # (T,)

    def save() -> None:
        save_atomic({
            "format": FORMAT,
            "config": cfg.to_dict(),
            "seed": int(seed),
            "model": model.state_dict(),
            "ema": ema.module.state_dict(),
            "optimizer": opt.state_dict(),
            "step": int(step),
            "rng": {"generator": gen.get_state(), "torch": torch.get_rng_state()},
            "split": split,
            "t_grid": t_grid,
            "history": history,
            "data_path": str(data_path),
        }, out_ckpt)

    end = tc.steps if stop_after is None else min(tc.steps, int(stop_after))
    resumed = ck is not None
    bar = tqdm(total=tc.steps, initial=step, desc="prior train", disable=not progress, dynamic_ncols=True)
    last_val = history["val_loss"][-1] if history["val_loss"] else float("nan")
    model.train()
    try:
        while step < end:
            for g in opt.param_groups:
                g["lr"] = _lr(step, tc)
            sel = torch.randint(0, train_t.n, (tc.batch_size,), generator=gen)  # (B,)
            loss = diffusion.training_loss(model, train_t.x0[sel], train_t.cond(model, sel), gen)  # scalar
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            ema.update_parameters(model)
            step += 1
            history["step"].append(step)
            history["loss"].append(float(loss.detach()))
            if val_t is not None and (step % tc.val_every == 0 or step == tc.steps):
                last_val = validation_loss(ema.module, diffusion, val_t, tc.val_repeats, seed + 2)
                history["val_step"].append(step)
                history["val_loss"].append(last_val)
            if step % tc.ckpt_every == 0:
                save()
            bar.update(1)
            if step % 10 == 0 or step == end:
                bar.set_postfix(loss=f"{history['loss'][-1]:.4f}", val=f"{last_val:.4f}", lr=f"{_lr(step - 1, tc):.2e}")
    except KeyboardInterrupt:
        save()
        bar.close()
        raise
    save()
    bar.close()
    recent = history["loss"][-50:]
    return {
        "step": step,
        "loss": float(np.mean(recent)) if recent else float("nan"),
        "val_loss": last_val,
        "ckpt": str(out_ckpt),
        "n_train": int(train_t.n),
        "n_val": int(0 if val_t is None else val_t.n),
        "resumed": resumed,
    }
