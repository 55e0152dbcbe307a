"""The ``deburr`` command line: one entry point, one subcommand per job.

Bad input (a malformed scene, an unknown hole, a bad flag) ends with a one-line message naming the
cause and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from deburr.models.errors import ConfigError


def _cmd_scene(args) -> int:
    from deburr.models.geometry import scene_solids
    from deburr.models.scene import load_scene, shipped_scenes
    from deburr.models.tool import load_tool

    if args.list:
        print("\n".join(shipped_scenes()))
        return 0
    if not args.scene:
        raise ConfigError("deburr scene: give a scene name or file, or --list")
    scene = load_scene(args.scene)
    tool = load_tool()
    for h in scene.holes:
        h.check_tip(tool.tip_radius)
    print(f"scene '{scene.name}' ({scene.source}): {len(scene.holes)} holes, {len(scene.obstacles)} obstacles, "
          f"{len(scene_solids(scene))} solids")
    for h in scene.holes:
        print(f"  {h.name}: centre {h.center.round(4).tolist()} axis {h.axis.round(4).tolist()} "
              f"radial distance {float((h.center[0] ** 2 + h.center[1] ** 2) ** 0.5):.3f} m")
    return 0


def _cmd_verify(args) -> int:
    from deburr.ocp.verify import verify_main

    return verify_main(args.json)


def _num(x, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def _print_summary(metrics: dict) -> None:
    rows = [(k, v) for k, v in metrics.items() if isinstance(v, dict)] if "normal_force_rmse_N" not in metrics \
        else [("run", metrics)]
    print(f"{'condition':<24} {'RMSE [N]':>9} {'|Ft|/Fn max':>11} {'cone viol [s]':>13} {'slip':>5} "
          f"{'collision':>9} {'clear [mm]':>10} {'success':>7} {'step p50/p99 [ms]':>19} {'misses':>6} {'fallb':>5}")
    for name, m in rows:
        t = m["mpc_solve_ms"]
        clear = None if m["min_clearance_m"] is None else 1e3 * m["min_clearance_m"]
        print(f"{str(name):<24} {_num(m['normal_force_rmse_N']):>9} {_num(m['tangential_to_normal_max']):>11} "
              f"{_num(m['friction_cone_violation_s']):>13} {str(m['slip']):>5} {str(m['collision']):>9} "
              f"{_num(clear, '.1f'):>10} {str(m['success']):>7} {_num(t['p50'], '.1f'):>9}/{_num(t['p99'], '.1f'):<9} "
              f"{m['deadline_misses']:>6} {m['fallbacks']:>5}")


def _print_holes(metrics: dict) -> None:
    if "normal_force_rmse_N" in metrics:  # a single hole (--holes with one number)
        _print_summary({"hole": metrics})
        return
    runs = [(k, v) for k, v in metrics.items() if isinstance(v, dict)] if "holes" not in metrics else [("run", metrics)]
    for name, m in runs:
        print(f"{name}: success rate {m['success_rate']:.2f}")
        _print_summary({h: hm for h, hm in zip(m.get("hole_names", range(len(m["holes"]))), m["holes"])})


def _run_config(args, preset: str, scene):
    """The run configuration of a closed-loop command: the preset, then the scene file's sections, then
    ``--config FILE``, then the flags (see deburr.scenarios.config)."""
    from dataclasses import replace

    from deburr.scenarios.config import RunConfig

    cfg = RunConfig.preset(preset).with_overrides(scene.run_config or None, f"scene '{scene.source or scene.name}'")
    if args.config:
        cfg = cfg.with_file(args.config)
    if args.solve_timing is not None:
        cfg = replace(cfg, mpc=replace(cfg.mpc, solve_timing=args.solve_timing))
    if args.seed is not None:
        cfg = cfg.with_overrides({"seed": args.seed}, "--seed")
    return cfg


def _cmd_scenario(args) -> int:
    from pathlib import Path

    from deburr.models.scene import load_scene
    from deburr.scenarios.manifest import utc_now, write_manifest

    if args.repetitions < 1:
        raise ConfigError("--repetitions must be >= 1")
    started = utc_now()
    out = Path(args.out)
    video = not args.no_video
    if args.number == 2:
        from deburr.scenarios.scenario2 import run_scenario2

        holes = None
        if args.holes:
            try:
                holes = [int(h) - 1 for h in args.holes.split(",")]
            except ValueError:
                raise ConfigError(f"--holes: a comma-separated list of hole numbers (1-based), got {args.holes!r}")
            if any(h < 0 for h in holes):
                raise ConfigError(f"--holes: hole numbers start at 1, got {args.holes!r}")
        scene = load_scene(args.scene or "workpiece")
        config = _run_config(args, "scenario2" if args.mpc == "paper" else "scenario1", scene)
        metrics = run_scenario2(out, dataset=args.dataset, scene=scene, config=config, video=video,
                                duration=args.duration, holes=holes)
        _print_holes(metrics)
    elif args.number == 3:
        from deburr.scenarios.scenario3 import SCENARIO3_PRESET, run_scenario3

        scene = load_scene(args.scene or "workpiece")
        config = _run_config(args, SCENARIO3_PRESET, scene)
        metrics = run_scenario3(out, use_prior=not args.no_prior, compare=args.compare, ckpt=args.ckpt,
                                scene=scene, config=config, video=video, duration=args.duration)
        _print_holes(metrics)
    else:
        from deburr.scenarios.scenario1 import ALL_CONDITIONS, Condition, run_condition, write_scenario1_report

        scene = load_scene(args.scene or "scenario1")
        config = _run_config(args, "scenario1", scene)
        conds = ALL_CONDITIONS if args.all else [Condition(args.contact, args.obstacle)]
        runs, video_file = {}, None
        for cond in conds:
            for rep in range(args.repetitions):
                name = cond.name if args.repetitions == 1 else f"{cond.name} (rep {rep + 1})"
                d = out / cond.slug / f"rep{rep + 1}"
                run_condition(cond, d, config=config, scene=scene, repetition=rep, video=video and rep == 0,
                              duration=args.duration)
                runs[name] = d
                if (d / "run.mp4").exists() and (video_file is None or (cond.obstacle and cond.contact == "3d")):
                    video_file = d / "run.mp4"
        metrics = write_scenario1_report(out, runs, video=video_file)
        _print_summary(metrics)
    write_manifest(out, config, started, extra={"scenario": args.number})
    print(f"deburr: wrote {out / 'report.html'}, {out / 'metrics.json'} and {out / 'manifest.json'}")
    return 0


def _cmd_demo(args) -> int:
    from deburr.ocp.demo import run_demo

    run_demo(contact=args.contact)
    return 0


def _cmd_run(args) -> int:
    print("deburr run: Scenario 1, 3D contact model, with the wall (collision constraint forearm-wall), "
          f"simulated; results in {args.out}/")
    args.number, args.all, args.contact, args.obstacle, args.repetitions = 1, False, "3d", True, 1
    args.scene = "scenario1"
    return _cmd_scenario(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="deburr", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def closed_loop_flags(p):
        p.add_argument("--out", default="runs/latest", help="output directory (default: runs/latest)")
        p.add_argument("--no-video", action="store_true", help="do not render the MP4")
        p.add_argument("--solve-timing", choices=["measured", "ideal"], default=None,
                       help="measured: a torque plan reaches the motors after its measured solve time "
                            "(default); ideal: at once (for development, said so in the report)")
        p.add_argument("--config", metavar="FILE", default=None,
                       help="run configuration (YAML with any of the sections mpc, world, sensor, timing and "
                            "seed) applied over the preset and the scene's own sections")
        p.add_argument("--seed", type=int, default=None, help="seed of the world's noise and disturbances "
                                                               "(default 0; repetition r uses seed + r)")
        p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")

    p = sub.add_parser("run", help="the main job: Scenario 1, 3D contact, with the wall")
    closed_loop_flags(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("scenario", help="run a scenario of the paper in the simulated world")
    p.add_argument("number", type=int, choices=[1, 2, 3], help="scenario number")
    p.add_argument("--contact", choices=["1d", "3d"], default="3d")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--obstacle", dest="obstacle", action="store_true", default=True, help="with the wall (default)")
    g.add_argument("--no-obstacle", dest="obstacle", action="store_false", help="without the wall")
    p.add_argument("--all", action="store_true", help="run the four conditions (1D/3D x no wall/wall)")
    p.add_argument("--repetitions", type=int, default=1)
    p.add_argument("--scene", default=None,
                   help="shipped scene name or YAML file (scenario 1: first hole; default scenario1 / workpiece)")
    p.add_argument("--dataset", default=None, help="scenario 2: motion dataset directory (default: shipped motions)")
    p.add_argument("--mpc", choices=["paper", "scenario1"], default="paper",
                   help="scenario 2: the paper's MPC (500 Hz, 30 ms horizon, 25 QP iterations; default) or "
                        "Scenario 1's (200 Hz, 300 ms, 150 QP iterations)")
    p.add_argument("--holes", default=None,
                   help="scenario 2: the holes to run, in this order, 1-based and comma-separated (default: all five)")
    p.add_argument("--no-prior", action="store_true", help="scenario 3: baseline references instead of the prior")
    p.add_argument("--compare", action="store_true", help="scenario 3: run with and without the prior")
    p.add_argument("--ckpt", default=None, help="scenario 3: prior checkpoint (default: the shipped one)")
    closed_loop_flags(p)
    p.set_defaults(func=_cmd_scenario)

    p = sub.add_parser("verify", help="check every derivative against finite differences, and the two worlds agree")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.set_defaults(func=_cmd_verify)

    from deburr.planning.cli import add_dataset_parser

    add_dataset_parser(sub)

    from deburr.prior.cli import add_subcommands as add_prior_parsers

    add_prior_parsers(sub)

    from deburr.bench.cli import add_bench_parser

    add_bench_parser(sub)

    p = sub.add_parser("demo", help="the soft-contact OCP alone: the tip pressed into a hole with 30 N, solved by CSQP")
    p.add_argument("--contact", choices=["1d", "3d"], default="3d")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("scene", help="validate and describe a scene (shipped name or YAML file)")
    p.add_argument("scene", nargs="?")
    p.add_argument("--list", action="store_true", help="list the shipped scenes")
    p.set_defaults(func=_cmd_scene)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        handler = getattr(args, "handler", None) or args.func
        return int(handler(args) or 0)
    except ConfigError as exc:
        print(f"deburr: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("deburr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
