"""``bench dbc``: the message catalogue with identifiers, periods and the bus load it causes."""

from __future__ import annotations

import argparse
import json

from bench.codec import Catalogue
from bench.codec.busload import DEFAULT_BITRATE, frame_bits_worst_case, segment_load


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "dbc",
        help="print the message catalogue and the computed bus load",
        description="List every message of the DBC (identifier, length, period, sender, "
        "segments) and the worst-case bus load of each segment.",
    )
    parser.add_argument("--dbc", help="DBC file (default dbc/bench.dbc)")
    parser.add_argument("--bitrate", type=int, default=DEFAULT_BITRATE, help="bit/s (500000)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    catalogue = Catalogue.load(args.dbc)
    loads = {s: segment_load(catalogue, s, args.bitrate) for s in catalogue.segments}
    if args.json:
        print(
            json.dumps(
                {
                    "messages": [
                        {
                            "name": m.name,
                            "id": m.frame_id,
                            "dlc": m.length,
                            "cycle_ms": m.cycle_time * 1e3,
                            "sender": m.sender,
                            "segments": list(m.segments),
                            "data_id": m.data_id,
                        }
                        for m in catalogue
                    ],
                    "load": {
                        s: {"frames_per_s": v.frames_per_second, "load": v.load}
                        for s, v in loads.items()
                    },
                },
                indent=2,
            )
        )
        return 0
    header = f"{'message':<24} {'id':>6} {'dlc':>3} {'ms':>5} {'sender':<10} {'segments':<15} bits"
    print(header)
    print("-" * len(header))
    for m in catalogue:
        print(
            f"{m.name:<24} 0x{m.frame_id:03X} {m.length:>4} {m.cycle_time * 1e3:>5.0f} "
            f"{m.sender:<10} {'+'.join(m.segments):<15} {frame_bits_worst_case(m.length)}"
        )
    print()
    for segment, load in loads.items():
        print(
            f"{segment:<8} {load.frames_per_second:7.0f} frames/s  "
            f"{load.bits_per_second / 1e3:7.1f} kbit/s  {100 * load.load:5.1f} % of "
            f"{load.bitrate // 1000} kbit/s (worst-case stuffing)"
        )
    return 0
