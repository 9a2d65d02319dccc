"""The ``bench`` command: one module per subcommand, each adding its own parser."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench import __version__
from bench.argparsing import ArgumentParser
from bench.cli import agent, bus, dbc, doctor, monitor, report, run, scenarios, sweep
from bench.errors import entry_point

SUBCOMMANDS = (run, sweep, report, scenarios, bus, dbc, agent, monitor, doctor)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="bench",
        description="Software HIL bench for rail braking: train plant, air braking unit and "
        "adhesion estimator as separate processes on CAN.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(title="subcommands", dest="command", metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_subparser(subparsers)
    return parser


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
