"""The ``deburr`` command line: one entry point, one subcommand per job.

Bad input (a malformed scene, an unknown hole, a bad flag, a number out of range, an output path that
cannot be written, a non-empty output folder) ends with one line ``deburr: error: ...`` naming the cause
and exit status 2, never a traceback. Output paths and numbers are checked before any work.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading

from deburr.models.errors import ConfigError
from deburr.models.inputs import (check_writable_dir, check_writable_file, positive_float, positive_int,
                                  prepare_out_dir, seed_int)

DEFAULT_OUT = "runs/latest"


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors under the project's single prefix (subcommands inherit it)."""

    def error(self, message: str):
        self.exit(2, f"deburr: error: {message.splitlines()[0]}\n")


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("deburr")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _cmd_scene(args) -> int:
    from deburr.models.geometry import scene_solids
    from deburr.models.scene import load_scene, shipped_scenes
    from deburr.models.tool import load_tool

    if args.list:
        print("\n".join(shipped_scenes()))
        return 0
    if not args.scene:
        raise ConfigError("scene: give a scene name or file, or --list")
    from deburr.models.robot import build_robot
    from deburr.models.workspace import check_workspace

    scene = load_scene(args.scene)
    tool = load_tool()
    for h in scene.holes:
        h.check_tip(tool.tip_radius)
    check_workspace(build_robot(), scene)
    print(f"scene '{scene.name}' ({scene.source}): {len(scene.holes)} holes, {len(scene.obstacles)} obstacles, "
          f"{len(scene_solids(scene))} solids")
    for h in scene.holes:
        print(f"  {h.name}: centre {h.center.round(4).tolist()} axis {h.axis.round(4).tolist()} "
              f"radial distance {float((h.center[0] ** 2 + h.center[1] ** 2) ** 0.5):.3f} m")
    return 0


def _cmd_verify(args) -> int:
    from deburr.ocp.verify import verify_main

    if args.json:
        check_writable_file(args.json, "--json")
    return verify_main(args.json, seed=args.seed)


