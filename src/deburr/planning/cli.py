"""Argument parsing for ``deburr dataset`` (wired into the main CLI by ``add_dataset_parser``).

    deburr dataset --scene FILE|NAME --n N --out PATH [--workers K] [--seed S] [--backend local|ray]
                   [--ik-choice authority|random] [--ik-tolerance FRAC]
    deburr dataset validate PATH

Handlers return an exit code: 0 ok, 1 validation failures (or no trajectory produced), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

from deburr.models.errors import ConfigError
from deburr.models.inputs import check_writable_dir, check_writable_file, nonneg_float, positive_int, seed_int


def add_dataset_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``dataset`` command (and its ``validate`` sub-command) to ``subparsers``."""
    p = subparsers.add_parser("dataset", help="generate a planned-trajectory dataset, or validate one",
                              description="Generate trajectories (IK -> OMPL -> OCP) into PATH, resumable.")
    p.add_argument("--scene", help="shipped scene name (e.g. workpiece) or YAML file")
    p.add_argument("--n", type=positive_int, help="number of trajectories to have in PATH")
    p.add_argument("--out", help="dataset directory (created; an existing one is resumed)")
    p.add_argument("--workers", type=positive_int, default=1, help="parallel workers (processes / Ray CPUs)")
    p.add_argument("--seed", type=seed_int, default=0, help="dataset seed")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: a local instance)")
    p.add_argument("--ik-choice", choices=("authority", "random"), default="authority",
                   help="IK posture of each task: best force authority subject to clearance (default), or any")
    p.add_argument("--ik-tolerance", type=nonneg_float, default=None,
                   help="authority: draw among the postures within this fraction of the best (default 0.05; 0: the best)")
    p.set_defaults(handler=dataset_generate_main)
    sub = p.add_subparsers(dest="dataset_command")
    v = sub.add_parser("validate", help="re-check every trajectory of a dataset")
    v.add_argument("path", help="dataset directory")
    v.add_argument("--json", default=None, help="also write the report to this JSON file")
    v.set_defaults(handler=dataset_validate_main)
    return p


def dataset_generate_main(args: argparse.Namespace) -> int:
    from deburr.planning.dataset import GenConfig, generate

    missing = [f"--{k}" for k in ("scene", "n", "out") if getattr(args, k) is None]
    if missing:
        print(f"deburr: error: dataset: missing {', '.join(missing)}", file=sys.stderr)
        return 2
    try:
        check_writable_dir(args.out, "--out")
        choice = {"ik_choice": args.ik_choice}
        if args.ik_tolerance is not None:
            choice["ik_tolerance"] = args.ik_tolerance
        stats = generate(args.scene, args.n, args.out, workers=args.workers, seed=args.seed, backend=args.backend,
                         config=GenConfig(**choice), ray_address=args.ray_address)
    except ConfigError as exc:
        print(f"deburr: error: dataset: {exc}", file=sys.stderr)
        return 2
    return 0 if stats["n_trajectories"] >= args.n else 1


def dataset_validate_main(args: argparse.Namespace) -> int:
    from deburr.planning.dataset import validate

    try:
        if args.json:
            check_writable_file(args.json, "--json")
        rep = validate(args.path)
    except ConfigError as exc:
        print(f"deburr: error: dataset validate: {exc}", file=sys.stderr)
        return 2
    print(rep.summary())
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rep.to_dict(), f, indent=1)
    return 0 if rep.ok else 1


def main(argv=None) -> int:
    """Stand-alone entry (``python -m deburr.planning.cli dataset ...``)."""
    parser = argparse.ArgumentParser(prog="deburr")
    add_dataset_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    raise SystemExit(main())
