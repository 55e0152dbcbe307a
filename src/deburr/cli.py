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


def _cmd_run(args) -> int:
    from deburr.ocp.demo import run_demo

    print("deburr run: the closed loop is not built yet; running the soft-contact OCP demo "
          "(tool tip pressed into one hole with 30 N, solved by CSQP).")
    run_demo(contact=args.contact)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="deburr", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="the main job")
    p.add_argument("--contact", choices=["1d", "3d"], default="3d")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("verify", help="check every derivative against finite differences, and the two worlds agree")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.set_defaults(func=_cmd_verify)

    p = sub.add_parser("scene", help="validate and describe a scene (shipped name or YAML file)")
    p.add_argument("scene", nargs="?")
    p.add_argument("--list", action="store_true", help="list the shipped scenes")
    p.set_defaults(func=_cmd_scene)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"deburr: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("deburr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
