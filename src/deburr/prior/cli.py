"""Command-line subcommands of the prior, to be attached to the project's ``deburr`` parser.

Wiring (in the main CLI): ``from deburr.prior.cli import add_subcommands`` then
``add_subcommands(subparsers)``; each subparser sets ``func`` to a handler ``(args) -> int``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from deburr.models.inputs import (check_writable_file, finite_float, nonneg_int, positive_float, positive_int,
                                  seed_int)


def add_subcommands(subparsers) -> None:
    """Add ``train`` and ``prior {sample, bench}`` to an argparse subparsers object."""
    p = subparsers.add_parser("train", help="train (or resume) the diffusion motion prior")
    p.add_argument("--data", required=True, help="dataset directory of traj_XXXXXX.npz files")
    p.add_argument("--out", required=True, help="checkpoint path (resumed if it exists)")
    p.add_argument("--config", default=None, help="YAML with model/diffusion/train sections")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--steps", type=positive_int, default=None, help="override train.steps")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_train)

    prior = subparsers.add_parser("prior", help="use a trained prior: sample, bench, eval")
    prior_sub = prior.add_subparsers(dest="prior_command", required=True)
    p = prior_sub.add_parser("sample", help="sample candidate trajectories from a checkpoint")
    p.add_argument("--ckpt", required=True)
    p.add_argument("--q0", type=finite_float, nargs=7, required=True, metavar="Q", help="[rad]")
    p.add_argument("--v0", type=finite_float, nargs=7, default=[0.0] * 7, metavar="V", help="[rad/s]")
    p.add_argument("--pos", type=finite_float, nargs=3, required=True, metavar="P", help="target tip position [m]")
    p.add_argument("--rot", type=finite_float, nargs=9, default=list(np.eye(3).ravel()), metavar="R",
                   help="target rotation, 9 numbers row-major")
    p.add_argument("--n", type=positive_int, default=8)
    p.add_argument("--steps", type=positive_int, default=None)
    p.add_argument("--guidance", type=finite_float, default=None)
    p.add_argument("--seed", type=seed_int, default=None)
    p.add_argument("--out", required=True, help="output .npz with q (n, T, 7) and t (T,)")
    p.set_defaults(func=cmd_sample)

    p = prior_sub.add_parser("bench", help="latency percentiles and FLOPs of 25-step sampling")
    p.add_argument("--ckpt", default=None, help="checkpoint (default: untrained default model)")
    p.add_argument("--batch", type=positive_int, nargs="+", default=[1, 8])
    p.add_argument("--steps", type=positive_int, default=25)
    p.add_argument("--repeats", type=positive_int, default=50)
    p.add_argument("--guidance", type=finite_float, default=None)
    p.add_argument("--threads", type=positive_int, default=2)
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the untrained model's weights (without --ckpt)")
    p.add_argument("--baseline", action="store_true",
                   help="also time a plain nn.Transformer (d=128, 2+2 layers, 50 tokens) re-encoding every step")
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    p.set_defaults(func=cmd_bench)

    p = prior_sub.add_parser("eval", help="held-out quality and latency of the prior against the baseline reference")
    p.add_argument("--ckpt", default=None, help="checkpoint (default: the shipped prior_workpiece.pt)")
    p.add_argument("--scene", default=None, help="shipped scene name or YAML file (default: workpiece)")
    p.add_argument("--data", default=None,
                   help="dataset directory of the checkpoint's validation split (default: the checkpoint's data path; "
                        "skipped when absent)")
    p.add_argument("--n-queries", type=nonneg_int, default=40, help="freshly sampled start/target pairs (default 40)")
    p.add_argument("--n-val", type=nonneg_int, default=None, help="at most this many validation-split queries (default all)")
    p.add_argument("--repeats", type=positive_int, default=50, help="timed sampling calls per batch size (default 50)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads for sampling and timing (default 1)")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    p.add_argument("--planner-queries", type=nonneg_int, default=None,
                   help="time to the first usable reference, prior vs the on-line planner (IK + OMPL + refinement), "
                        "on the first N queries (default: all; 0: skip; the planner takes seconds per query)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_eval)


def cmd_train(args: argparse.Namespace) -> int:
    from deburr.prior.config import as_config
    from deburr.prior.train import train

    check_writable_file(args.out, "--out")
    cfg = as_config(args.config)
    if args.steps is not None:
        cfg.train.steps = args.steps
        cfg.validate()
    res = train(args.data, args.out, cfg, seed=args.seed, progress=not args.no_progress)
    print(json.dumps(res, indent=2))
    return 0


def cmd_sample(args: argparse.Namespace) -> int:
    from deburr.prior.sampler import Prior

    check_writable_file(args.out, "--out")
    prior = Prior.load(args.ckpt)
    q = prior.sample(args.q0, args.v0, args.pos, np.asarray(args.rot).reshape(3, 3), n_samples=args.n,
                     steps=args.steps, guidance=args.guidance, seed=args.seed)
    t = prior.t_grid if prior.t_grid is not None else np.arange(q.shape[1], dtype=np.float64)
    np.savez(args.out, q=q, t=t)
    print(f"wrote {q.shape[0]} trajectories of {q.shape[1]} waypoints to {args.out}")
    return 0


def baseline_latency(batch: int, steps: int = 25, repeats: int = 20, n_tokens: int = 50) -> dict:
    """Plain encoder-decoder nn.Transformer (d=128, 2+2 layers) on ``n_tokens`` trajectory tokens,
    encoder re-run at every step, no guidance batching: the reference design of the notes."""
    import time

    import torch

    model = torch.nn.Transformer(d_model=128, nhead=4, num_encoder_layers=2, num_decoder_layers=2,
                                 dim_feedforward=512, batch_first=True).eval()
    inp, out = torch.nn.Linear(7, 128), torch.nn.Linear(128, 7)
    cond = torch.randn(batch, 3, 128)
    x = torch.randn(batch, n_tokens, 7)
    times = []
    with torch.inference_mode():
        for r in range(repeats + 3):
            t0 = time.perf_counter()
            for _ in range(steps):
                x = x - 0.01 * out(model(cond, inp(x)))
            if r >= 3:
                times.append((time.perf_counter() - t0) * 1e3)
    ts = np.asarray(times)
    return {"p50_ms": float(np.percentile(ts, 50)), "p99_ms": float(np.percentile(ts, 99)), "batch": batch}


def cmd_bench(args: argparse.Namespace) -> int:
    import torch

    from deburr.prior.config import PriorConfig
    from deburr.prior.diffusion import GaussianDiffusion
    from deburr.prior.model import DiffusionTransformer, count_parameters
    from deburr.prior.sampler import Prior, analytic_flops_per_sample, measure_latency

    if args.json:
        check_writable_file(args.json, "--json")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    if args.ckpt:
        prior = Prior.load(args.ckpt)
    else:
        cfg = PriorConfig().validate()
        prior = Prior(DiffusionTransformer(cfg.model), GaussianDiffusion(cfg.diffusion))
    results = {"params": count_parameters(prior.model), "model": prior.model.cfg.to_dict(), "runs": []}
    for b in args.batch:
        r = measure_latency(prior, b, steps=args.steps, repeats=args.repeats, guidance=args.guidance,
                            threads=args.threads)
        r["analytic_flops_per_sample"] = analytic_flops_per_sample(prior, args.steps, args.guidance)
        if args.baseline:
            base = baseline_latency(b, args.steps)
            r["baseline_p50_ms"] = base["p50_ms"]
            r["speedup_vs_baseline"] = base["p50_ms"] / r["p50_ms"]
        results["runs"].append(r)
        line = (f"batch {b:3d}  steps {args.steps}  guidance {r['guidance']:.2f}  p50 {r['p50_ms']:7.2f} ms  "
                f"p99 {r['p99_ms']:7.2f} ms  {r['flops_per_sample'] / 1e6:7.1f} MFLOP/sample")
        if args.baseline:
            line += f"  baseline p50 {r['baseline_p50_ms']:7.2f} ms  x{r['speedup_vs_baseline']:.1f}"
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from deburr.prior.evaluate import evaluate, format_table

    if args.json:
        check_writable_file(args.json, "--json")
    res = evaluate(args.ckpt, args.scene, n_queries=args.n_queries, seed=args.seed, data=args.data,
                   n_val=args.n_val, latency_repeats=args.repeats, threads=args.threads, progress=not args.no_progress,
                   n_planner=args.planner_queries)
    print(format_table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
        print(f"wrote {args.json}")
    return 0
