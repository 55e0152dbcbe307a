"""Synthetic stand-in for the planner's dataset (tests only): two joint-space arcs per query."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

Q_START = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
Q_GOAL = np.array([0.6, 0.3, -0.2, -1.6, 0.1, 1.9, 0.5])
BEND = np.array([0.8, 0.0, 0.6, 0.0, -0.5, 0.0, 0.3])  # mode offset direction [rad]
TARGET_POS = np.array([0.5, 0.1, 0.3])


def arc(sign: float, n_wp: int = 32, q_start=Q_START, q_goal=Q_GOAL) -> np.ndarray:
    """Joint path (n_wp, 7) from q_start to q_goal bent by +-BEND at mid-course."""
    s = np.linspace(0.0, 1.0, n_wp)[:, None]  # (T, 1)
    return q_start + (q_goal - q_start) * s + sign * BEND * np.sin(np.pi * s)


def write_traj(path: Path, q: np.ndarray, q0, v0, pos, rot, hole_id: int, seed: int = 0) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, q=q, t=np.linspace(0.0, 2.0, len(q)), q0=q0, v0=v0, target_pos=pos,
             target_rot=rot, hole_id=np.int64(hole_id), seed=np.int64(seed), planner="synthetic")
    os.replace(tmp, path)


def make_dataset(root, n: int = 64, n_wp: int = 32, seed: int = 0, jitter: float = 0.01,
                 two_targets: bool = False) -> tuple[Path, np.ndarray]:
    """Write ``n`` trajectories into ``root``; returns (root, signs (n,)) of the mode of each."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    rng.shuffle(signs)
    for i in range(n):
        hole = int(two_targets and i % 4 >= 2)
        pos = TARGET_POS + (np.array([0.0, 0.2, 0.0]) if hole else 0.0) + jitter * rng.standard_normal(3)
        q0 = Q_START + jitter * rng.standard_normal(7)
        q = arc(signs[i], n_wp, q_start=q0) + jitter * rng.standard_normal((n_wp, 7)) * 0.1
        write_traj(root / f"traj_{i:06d}.npz", q, q0, jitter * rng.standard_normal(7), pos, np.eye(3), hole, i)
    return root, signs
