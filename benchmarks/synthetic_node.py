"""A stand-in for any DBC node: sends all its messages at their DBC periods with mid-range
values and does a little work per tick. Used by the runtime benchmark to load the machine.

    python benchmarks/synthetic_node.py Plant --tick 0.001 [bus and runner options]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.codec import Catalogue
from bench.runtime import Health, Node
from bench.runtime.process import (
    add_bus_arguments,
    add_runner_arguments,
    run_node_process,
)


class SyntheticNode(Node):
    subscribe = ()

    def __init__(self, name: str, catalogue: Catalogue, tick: float, work: int) -> None:
        self.name = name
        self.tick_period = tick
        self.work = work
        self.outputs = {
            m.name: {s.name: 0.5 * (s.minimum + s.maximum) for s in m.signals}
            for m in catalogue.sent_by(name)
            if m.name != f"{name}Status"
        }

    def step(self, now, inputs):
        acc = 0.0
        for i in range(self.work):  # stands in for a physics step
            acc += math.sin(now + i)
        return self.outputs

    def health(self) -> Health:
        return Health()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("node")
    parser.add_argument("--tick", type=float, default=0.001)
    parser.add_argument("--work", type=int, default=50, help="sin() calls per tick")
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    args = parser.parse_args()
    node = SyntheticNode(args.node, Catalogue.load(args.dbc), args.tick, args.work)
    return run_node_process(args, node)


if __name__ == "__main__":
    sys.exit(main())
