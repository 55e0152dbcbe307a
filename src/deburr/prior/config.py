"""Typed configuration of the prior (model, diffusion, training), loaded from YAML and validated."""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields

import yaml

from deburr.models.errors import ConfigError
from deburr.prior.diffusion import DiffusionConfig
from deburr.prior.model import ModelConfig


@dataclass
class TrainConfig:
    steps: int = 3000  # total optimiser steps
    batch_size: int = 256
    lr: float = 1e-3  # peak AdamW learning rate
    lr_min_ratio: float = 0.1  # cosine decay to lr * lr_min_ratio at the last step
    warmup: int = 100  # linear warm-up steps
    weight_decay: float = 0.0
    grad_clip: float = 1.0  # max gradient norm (<= 0 disables)
    ema_decay: float = 0.999
    val_fraction: float = 0.1  # held-out share of trajectories (at least 1 when N >= 2)
    val_every: int = 250  # steps between validation losses
    val_repeats: int = 4  # noise draws per validation trajectory (fixed across evaluations)
    ckpt_every: int = 500  # steps between checkpoint writes
    threads: int = 2  # torch intra-op threads

    # fields that may change when a run is resumed (they do not alter the optimisation path
    # up to the saved step)
    RESUMABLE = ("steps", "val_every", "ckpt_every", "threads")

    def validate(self) -> "TrainConfig":
        def need(cond: bool, name: str, allowed: str) -> None:
            if not cond:
                raise ConfigError(f"train.{name} = {getattr(self, name)!r}: must be {allowed}")

        ints = ("steps", "batch_size", "warmup", "val_every", "val_repeats", "ckpt_every", "threads")
        for name in ints:
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool), name, "an integer")
        for f in fields(self):
            if f.name not in ints:
                v = getattr(self, f.name)
                need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), f.name, "a number")
        need(self.steps >= 1, "steps", ">= 1")
        need(self.batch_size >= 1, "batch_size", ">= 1")
        need(0 < self.lr <= 1, "lr", "in (0, 1]")
        need(0 <= self.lr_min_ratio <= 1, "lr_min_ratio", "in [0, 1]")
        need(self.warmup >= 0, "warmup", ">= 0")
        need(self.weight_decay >= 0, "weight_decay", ">= 0")
        need(0 <= self.ema_decay < 1, "ema_decay", "in [0, 1)")
        need(0 <= self.val_fraction < 1, "val_fraction", "in [0, 1)")
        need(self.val_every >= 1, "val_every", ">= 1")
        need(self.val_repeats >= 1, "val_repeats", ">= 1")
        need(self.ckpt_every >= 1, "ckpt_every", ">= 1")
        need(1 <= self.threads <= 256, "threads", "in [1, 256]")
        return self

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        bad = set(d) - known
        if bad:
            raise ConfigError(f"train: unknown field(s) {sorted(bad)}; allowed: {sorted(known)}")
        return cls(**d).validate()


# The default model: 8 trajectory tokens of 4 waypoints, width 64, 1 encoder + 2 decoder layers.
# Chosen for the latency budget (25 DDIM steps, batch 8, guided + unguided, 2 CPU cores).
DEFAULT_MODEL = dict(waypoints_per_token=4, d_model=64, n_heads=2, n_enc_layers=1, n_dec_layers=2, ff_mult=2)


@dataclass
class PriorConfig:
    model: ModelConfig = field(default_factory=lambda: ModelConfig(**DEFAULT_MODEL))
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def validate(self) -> "PriorConfig":
        self.model.validate()
        self.diffusion.validate()
        self.train.validate()
        if self.model.n_levels != self.diffusion.n_levels:
            raise ConfigError(
                f"model.n_levels = {self.model.n_levels} must equal diffusion.n_levels = {self.diffusion.n_levels}"
            )
        return self

    @classmethod
    def from_dict(cls, d: dict | None) -> "PriorConfig":
        d = dict(d or {})
        bad = set(d) - {"model", "diffusion", "train"}
        if bad:
            raise ConfigError(f"prior config: unknown section(s) {sorted(bad)}; allowed: model, diffusion, train")
        for sec in ("model", "diffusion", "train"):
            if d.get(sec) is not None and not isinstance(d[sec], dict):
                raise ConfigError(f"prior config: section {sec!r} must be a mapping")
        diff = DiffusionConfig.from_dict(d.get("diffusion") or {})
        mdict = {**DEFAULT_MODEL, **(d.get("model") or {})}
        mdict.setdefault("n_levels", diff.n_levels)
        return cls(ModelConfig.from_dict(mdict), diff, TrainConfig.from_dict(d.get("train") or {})).validate()

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "PriorConfig":
        try:
            with open(path) as f:
                d = yaml.safe_load(f)
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"prior config {str(path)!r} cannot be read: {exc}") from exc
        if d is not None and not isinstance(d, dict):
            raise ConfigError(f"prior config {str(path)!r}: top level must be a mapping")
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        return {"model": asdict(self.model), "diffusion": asdict(self.diffusion), "train": asdict(self.train)}


def as_config(config) -> PriorConfig:
    """Accept a PriorConfig, a dict, a YAML path or None (defaults)."""
    if config is None:
        return PriorConfig().validate()
    if isinstance(config, PriorConfig):
        return config.validate()
    if isinstance(config, dict):
        return PriorConfig.from_dict(config)
    if isinstance(config, (str, os.PathLike)):
        return PriorConfig.from_yaml(config)
    raise ConfigError(f"prior config must be a PriorConfig, dict or YAML path, got {type(config).__name__}")
