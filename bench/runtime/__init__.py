"""Node runtime: the pure node contract, the host that gives it bus conventions, and the
real-time runner that drives a host in its own OS process."""

from bench.runtime.host import NodeHost, RawFrame
from bench.runtime.node import Health, Inputs, Node, NodeState, Outputs
from bench.runtime.realtime import StopFlag, run_realtime
from bench.runtime.schedule import TxSchedule

__all__ = [
    "Health",
    "Inputs",
    "Node",
    "NodeHost",
    "NodeState",
    "Outputs",
    "RawFrame",
    "StopFlag",
    "TxSchedule",
    "run_realtime",
]
