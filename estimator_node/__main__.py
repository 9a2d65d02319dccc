"""``estimator-node``: the adhesion estimator on a bus, or offline.

estimator-node [run] [--interface socketcan --channel can0 --bitrate 500000] [options]
estimator-node replay LOG --out estimates.csv [options]
estimator-node offline --csv data.csv --out estimates.csv [options]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.codec import Catalogue
from bench.errors import UsageError, entry_point
from bench.runtime.host import NodeHost
from bench.runtime.process import (
    EXIT_OK,
    add_bus_arguments,
    add_interface_arguments,
    add_runner_arguments,
    add_secoc_arguments,
    run_host_process,
    secoc_key_from_args,
    single_interface,
)
from bench.vehicle import load_vehicle
from estimator_node.bank import EstimatorBank
from estimator_node.node import METHODS, EstimatorNode, make_bank
from estimator_node.replay import Report, offline_csv, replay_log, write_rows

DEFAULT_CONTEXT = "estimator"


def _delay(text: str) -> float | None:
    if text == "auto":
        return None
    try:
        value = float(text.removesuffix("s"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or seconds, got {text!r}") from None
    if not 0.0 <= value <= 2.0:
        raise argparse.ArgumentTypeError(f"delay must be between 0 and 2 s, got {value}")
    return value


def add_estimator_arguments(parser: argparse.ArgumentParser, default_delay: str) -> None:
    group = parser.add_argument_group("estimator")
    group.add_argument(
        "--method",
        choices=METHODS,
        default="paper",
        help="paper (the seed paper's method, default), kalman (baseline) or fixed-lag "
        "(beyond the paper: a centred differentiator whose estimate is of --lag earlier)",
    )
    group.add_argument(
        "--vehicle",
        help="vehicle file name or path (default emu_car): wheel "
        "radius, wheelset inertia, brake-force chain with pad friction, masses",
    )
    group.add_argument("--wheel-radius", type=float, help="assumed wheel radius, m")
    group.add_argument("--inertia", type=float, help="assumed wheelset inertia, kg m^2")
    group.add_argument("--mass", type=float, help="car mass until a BrakeCommand brings the load")
    group.add_argument(
        "--pressure-delay",
        type=_delay,
        default=_delay(default_delay),
        help="how much earlier the pressure that acted was received than the speed it "
        "produced: seconds, or 'auto' to estimate it from the data "
        f"(default {default_delay}; on the bench 2 x gateway latency + 0.01)",
    )
    group.add_argument("--filter-bandwidth", type=float, help="paper: lambda, 1/s (50)")
    group.add_argument("--forgetting", type=float, help="paper: beta0, 1/s (60)")
    group.add_argument("--force-noise", type=float, help="kalman: q_F, N^2/s (4e6)")
    group.add_argument(
        "--lag",
        type=float,
        help="fixed-lag: the published lag, s (default 0.1; at most 0.255, the DBC's Lag "
        "range); each estimate is of the wheel this long before its speed sample",
    )
    group.add_argument("--measurement-sigma", type=float, help="kalman: speed sigma (0.05)")


_POSITIVE = (
    "wheel_radius",
    "inertia",
    "mass",
    "filter_bandwidth",
    "forgetting",
    "force_noise",
    "measurement_sigma",
    "lag",
)


def bank_from_args(args: argparse.Namespace, sample_s: float) -> EstimatorBank:
    """The bank the estimator flags describe (a ValueError naming the flag if one is bad);
    ``sample_s``: the axle speeds' period, the DBC's AxleSpeed cycle time."""
    for name in _POSITIVE:
        value = getattr(args, name)
        if value is not None and not 0.0 < value < math.inf:
            raise UsageError(f"--{name.replace('_', '-')}", f"must be a number > 0, got {value}")
    overrides = {
        key: value
        for key, value in {
            "filter_bandwidth": args.filter_bandwidth,
            "forgetting": args.forgetting,
            "force_noise": args.force_noise,
            "measurement_sigma": args.measurement_sigma,
            "lag_s": args.lag,
        }.items()
        if value is not None
    }
    valid = {
        "paper": {"filter_bandwidth", "forgetting"},
        "kalman": {"force_noise", "measurement_sigma"},
        "fixed-lag": {"lag_s"},
    }[args.method]
    wrong = set(overrides) - valid
    if wrong:
        flag = {"lag_s": "lag"}.get(sorted(wrong)[0], sorted(wrong)[0])
        raise UsageError(f"--{flag.replace('_', '-')}", f"does not apply to --method {args.method}")
    if args.lag is not None and args.lag > 0.255:
        raise UsageError("--lag", f"must be at most 0.255 s (the DBC's Lag range), got {args.lag}")
    return make_bank(
        load_vehicle(args.vehicle),
        args.method,
        args.pressure_delay,
        args.wheel_radius,
        inertia_kgm2=args.inertia,
        mass_kg=args.mass,
        sample_s=sample_s,
        **overrides,
    )


def node_from_args(args: argparse.Namespace, sample_s: float) -> EstimatorNode:
    """The estimator node the flags describe (a ValueError naming the flag if one is bad);
    ``sample_s``: the axle speeds' period, the DBC's AxleSpeed cycle time."""
    return EstimatorNode(bank_from_args(args, sample_s), args.method)


def build_run_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="estimator-node",
        description="Online wheel-rail adhesion estimator (seed paper section 3), one instance "
        "per axle. Consumes AxleSpeed1..4, BrakeCylinderPressure1..4 and BrakeCommand; "
        "publishes AdhesionEstimate1..4 and EstimatorStatus. On a real bus give --interface "
        "and --channel (any python-can interface), or set python-can's own configuration "
        f"(CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE, or a [{DEFAULT_CONTEXT}] section of "
        "python-can's config file, e.g. ~/.canrc). Subcommands 'replay' and 'offline' run "
        "it on recorded data.",
    )
    add_interface_arguments(parser, DEFAULT_CONTEXT)
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    add_secoc_arguments(parser)
    add_estimator_arguments(parser, default_delay="auto")
    return parser


def run(argv: Sequence[str]) -> int:
    args = build_run_parser().parse_args(argv)
    single = single_interface(args, "vehicle")

    def make(catalogue: Catalogue):
        node = node_from_args(args, catalogue.period("AxleSpeed"))
        return NodeHost(node, catalogue, secoc_key=secoc_key_from_args(args)), ("vehicle",)

    return run_host_process(args, make, EstimatorNode.name, transport=single)


def build_replay_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="estimator-node replay",
        description="Run the estimator on a CAN log (candump .log, .asc, .blf, .csv, any "
        "format python-can reads) encoded with dbc/bench.dbc, on the frames' own time stamps, "
        "as fast as possible. Writes time, axle, mu_hat, F_hat, valid, refers_to, observable.",
    )
    parser.add_argument("log", help="the log file")
    parser.add_argument("--out", required=True, help="CSV of estimates to write")
    parser.add_argument("--channel", help="only frames of this log channel (e.g. vehicle)")
    parser.add_argument("--dbc", help="message catalogue (default dbc/bench.dbc)")
    add_estimator_arguments(parser, default_delay="auto")
    return parser


def replay(argv: Sequence[str]) -> int:
    args = build_replay_parser().parse_args(argv)
    catalogue = Catalogue.load(args.dbc)
    bank = bank_from_args(args, catalogue.period("AxleSpeed"))
    report = Report()
    rows, receiver = replay_log(args.log, catalogue, bank, args.channel, report)
    count = write_rows(args.out, rows)
    for warning in report.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(
        f"{count} estimates from {report.read} frames ({receiver.accepted} accepted, "
        f"{receiver.ignored} ignored, {report.describe(receiver)}) -> {args.out}; "
        f"pressure delay {bank.delay_s:.3f} s ({bank.alignment()}){_unpaired(bank)}"
    )
    return EXIT_OK


def _unpaired(bank: EstimatorBank) -> str:
    """The summary's note of speed samples no pressure could be paired with (held)."""
    unpaired = sum(bank.gave_up) + sum(bank.too_early)
    return f"; {unpaired} speed samples unpaired (held)" if unpaired else ""


