"""Node runtime: the pure node contract and the host that gives it bus conventions.

Importing this package loads no bus library: ``bench.runtime.realtime`` (the real-time
runner) and ``bench.runtime.process`` (a node's process) are imported where they run.
"""

from bench.runtime.host import NodeHost, RawFrame
from bench.runtime.node import Health, Inputs, Node, NodeState, Outputs
from bench.runtime.schedule import TxSchedule

__all__ = [
    "Health",
    "Inputs",
    "Node",
    "NodeHost",
    "NodeState",
    "Outputs",
    "RawFrame",
    "TxSchedule",
]
