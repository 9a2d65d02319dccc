"""Node runtime: the pure node contract (this package), the host that gives a node the bus
conventions (``bench.runtime.host``), and the real-time runner around a host in its own OS
process (``bench.runtime.realtime``, ``bench.runtime.process``).

Importing the contract loads neither a bus library nor the message catalogue: a node's core
and its adapter can be imported, tested and pickled without python-can.
"""

from bench.runtime.node import Health, Inputs, Node, NodeState, Outputs

__all__ = ["Health", "Inputs", "Node", "NodeState", "Outputs"]