def build_offline_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="estimator-node offline",
        description="Run the estimator on a plain CSV of measurements with the columns time "
        "(s), axle (1..n), omega (rad/s), pressure (kPa gauge), load (kg). Writes time, axle, "
        "mu_hat, F_hat, valid, refers_to, observable.",
    )
    parser.add_argument("--csv", required=True, help="measurement CSV")
    parser.add_argument("--out", required=True, help="CSV of estimates to write")
    parser.add_argument(
        "--dbc", help="message catalogue for the value ranges (default dbc/bench.dbc)"
    )
    add_estimator_arguments(parser, default_delay="0")
    return parser


def offline(argv: Sequence[str]) -> int:
    args = build_offline_parser().parse_args(argv)
    catalogue = Catalogue.load(args.dbc)
    bank = bank_from_args(args, catalogue.period("AxleSpeed"))
    report = Report()
    count = write_rows(args.out, offline_csv(args.csv, bank, catalogue, report))
    accepted = report.read - sum(report.rejected.values())
    print(
        f"{count} estimates from {report.read} rows ({accepted} accepted, "
        f"{report.describe()}) -> {args.out}; "
        f"pressure delay {bank.delay_s:.3f} s ({bank.alignment()}){_unpaired(bank)}"
    )
    return EXIT_OK


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "replay":
        return replay(argv[1:])
    if argv and argv[0] == "offline":
        return offline(argv[1:])
    if argv and argv[0] == "run":
        argv = argv[1:]
    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
