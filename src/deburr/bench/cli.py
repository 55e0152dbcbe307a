"""``deburr bench``: benchmark subcommands (``deburr bench mpc [--json FILE]``, ``deburr bench host``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from deburr.models.errors import ConfigError
from deburr.models.inputs import check_writable_file, nonneg_int, positive_float, positive_int, seed_int


def _int_list(text: str, what: str) -> tuple[int, ...]:
    try:
        out = tuple(int(p) for p in text.split(",") if p.strip())
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated integers, got {text!r}") from None
    if not out or any(v < 0 for v in out):
        raise ConfigError(f"{what} must be comma-separated integers >= 0, got {text!r}")
    return out


def _name_list(text: str, allowed, what: str) -> tuple[str, ...]:
    out = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in out if p not in allowed]
    if not out or bad:
        raise ConfigError(f"{what} must be comma-separated names out of {list(allowed)}, got {text!r}")
    return out


def _write_json(path: Path, result: dict) -> None:
    """The benchmark's result as JSON at ``path`` (its folder made), said on stdout."""
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"deburr bench: wrote {path}")


def _cmd_bench_scaling(args) -> int:
    from deburr.bench.mpc import PATHS, SETTINGS
    from deburr.bench.scaling import plot_scaling, run_scaling
    from deburr.ocp import QP_KERNELS

    steps = args.steps if args.steps is not None else (3 if args.quick else 100)
    kw = {"pairs": (0, 1), "nodes": (10,), "settings": ("scenario2",)} if args.quick else {}
    if args.pairs is not None:
        kw["pairs"] = _int_list(args.pairs, "--pairs")
    if args.nodes is not None:
        kw["nodes"] = _int_list(args.nodes, "--nodes")
        if 0 in kw["nodes"]:
            raise ConfigError("--nodes must be >= 1")
    if args.settings is not None:
        kw["settings"] = _name_list(args.settings, SETTINGS, "--settings")
    paths = _name_list(args.paths, PATHS, "--paths")
    kernels = _name_list(args.qp_kernels, QP_KERNELS, "--qp-kernels")
    result = run_scaling(steps=steps, warmup=2 if args.quick else 10, seed=args.seed, paths=paths, kernels=kernels,
                         **kw)
    figure = Path(args.figure) if args.figure else (Path(args.json).with_suffix(".png") if args.json
                                                    else Path("bench_scaling.png"))
    if args.json:
        _write_json(Path(args.json), result)
    if figure.parent != Path(""):
        figure.parent.mkdir(parents=True, exist_ok=True)
    plot_scaling(result, figure)
    print(f"deburr bench: wrote {figure}")
    return 0


def _cmd_bench_mpc(args) -> int:
    if args.scaling:
        return _cmd_bench_scaling(args)
    from deburr.bench.mpc import PATHS, run_benchmark, select_configs

    if args.pairs is not None or args.nodes is not None or args.settings is not None or args.qp_kernels != "fixed-size":
        raise ConfigError("--pairs, --nodes, --settings and --qp-kernels go with --scaling")
    paths = _name_list(args.paths, PATHS, "--paths")
    if args.json:
        check_writable_file(args.json, "--json")
    steps = args.steps if args.steps is not None else (10 if args.quick else 300)
    warmup = 3 if args.quick else 10
    rtf_duration = args.loop_duration if args.loop_duration is not None else (0.05 if args.quick else 2.0)
    result = run_benchmark(steps=steps, warmup=warmup, backend=args.backend, configs=select_configs(args.configs),
                           rtf_duration=rtf_duration, seed=args.seed, threads=args.threads, paths=paths)
    if args.json:
        _write_json(Path(args.json), result)
    return 0


