"""The ``bevrender`` command: one subcommand per job (simulate, evaluate, ...)."""

from __future__ import annotations

import argparse
import sys

from bevrender_ros.errors import BevrenderError
from bevrender_ros.runtime import configure_process


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog='bevrender',
        description='BEVRender localization against an aerial map: simulate worlds, evaluate, '
                    'train, export, replay bags, calibrate a rig from a bag, lift the shadows '
                    'of an orthophoto.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    # Imported here so that `bevrender --help` stays fast and a broken optional part (e.g. the
    # network) cannot take the other subcommands down with it.
    from bevrender_ros.evaluation import cli as evaluation_cli
    from bevrender_ros import calibrate, demo, replay, shadow_lifting
    from bevrender_ros.sim import cli as sim_cli
    from bevrender_ros.sim import orthophotos
    from bevrender_ros.training import cli as training_cli
    sim_cli.register(sub)
    orthophotos.register(sub)
    evaluation_cli.register(sub)
    replay.register(sub)
    calibrate.register(sub)
    shadow_lifting.register(sub)
    training_cli.register(sub)
    demo.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bevrender`` console script.

    Bad input anywhere below (a :class:`~bevrender_ros.errors.BevrenderError`) ends the command
    with its one-line message and exit code 2, never a traceback.
    """
    configure_process()  # before torch loads
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BevrenderError as exc:
        print(f'bevrender {args.command}: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
