"""``python -m bench.gateway``: the impairment gateway as its own process."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.errors import entry_point
from bench.gateway.flags import add_impairment_arguments, apply_impairment_arguments
from bench.gateway.host import GatewayHost
from bench.gateway.impairment import check_gateway
from bench.runtime.process import add_bus_arguments, add_runner_arguments, run_host_process
from bench.scenario import GatewaySetup, Scenario, load_scenario


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="bench-gateway",
        description="Impairment gateway between the plant and the vehicle segment. Forwards "
        "what the DBC routes across (AxleSpeed plant->vehicle, BrakeCylinderPressure "
        "vehicle->plant) with latency, jitter, loss, bursts, duplication, reordering, signal "
        "noise (re-encoded with a valid CRC) and optional corruption, releasing each frame at "
        "its absolute deadline. Rules come from the scenario's [gateway] table; the flags "
        "override its global knobs.",
    )
    parser.add_argument("--scenario", default="C1", help="scenario with the [gateway] rules")
    parser.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    add_impairment_arguments(parser)
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    return parser


def setup_from_args(args: argparse.Namespace) -> tuple[Scenario, GatewaySetup, int]:
    """The scenario, impairment and seed the flags describe (a BenchError if bad)."""
    scenario = load_scenario(args.scenario)
    setup = apply_impairment_arguments(scenario.gateway, args)
    return scenario, setup, scenario.seed if args.seed is None else args.seed


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scenario, setup, seed = setup_from_args(args)

    def make(catalogue):
        check_gateway(catalogue, setup, scenario.label, noise_flag=bool(args.noise))
        host = GatewayHost(catalogue, setup, seed)
        return host, host.segments

    return run_host_process(args, make, "Gateway")


if __name__ == "__main__":
    sys.exit(main())
