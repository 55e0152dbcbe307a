"""Training: two-mode coverage, determinism, resume, self-contained checkpoints."""

import numpy as np
import pytest
import torch

from deburr.models.errors import ConfigError
from deburr.prior.checkpoint import CheckpointError, load_checkpoint
from deburr.prior.sampler import Prior
from deburr.prior.train import train

from .synthetic import Q_START, TARGET_POS, arc, make_dataset

N_WP = 16
TINY = {
    "model": dict(d_model=64, n_heads=2, n_enc_layers=1, n_dec_layers=2, waypoints_per_token=4, ff_mult=2),
    "diffusion": dict(n_levels=50),
    "train": dict(steps=30, batch_size=32, lr=3e-3, warmup=10, val_every=10, ckpt_every=1000, ema_decay=0.99),
}


def _cfg(**train):
    c = {k: dict(v) for k, v in TINY.items()}
    c["train"].update(train)
    return c


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root, signs = make_dataset(tmp_path_factory.mktemp("ds") / "data", n=48, n_wp=N_WP)
    return root


def test_two_modes_are_both_sampled(dataset, tmp_path):
    """Same conditioning, two joint-space arcs in the data: samples land on BOTH arcs."""
    ck = tmp_path / "prior.pt"
    res = train(dataset, ck, _cfg(steps=1000, batch_size=64, val_every=500), seed=0, progress=False)
    assert res["step"] == 1000 and res["n_val"] >= 1
    prior = Prior.load(ck)
    s = prior.sample(Q_START, np.zeros(7), TARGET_POS, np.eye(3), n_samples=64, seed=0, guidance=1.5)
    assert s.shape == (64, N_WP, 7) and s.dtype == np.float64
    e_plus = np.sqrt(((s - arc(1.0, N_WP)) ** 2).mean((1, 2)))  # (64,) [rad]
    e_minus = np.sqrt(((s - arc(-1.0, N_WP)) ** 2).mean((1, 2)))
    nearest = np.minimum(e_plus, e_minus)
    gap = np.sqrt(((arc(1.0, N_WP) - arc(-1.0, N_WP)) ** 2).mean())  # mode separation [rad]
    assert np.median(nearest) < 0.2 * gap, (np.median(nearest), gap)
    assert np.mean(nearest < 0.5 * gap) > 0.75, "samples between the modes"
    share = float(np.mean(e_plus < e_minus))
    assert 0.1 < share < 0.9, f"mode collapse: share of the + arc = {share}"


def test_training_is_deterministic_given_seed(dataset, tmp_path):
    a = train(dataset, tmp_path / "a.pt", _cfg(), seed=3, progress=False)
    b = train(dataset, tmp_path / "b.pt", _cfg(), seed=3, progress=False)
    c = train(dataset, tmp_path / "c.pt", _cfg(), seed=4, progress=False)
    ha, hb, hc = (load_checkpoint(tmp_path / f"{n}.pt")["history"]["loss"] for n in "abc")
    assert ha == hb
    assert ha != hc
    pa, pb = Prior.load(tmp_path / "a.pt"), Prior.load(tmp_path / "b.pt")
    for x, y in zip(pa.model.state_dict().values(), pb.model.state_dict().values()):
        assert torch.equal(x, y)
    assert a["val_loss"] == b["val_loss"]


def test_resume_equals_uninterrupted(dataset, tmp_path):
    full = tmp_path / "full.pt"
    part = tmp_path / "part.pt"
    train(dataset, full, _cfg(), seed=1, progress=False)
    r1 = train(dataset, part, _cfg(), seed=1, progress=False, stop_after=13)
    assert r1["step"] == 13 and load_checkpoint(part)["step"] == 13
    r2 = train(dataset, part, _cfg(), seed=1, progress=False)
    assert r2["resumed"] and r2["step"] == 30
    cf, cp = load_checkpoint(full), load_checkpoint(part)
    assert cf["history"] == cp["history"]
    for key in ("model", "ema"):
        for name, v in cf[key].items():
            assert torch.equal(v, cp[key][name]), (key, name)
    # training longer continues from the saved step
    r3 = train(dataset, part, _cfg(steps=35), seed=1, progress=False)
    assert r3["step"] == 35 and len(load_checkpoint(part)["history"]["loss"]) == 35


def test_resume_refuses_changed_config_or_seed(dataset, tmp_path):
    ck = tmp_path / "p.pt"
    train(dataset, ck, _cfg(steps=5), seed=0, progress=False)
    with pytest.raises(ConfigError, match="train.lr"):
        train(dataset, ck, _cfg(steps=10, lr=1e-4), seed=0, progress=False)
    with pytest.raises(ConfigError, match="seed"):
        train(dataset, ck, _cfg(steps=10), seed=9, progress=False)


def test_checkpoint_is_self_contained(dataset, tmp_path):
    ck = tmp_path / "p.pt"
    train(dataset, ck, _cfg(steps=5), seed=0, progress=False)
    raw = torch.load(ck, weights_only=True)  # nothing but safe types inside
    assert raw["config"]["model"]["n_waypoints"] == N_WP
    assert sorted(raw["split"]["train"] + raw["split"]["val"]) == sorted(p.name for p in dataset.glob("traj_*.npz"))
    prior = Prior.load(ck)
    assert prior.n_waypoints == N_WP and prior.t_grid.shape == (N_WP,)
    assert torch.all(prior.model.q_std > 0)
    s1 = prior.sample(Q_START, np.zeros(7), TARGET_POS, np.eye(3), n_samples=3, seed=5)
    s2 = Prior.load(ck).sample(Q_START, np.zeros(7), TARGET_POS, np.eye(3), n_samples=3, seed=5)
    assert np.array_equal(s1, s2)
    assert not np.array_equal(s1, prior.sample(Q_START, np.zeros(7), TARGET_POS, np.eye(3), n_samples=3, seed=6))
    assert prior.encoder_calls == 2


def test_bad_checkpoint_is_named(tmp_path):
    bad = tmp_path / "junk.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        Prior.load(bad)
    with pytest.raises(CheckpointError, match="does not exist"):
        Prior.load(tmp_path / "missing.pt")