def _cmd_bench_host(args) -> int:
    from deburr.bench.host import measure_host

    if args.json:
        check_writable_file(args.json, "--json")
    result = measure_host(seconds=args.seconds)
    if args.json:
        _write_json(Path(args.json), result)
    return 0


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``bench`` (with its ``mpc`` subcommand) to the ``deburr`` subparsers; each sets ``handler``."""
    p = subparsers.add_parser("bench", help="benchmarks (step times against a baseline measured in the same run)")
    sub = p.add_subparsers(dest="bench_command", required=True)
    m = sub.add_parser(
        "mpc", help="MPC step time on replayed Scenario 1 deburring steps, 16 configurations, rigid baseline",
        description="Drives ForceFeedbackMPC over synthesised measurements of a Scenario 1 deburring pass for "
                    "contact 1d/3d x wall pair off/on x Scenario 1/2 settings x fixed 3 SQP / tolerance, beside "
                    "Crocoddyl's rigid free-dynamics OCP with the same settings; then a short closed loop for the "
                    "realtime factor. Timings depend on the machine's load: compare ratios, not milliseconds.")
    m.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    m.add_argument("--steps", type=positive_int, default=None, help="timed steps per configuration (default 300; 10 with --quick)")
    m.add_argument("--quick", action="store_true", help="few steps and a very short closed loop (for tests)")
    m.add_argument("--backend", choices=["native", "python"], default="native",
                   help="action models of the soft-contact OCP (default native C++; python is much slower)")
    m.add_argument("--configs", default=None, metavar="GLOBS",
                   help="comma-separated globs over names like 3d-wall-scenario1-fixed3 (default: all 16)")
    m.add_argument("--loop-duration", type=positive_float, default=None, metavar="S",
                   help="simulated seconds of the closed-loop realtime-factor run (default 2; 0.05 with --quick)")
    m.add_argument("--threads", type=nonneg_int, default=1,
                   help="threads of each problem's calc/calcDiff and CSQP backward pass (default 1; 0 keeps "
                        "Crocoddyl's default, 2 here, whose OpenMP threads stall for seconds on a loaded machine)")
    m.add_argument("--seed", type=seed_int, default=0, help="seed of the state and force noise")
    m.add_argument("--scaling", action="store_true",
                   help="instead: whole-step p50/p99 against collision pairs (0, 1, 4, 8, 16) and nodes (10, 15, 30, "
                        "50), Scenario 1 and 2 settings, 3D, exactly 3 SQP, the rigid baseline with the same pairs "
                        "(default 100 steps per configuration); writes a PNG figure")
    m.add_argument("--paths", default="native", metavar="LIST",
                   help="controller step paths, comma-separated: native (the whole step in one native call, the "
                        "default) and/or python (the per-node Python path); with --scaling, several are interleaved "
                        "step by step")
    m.add_argument("--pairs", default=None, metavar="LIST",
                   help="--scaling: numbers of collision pairs, comma-separated (default 0,1,4,8,16)")
    m.add_argument("--nodes", default=None, metavar="LIST",
                   help="--scaling: numbers of nodes, comma-separated (default 10,15,30,50)")
    m.add_argument("--settings", default=None, metavar="LIST",
                   help="--scaling: controller presets, comma-separated (default scenario1,scenario2)")
    m.add_argument("--qp-kernels", default="fixed-size", metavar="LIST",
                   help="--scaling: the controllers' QP kernels, comma-separated: fixed-size (deburr's FastCSQP, the "
                        "default) and/or csqp (mim-solvers' own); several are interleaved step by step, the rigid "
                        "baseline runs the first")
    m.add_argument("--figure", metavar="PNG", default=None,
                   help="figure of --scaling (default: the --json FILE with .png, else bench_scaling.png)")
    m.set_defaults(handler=_cmd_bench_mpc)
    h = sub.add_parser(
        "host", help="how often the machine pauses a running program, and for how long (no controller code)",
        description="Reads the monotonic clock in a tight loop and counts the gaps between readings (1, 5, 10, 20, "
                    "30, 50, 100 ms): the pauses of the host that a measured-timing run counts as solve time. Run it "
                    "on an otherwise idle machine, beside the runs it explains.")
    h.add_argument("--seconds", type=positive_float, default=20.0, help="length of the measurement (default 20 s)")
    h.add_argument("--json", metavar="FILE", help="also write the result as JSON")
    h.set_defaults(handler=_cmd_bench_host)
    return p
