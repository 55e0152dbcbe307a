"""Dataset loader contract and model shapes / conditioning."""

import numpy as np
import pytest
import torch

from deburr.models.errors import ConfigError
from deburr.prior.config import PriorConfig
from deburr.prior.data import DatasetError, load_dataset
from deburr.prior.diffusion import DiffusionConfig, GaussianDiffusion
from deburr.prior.model import DiffusionTransformer, ModelConfig, count_parameters, rotation_to_6d
from deburr.prior.sampler import Prior, analytic_flops_per_sample, flops_per_sample, measure_latency

from .synthetic import make_dataset, write_traj


def test_load_dataset_shapes_and_new_files(tmp_path):
    root, _ = make_dataset(tmp_path / "d", n=5, n_wp=32)
    (root / "traj_000099.npz.tmp.npz").write_bytes(b"partial")  # an atomic writer's temp file
    d = load_dataset(root)
    assert d["q"].shape == (5, 32, 7) and d["t"].shape == (5, 32)
    assert d["q0"].shape == (5, 7) and d["v0"].shape == (5, 7)
    assert d["target_pos"].shape == (5, 3) and d["target_rot"].shape == (5, 3, 3)
    assert d["hole_id"].dtype == np.int64 and list(d["names"]) == [f"traj_{i:06d}.npz" for i in range(5)]
    make_dataset(tmp_path / "d", n=7, n_wp=32, seed=1)  # files added later are picked up
    assert load_dataset(root)["q"].shape[0] == 7


@pytest.mark.parametrize("drop, match", [("q0", "missing key 'q0'"), ("target_rot", "missing key 'target_rot'")])
def test_malformed_file_names_path_and_key(tmp_path, drop, match):
    root, _ = make_dataset(tmp_path / "d", n=3, n_wp=8)
    arrs = dict(np.load(root / "traj_000001.npz"))
    del arrs[drop]
    np.savez(root / "traj_000001.npz", **arrs)
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(root)
    assert "traj_000001.npz" in str(e.value)


def test_bad_shapes_and_garbage(tmp_path):
    root, _ = make_dataset(tmp_path / "d", n=2, n_wp=8)
    write_traj(root / "traj_000001.npz", np.zeros((8, 6)), np.zeros(7), np.zeros(7), np.zeros(3), np.eye(3), 0)
    with pytest.raises(DatasetError, match=r"traj_000001.npz: key 'q' has shape \(8, 6\)"):
        load_dataset(root)
    write_traj(root / "traj_000001.npz", np.zeros((9, 7)), np.zeros(7), np.zeros(7), np.zeros(3), np.eye(3), 0)
    with pytest.raises(DatasetError, match="N_wp must be fixed"):
        load_dataset(root)
    (root / "traj_000001.npz").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match="traj_000001.npz: not a readable"):
        load_dataset(root)
    with pytest.raises(DatasetError, match="not a directory"):
        load_dataset(tmp_path / "nope")


def test_model_shapes_and_memory_independent_of_noise_level():
    cfg = ModelConfig(n_waypoints=32, waypoints_per_token=4, d_model=64, n_heads=2, n_dec_layers=2, n_holes=3)
    m = DiffusionTransformer(cfg)
    B = 5
    mem = m.encode(torch.randn(B, 7), torch.randn(B, 7), torch.randn(B, 3), torch.randn(B, 6), torch.tensor([0, 1, 2, 0, 1]))
    assert mem.shape == (B, 5, 64)  # q0, v0, position, rotation, hole tokens
    x = torch.randn(B, 32, 7)
    eps = m(x, torch.randint(0, 100, (B,)), mem)
    assert eps.shape == (B, 32, 7)
    # memory has no noise-level input; the decoder output does depend on the level
    torch.nn.init.normal_(m.mod.weight, std=0.1)
    torch.nn.init.normal_(m.head.weight, std=0.1)
    e1 = m(x, torch.zeros(B, dtype=torch.long), mem)
    e2 = m(x, torch.full((B,), 90), mem)
    assert not torch.allclose(e1, e2)
    # the output depends on the conditioning through cross-attention
    assert not torch.allclose(e1, m(x, torch.zeros(B, dtype=torch.long), m.null(B)))


def test_rotation_6d_and_config_validation():
    R = np.eye(3)[[1, 2, 0]]
    assert np.allclose(rotation_to_6d(R), np.r_[R[:, 0], R[:, 1]])
    assert torch.allclose(rotation_to_6d(torch.tensor(R)), torch.tensor(rotation_to_6d(R)))
    with pytest.raises(ConfigError, match="waypoints_per_token"):
        ModelConfig(n_waypoints=30, waypoints_per_token=4).validate()
    with pytest.raises(ConfigError, match="d_model"):
        ModelConfig(waypoints_per_token=16, d_model=64).validate()
    with pytest.raises(ConfigError, match="unknown"):
        PriorConfig.from_dict({"model": {"width": 3}})
    with pytest.raises(ConfigError, match="n_levels"):
        PriorConfig.from_dict({"model": {"n_levels": 10}, "diffusion": {"n_levels": 20, "sample_steps": 5}})


def test_sampling_api_and_latency_measure():
    cfg = ModelConfig(n_waypoints=32, waypoints_per_token=4, d_model=64, n_heads=2, n_dec_layers=2, ff_mult=2)
    prior = Prior(DiffusionTransformer(cfg), GaussianDiffusion(DiffusionConfig()))
    out = prior.sample(np.zeros(7), np.zeros(7), np.zeros(3), np.eye(3), n_samples=4, seed=0)
    assert out.shape == (4, 32, 7)
    assert np.array_equal(out, prior.sample(np.zeros(7), np.zeros(7), np.zeros(3), np.eye(3), n_samples=4, seed=0))
    assert prior.encoder_calls == 2  # once per query, not once per step
    with pytest.raises(ValueError, match="q0"):
        prior.sample(np.zeros(6), np.zeros(7), np.zeros(3), np.eye(3))
    r = measure_latency(prior, batch=2, steps=5, repeats=3, warmup=1)
    assert r["p99_ms"] >= r["p50_ms"] > 0 and len(r["ddim_levels"]) == 5
    f = flops_per_sample(prior, steps=25)
    assert f == pytest.approx(analytic_flops_per_sample(prior, steps=25), rel=0.1)
    assert f / flops_per_sample(prior, steps=25, guidance=1.0) == pytest.approx(2.0, rel=0.05)
    assert count_parameters(prior.model) > 0


def test_a_seed_gives_the_same_samples_whatever_the_process_thread_count():
    """Prior.sample runs on one torch thread by default (the process's setting restored after it): the samples of a
    seed differ with the thread count, which a library imported before deburr can change."""
    import torch

    from deburr.prior.checkpoint import shipped_checkpoint
    from deburr.prior.sampler import Prior

    prior = Prior.load(shipped_checkpoint())
    q0, pos = prior.model.q_mean.double().numpy(), prior.model.pos_mean.double().numpy()
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        ref = prior.sample(q0, np.zeros(7), pos, np.eye(3), n_samples=8, seed=0)
        torch.set_num_threads(2)
        again = prior.sample(q0, np.zeros(7), pos, np.eye(3), n_samples=8, seed=0)
        assert torch.get_num_threads() == 2  # restored
        np.testing.assert_array_equal(again, ref)
        with pytest.raises(ValueError, match="threads"):
            prior.sample(q0, np.zeros(7), pos, np.eye(3), n_samples=2, seed=0, threads=0)
    finally:
        torch.set_num_threads(before)
