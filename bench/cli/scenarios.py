"""``bench scenarios``: the built-in scenarios, or one of them in full."""

from __future__ import annotations

import argparse

from bench.config import ConfigError
from bench.scenario import builtin_scenarios, load_scenario, scenario_path


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "scenarios",
        help="list the built-in scenarios (or show one)",
        description="List the built-in scenarios. Any TOML file in the same format works with "
        "bench run --scenario PATH.",
    )
    parser.add_argument("--show", metavar="NAME", help="print one scenario file")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.show:
        load_scenario(args.show)
        print(scenario_path(args.show).read_text(), end="")
        return 0
    print(f"{'name':<14} {'adhesion':<9} {'braking':<16} {'load':<6} description")
    for path in builtin_scenarios():
        try:
            s = load_scenario(path)
        except ConfigError as exc:
            print(f"{path.stem:<14} (broken: {exc})")
            continue
        braking = ", ".join(
            f"{b.mode}" + (f" {b.demand:g}%" if b.mode == "service" else "") for b in s.brake
        )
        print(
            f"{s.name:<14} {s.adhesion.name:<9} {braking:<16} {s.train.load!s:<6} {s.description}"
        )
    return 0