def _num(x, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def _print_summary(metrics: dict) -> None:
    rows = [(k, v) for k, v in metrics.items() if isinstance(v, dict)] if "normal_force_rmse_N" not in metrics \
        else [("run", metrics)]
    print(f"{'condition':<24} {'RMSE [N]':>9} {'true':>6} {'|Ft|/Fn max':>11} {'true':>6} {'cone viol [s]':>13} "
          f"{'true':>6} {'slip':>5} "
          f"{'collision':>9} {'clear [mm]':>10} {'success':>7} {'step p50/p99 [ms]':>19} {'misses':>6} {'fallb':>5}")
    for name, m in rows:
        t = m["mpc_solve_ms"]
        clear = None if m["min_clearance_m"] is None else 1e3 * m["min_clearance_m"]
        print(f"{str(name):<24} {_num(m['normal_force_rmse_N']):>9} {_num(m.get('normal_force_rmse_true_N')):>6} "
              f"{_num(m['tangential_to_normal_max']):>11} {_num(m.get('tangential_to_normal_max_true')):>6} "
              f"{_num(m['friction_cone_violation_s']):>13} {_num(m.get('friction_cone_violation_true_s')):>6} "
              f"{str(m['slip']):>5} {str(m['collision']):>9} "
              f"{_num(clear, '.1f'):>10} {str(m['success']):>7} {_num(t['p50'], '.1f'):>9}/{_num(t['p99'], '.1f'):<9} "
              f"{m['deadline_misses']:>6} {m['fallbacks']:>5}")


def _print_holes(metrics: dict) -> None:
    if "normal_force_rmse_N" in metrics:  # a single hole (--holes with one number)
        _print_summary({"hole": metrics})
        return
    runs = [(k, v) for k, v in metrics.items() if isinstance(v, dict) and "holes" in v] if "holes" not in metrics \
        else [("run", metrics)]
    for name, m in runs:
        print(f"{name}: success rate {m['success_rate']:.2f}")
        _print_summary({h: hm for h, hm in zip(m.get("hole_names", range(len(m["holes"]))), m["holes"])})


def _run_config(args, preset: str, scene, collision: str = "paper", mpc_changes: dict | None = None):
    """The run configuration of a closed-loop command: the preset (with the scenario's collision model and its own
    ``mpc_changes``), then the scene file's sections, then ``--config FILE``, then the flags (see
    deburr.scenarios.config)."""
    from dataclasses import replace

    from deburr.scenarios.config import RunConfig

    cfg = RunConfig.preset(preset, collision=collision, **(mpc_changes or {})).with_overrides(
        scene.run_config or None, f"scene '{scene.source or scene.name}'")
    if args.config:
        cfg = cfg.with_file(args.config)
    if args.solve_timing is not None:
        cfg = replace(cfg, mpc=replace(cfg.mpc, solve_timing=args.solve_timing))
    if getattr(args, "collision", None) is not None:
        cfg = replace(cfg, mpc=replace(cfg.mpc, collision=args.collision))
    if getattr(args, "friction_cone", False):
        cfg = replace(cfg, mpc=replace(cfg.mpc, friction_cone=True))
    if getattr(args, "friction", None) is not None:
        from deburr.control.mpc import CONE_SAFETY_FACTOR

        # the world's tip friction; the controller's cone is told the same coefficient (times its safety factor)
        cfg = replace(cfg, world=replace(cfg.world, friction=args.friction),
                      mpc=replace(cfg.mpc, friction_cone_mu=CONE_SAFETY_FACTOR * args.friction))
    if args.seed is not None:
        cfg = cfg.with_overrides({"seed": args.seed}, "--seed")
    return cfg


# flags that belong to one scenario only (refused with another one): flag -> (attribute, scenario)
SCENARIO_ONLY = {"--contact": ("contact", 1), "--obstacle/--no-obstacle": ("obstacle", 1), "--all": ("all", 1),
                 "--repetitions": ("repetitions", 1), "--controller": ("controller", 1),
                 "--controllers": ("controllers", 1), "--wall-only": ("wall_only", 1), "--friction": ("friction", 1),
                 "--assumed-stiffness": ("assumed_stiffness", 1), "--position-scale": ("position_scale", 1),
                 "--running-scale": ("running_scale", 1), "--dataset": ("dataset", 2), "--mpc": ("mpc", 2),
                 "--holes": ("holes", 2), "--no-prior": ("no_prior", 3), "--compare": ("compare", 3),
                 "--ckpt": ("ckpt", 3), "--order": ("order", 3)}


def _check_scenario_flags(args) -> None:
    for flag, (attr, number) in SCENARIO_ONLY.items():
        value = getattr(args, attr, None)
        given = value is not None if attr == "obstacle" else value not in (None, False)
        if given and args.number != number:
            raise ConfigError(f"{flag} is a flag of scenario {number}, not of scenario {args.number}")
    if args.contact is None:
        args.contact = "3d"
    if args.obstacle is None:
        args.obstacle = True
    if args.repetitions is None:
        args.repetitions = 1
    if args.mpc is None:
        args.mpc = "paper"
    if args.controller is None:
        args.controller = "ffmpc"


def _out_dir(args):
    """``--out``, checked before any work: writable and empty, or (``--overwrite``, or the default
    ``runs/latest`` of a previous run) emptied."""
    return prepare_out_dir(args.out, args.overwrite or args.out == DEFAULT_OUT, "--out")


def _scenario1_conditions(args):
    """Scenario 1's conditions (one, the four of --all, or the controller comparison of --controllers) and the
    classical controller's options."""
    from dataclasses import replace

    from deburr.scenarios.scenario1 import ALL_CONDITIONS, Condition, comparison_conditions

    cone = args.friction_cone
    if cone and (args.contact != "3d" or args.controller != "ffmpc") and not args.all:
        raise ConfigError("--friction-cone needs --contact 3d and the ffmpc controller")
    if args.controllers is not None:
        if not args.all:
            raise ConfigError("--controllers goes with --all (use --controller for one run)")
        names = [c.strip() for c in args.controllers.split(",") if c.strip()]
        bad = [c for c in names if c not in ("ffmpc", "classical")]
        if bad or not names:
            raise ConfigError(f"--controllers: a comma list of ffmpc, classical, got {args.controllers!r}")
        conds = comparison_conditions(tuple(names), (True,) if args.wall_only else (False, True))
    elif args.wall_only:
        raise ConfigError("--wall-only goes with --controllers")
    elif args.all:
        conds = [replace(c, friction_cone=cone and c.contact == "3d") for c in ALL_CONDITIONS]
    else:
        conds = [Condition(args.contact, args.obstacle, controller=args.controller, friction_cone=cone)]
    options = {k: getattr(args, k) for k in ("assumed_stiffness", "position_scale", "running_scale")
               if getattr(args, k) is not None}
    if options and not any(c.controller == "classical" for c in conds):
        raise ConfigError("--assumed-stiffness, --position-scale and --running-scale are flags of the classical controller")
    return conds, options


def _cmd_scenario(args) -> int:
    from dataclasses import replace

    from deburr.models.robot import build_robot
    from deburr.models.scene import load_scene
    from deburr.models.workspace import check_workspace
    from deburr.scenarios.manifest import utc_now, write_manifest

    _check_scenario_flags(args)
    # everything that can be wrong with the input is checked before the output folder is touched
    holes = None
    if args.number == 2 and args.holes:
        try:
            holes = [int(h) - 1 for h in args.holes.split(",")]
        except ValueError:
            raise ConfigError(f"--holes: a comma-separated list of hole numbers (1-based), got {args.holes!r}")
        if any(h < 0 for h in holes):
            raise ConfigError(f"--holes: hole numbers start at 1, got {args.holes!r}")
    scene = load_scene(args.scene or ("scenario1" if args.number == 1 else "workpiece"))
    # scenario 1 deburrs the first hole of its scene
    check_workspace(build_robot(), replace(scene, holes=scene.holes[:1]) if args.number == 1 else scene)
    changes = None
    if args.number == 2:
        preset = "scenario2" if args.mpc == "paper" else "scenario1"
    elif args.number == 3:
        from deburr.scenarios.scenario3 import SCENARIO3_MPC_CHANGES as changes
        from deburr.scenarios.scenario3 import SCENARIO3_PRESET as preset
    else:
        preset = "scenario1"
    # Scenarios 2 and 3 keep the whole arm and tool clear of the workpiece; Scenario 1 has the paper's single pair
    config = _run_config(args, preset, scene, collision="paper" if args.number == 1 else "wholebody",
                         mpc_changes=changes)
    if args.number == 1:
        conds, options = _scenario1_conditions(args)
    if args.number == 3 and args.ckpt and not args.no_prior:
        from deburr.prior.checkpoint import load_checkpoint

        load_checkpoint(args.ckpt)
    started = utc_now()
    out = _out_dir(args)
    video = not args.no_video
    if args.number == 2:
        from deburr.scenarios.scenario2 import run_scenario2

        metrics = run_scenario2(out, dataset=args.dataset, scene=scene, config=config, video=video,
                                duration=args.duration, holes=holes)
        _print_holes(metrics)
    elif args.number == 3:
        from deburr.scenarios.scenario3 import run_scenario3

        metrics = run_scenario3(out, use_prior=not args.no_prior, compare=args.compare, ckpt=args.ckpt,
                                scene=scene, config=config, video=video, duration=args.duration,
                                order_mode=args.order or "paper")
        _print_holes(metrics)
    else:
        from deburr.scenarios.scenario1 import run_condition, write_scenario1_report

        runs, video_file = {}, None
        for cond in conds:
            for rep in range(args.repetitions):
                name = cond.name if args.repetitions == 1 else f"{cond.name} (rep {rep + 1})"
                d = out / cond.slug / f"rep{rep + 1}"
                run_condition(cond, d, config=config, scene=scene, repetition=rep, video=video and rep == 0,
                              duration=args.duration,
                              controller_options=options if cond.controller == "classical" else None)
                runs[name] = d
                if video and (d / "run.mp4").exists() and (video_file is None or (cond.obstacle and cond.contact == "3d")):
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
    args.scene, args.dataset, args.mpc, args.holes, args.no_prior, args.compare, args.ckpt = ("scenario1", None, None,
                                                                                               None, False, False, None)
    args.controller, args.controllers, args.wall_only, args.friction, args.collision = None, None, False, None, None
    args.assumed_stiffness = args.position_scale = args.running_scale = None
    return _cmd_scenario(args)


def _cmd_campaign(args) -> int:
    from deburr.scenarios.campaign import base_config, rerun_command, rerun_trial, run_campaign

    if args.rerun:
        given = [f for f, v in (("--scenario", args.scenario), ("--n", args.n), ("--workers", args.workers),
                                ("--backend", args.backend), ("--duration", args.duration), ("--mpc", args.mpc),
                                ("--config", args.config), ("--solve-timing", args.solve_timing),
                                ("--seed", args.seed)) if v is not None]
        if given:
            raise ConfigError(f"--rerun takes the trial's own settings; {', '.join(given)} cannot be given with it")
        from pathlib import Path

        if not (Path(args.rerun) / "trial.json").is_file():
            raise ConfigError(f"--rerun '{args.rerun}': no trial.json there (give a trial folder of a campaign)")
        out = Path(args.out) if args.out else Path(args.rerun) / "rerun"
        prepare_out_dir(out, args.overwrite or not args.out, "--out")
        row, old = rerun_trial(args.rerun, out, video=not args.no_video)
        keys = ("status", "success", "normal_force_rmse_N", "slip", "collision", "deadline_misses", "fallbacks")
        print(f"{'':<22} {'rerun':>12} {'recorded':>12}")
        for k in keys:
            print(f"{k:<22} {str(row.get(k)):>12} {str(old.get(k) if old else None):>12}")
        if row.get("error"):
            print(f"deburr: the trial stopped: {row['error']}")
        print(f"deburr: wrote {out}")
        return 0
    missing = [f for f, v in (("--scenario", args.scenario), ("--n", args.n), ("--out", args.out)) if v is None]
    if missing:
        raise ConfigError(f"campaign needs {', '.join(missing)} (or --rerun TRIAL_DIR)")
    if args.mpc is not None and args.scenario != 2:
        raise ConfigError("--mpc is a flag of scenario 2, not of scenario 1")
    from pathlib import Path

    out = Path(args.out)
    resumable = (out / "campaign_meta.json").is_file()
    if args.overwrite or not resumable:
        prepare_out_dir(out, args.overwrite, "--out")
    else:
        check_writable_dir(out, "--out")
    if args.backend == "ray":
        from deburr.planning.pool import import_ray

        import_ray()
    base = base_config(args.scenario, args.mpc, args.config, args.solve_timing)
    doc = run_campaign(out, args.scenario, args.n, seed=args.seed or 0, workers=args.workers or 1,
                       backend=args.backend or "local", duration=args.duration, base=base)
    ci = doc["success_rate_ci95"]
    print(f"campaign: {doc['n_trials']} trials, success rate {doc['success_rate']:.2f} "
          f"(95 % CI {ci[0]:.2f}-{ci[1]:.2f}); no slip/collision/reflex/error {doc['survival_rate']:.2f}; "
          f"errors {doc['n_errors']}, slips {doc['slips']}, collisions {doc['collisions']}, "
          f"reflex stops {doc.get('reflex_stops', 0)}, "
          f"non-finite torques {doc['nonfinite_torques']}")
    for f in doc["failures"][:5]:
        why = ("collision" if f["collision"] else "slip" if f["slip"] else
               "reflex stop" if f.get("reflex_stop") else "passes not completed")
        print(f"  trial {f['trial']}: {f['error'] or why}"
              f"; rerun: {f['rerun']}")
    print(f"deburr: wrote {out / 'campaign.json'} and {out / 'report.html'} (rerun any trial: "
          f"{rerun_command(out / 'trial_0000')})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="deburr", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"deburr {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    def closed_loop_flags(p):
        p.add_argument("--out", default=DEFAULT_OUT,
                       help=f"output directory, new or empty (default: {DEFAULT_OUT}, replaced on each run)")
        p.add_argument("--overwrite", action="store_true",
                       help="replace the files of a previous run in --out (a folder without manifest.json is never emptied)")
        p.add_argument("--no-video", action="store_true", help="do not render the MP4")
        p.add_argument("--solve-timing", choices=["measured", "ideal"], default=None,
                       help="measured: a torque plan reaches the motors after its measured solve time "
                            "(default); ideal: at once (for development, said so in the report)")
        p.add_argument("--config", metavar="FILE", default=None,
                       help="run configuration (YAML with any of the sections mpc, world, sensor, timing and "
                            "seed) applied over the preset and the scene's own sections")
        p.add_argument("--seed", type=seed_int, default=None, help="seed of the world's noise and disturbances "
                                                                    "(default 0; repetition r uses seed + r)")
        p.add_argument("--duration", type=positive_float, default=None, help="stop after this many simulated seconds")
        p.add_argument("--friction-cone", dest="friction_cone", action="store_true", default=False,
                       help="3D force-feedback MPC: the friction pyramid (mu_c = 0.8 x the world's friction) on the "
                            "predicted force")

    p = sub.add_parser("run", help="the main job: Scenario 1, 3D contact, with the wall")
    closed_loop_flags(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("scenario", help="run a scenario of the paper in the simulated world")
    p.add_argument("number", type=int, choices=[1, 2, 3], help="scenario number")
    p.add_argument("--contact", choices=["1d", "3d"], default=None, help="scenario 1: contact model (default 3d)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--obstacle", dest="obstacle", action="store_true", default=None,
                   help="scenario 1: with the wall (default)")
    g.add_argument("--no-obstacle", dest="obstacle", action="store_false", help="scenario 1: without the wall")
    p.add_argument("--all", action="store_true", help="scenario 1: the four conditions (1D/3D x no wall/wall)")
    p.add_argument("--repetitions", type=positive_int, default=None, help="scenario 1: runs per condition (default 1)")
    p.add_argument("--controller", choices=["ffmpc", "classical"], default=None,
                   help="scenario 1: the force-feedback MPC (default) or the classical rigid pose-tracking MPC")
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help="scenario 1 with --all: comma list of ffmpc,classical; per wall setting the rows 1D, 3D, "
                        "3D + friction cone (ffmpc) and classical")
    p.add_argument("--wall-only", action="store_true", help="scenario 1 with --controllers: only the wall condition")
    p.add_argument("--friction", type=positive_float, default=None, metavar="MU",
                   help="scenario 1: the world's tip friction coefficient (default 0.6); the friction cone then uses "
                        "mu_c = 0.8 MU")
    p.add_argument("--assumed-stiffness", type=positive_float, default=None,
                   help="classical: the contact stiffness K [N/m] it assumes (reference offset f_ref / K; default 1200, "
                        "tuned in Scenario 1)")
    p.add_argument("--position-scale", type=positive_float, default=None,
                   help="classical: factor on the phases' position weights (default 1)")
    p.add_argument("--running-scale", type=positive_float, default=None,
                   help="classical: factor on the running nodes' weights (default 1: the soft-contact OCP's "
                        "objective)")
    p.add_argument("--scene", default=None,
                   help="shipped scene name or YAML file (scenario 1: first hole; default scenario1 / workpiece)")
    p.add_argument("--dataset", default=None, help="scenario 2: motion dataset directory (default: shipped motions)")
    p.add_argument("--mpc", choices=["paper", "scenario1"], default=None,
                   help="scenario 2: the paper's MPC (500 Hz, 30 ms horizon, 25 QP iterations; default) or "
                        "Scenario 1's (200 Hz, 300 ms, 150 QP iterations)")
    p.add_argument("--holes", default=None,
                   help="scenario 2: the holes to run, in this order, 1-based and comma-separated (default: all five)")
    p.add_argument("--collision", choices=["paper", "wholebody"], default=None,
                   help="collision constraints of the MPC: the paper's single pair (forearm / wall or base plane; "
                        "default of scenario 1) or every robot capsule against every scene solid, the nearest "
                        "pairs chosen each step (default of scenarios 2 and 3)")
    p.add_argument("--no-prior", action="store_true", help="scenario 3: baseline references instead of the prior")
    p.add_argument("--compare", action="store_true", help="scenario 3: run with and without the prior")
    p.add_argument("--ckpt", default=None, help="scenario 3: prior checkpoint (default: the shipped one)")
    p.add_argument("--order", choices=["paper", "auto"], default=None,
                   help="scenario 3: the paper's ad hoc hole order, back to rest between holes (default), or the "
                        "order of least travel time, with straight motions between holes where the prior offers them")
    closed_loop_flags(p)
    p.set_defaults(func=_cmd_scenario)

    p = sub.add_parser("campaign", help="robustness campaign: N closed-loop trials in randomised worlds, resumable")
    p.add_argument("--scenario", type=int, choices=[1, 2], default=None, help="scenario of every trial")
    p.add_argument("--n", type=positive_int, default=None, help="number of trials")
    p.add_argument("--seed", type=seed_int, default=None, help="campaign seed: trial i draws from (seed, i) (default 0)")
    p.add_argument("--out", default=None, help="campaign folder (new, empty, or a campaign to resume)")
    p.add_argument("--overwrite", action="store_true", help="start the campaign in --out afresh")
    p.add_argument("--workers", type=positive_int, default=None, help="parallel trials (default 1)")
    p.add_argument("--backend", choices=["local", "ray"], default=None,
                   help="local: a pool of processes (default); ray: the optional ray package")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="simulated seconds of each trial (default: the whole task)")
    p.add_argument("--mpc", choices=["paper", "scenario1"], default=None, help="scenario 2: the MPC preset")
    p.add_argument("--config", metavar="FILE", default=None, help="run configuration the trials vary")
    p.add_argument("--solve-timing", choices=["measured", "ideal"], default=None)
    p.add_argument("--rerun", metavar="TRIAL_DIR", default=None,
                   help="run one trial again from its folder (same world, seed, push and dropout)")
    p.add_argument("--no-video", action="store_true", help="with --rerun: do not render the MP4")
    p.set_defaults(func=_cmd_campaign)

    p = sub.add_parser("verify", help="check every derivative against finite differences, and the two worlds agree")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the random states (default 0)")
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


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM (``kill``) ends a command as Ctrl-C does: a campaign or dataset stops its pool's workers (killed with
    the main process alone, they ran on orphaned, still writing into the output folder) and a run keeps its partial
    log marked interrupted. Only in the main thread (where Python delivers signals); the old handler comes back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def main(argv: list[str] | None = None) -> int:
    with sigterm_as_interrupt():
        return _main(argv)


def _main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a bad flag (already reported on one line)
        return int(exc.code or 0)
    try:
        handler = getattr(args, "handler", None) or args.func
        return int(handler(args) or 0)
    except ConfigError as exc:
        print(f"deburr: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file that cannot be read or written, named
        where = f"'{exc.filename}': " if exc.filename else ""
        print(f"deburr: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("deburr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
