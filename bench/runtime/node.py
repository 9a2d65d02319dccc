"""What a node is: a pure, clock-driven object.

Given the current time and the frames that arrived, a node returns the signal values it
wants on the bus. It opens no socket, reads no clock and never sleeps, so the real-time
runner and the lock-step simulator drive the very same object.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # the contract loads no catalogue (and so no cantools, no python-can)
    import numpy as np

    from bench.codec import Catalogue, Frame, Receiver

#: Signal values per message name, e.g. ``{"GroundTruthTrain": {"Speed": 30.5, "Distance": 12.0}}``,
#: or a message's row: a float64 array of its application signals in the catalogue's order
#: (``catalogue[name].codec.signal_names``), packed as it is (what a compiled node writes).
Outputs = Mapping[str, "Mapping[str, float] | np.ndarray"]


class NodeState(enum.Enum):
    """A node's state, published as the ``State`` of its ``<Node>Status`` heartbeat (the
    host takes the code from the VAL_ table, by name)."""

    INIT = enum.auto()
    RUNNING = enum.auto()
    DEGRADED = enum.auto()
    FAULT = enum.auto()
    STOPPING = enum.auto()


@dataclass(frozen=True, slots=True)
class Health:
    """A node's own view of itself, published in its heartbeat."""

    state: NodeState = NodeState.RUNNING
    flags: int = 0  # node-specific bits, documented by each node


class Inputs:
    """What a node sees at one step: new frames, and validity of everything it consumes."""

    __slots__ = ("frames", "now", "receiver")

    def __init__(self, frames: Sequence[Frame], receiver: Receiver, now: float) -> None:
        self.frames = frames
        self.receiver = receiver
        self.now = now

    def valid(self, name: str) -> bool:
        return self.receiver.valid(name, self.now)

    def value(self, name: str, signal: str) -> float | None:
        return self.receiver.value(name, signal)

    def latest(self, name: str) -> Frame | None:
        return self.receiver.latest(name)


class Node(Protocol):
    """The contract every bench node implements."""

    #: DBC node name (BU_): decides which messages the node sends.
    name: str
    #: Internal step, seconds (1 ms for the plant).
    tick_period: float
    #: Messages the node consumes; everything else on its segment is ignored.
    subscribe: Sequence[str]

    def step(self, now: float, inputs: Inputs) -> Outputs:
        """Advance to ``now`` and return the latest values of the messages it sends."""
        ...

    def health(self) -> Health:
        """State and flags for the heartbeat."""
        ...

    def bind(self, catalogue: Catalogue) -> None:
        """Look up the bus codes of the enumerated signals the node reads or writes; the
        host calls it before the first step, so a code the DBC lacks fails at start-up.
        A node of no enumerated signal keeps this default (nodes subclass Node for it)."""


# Optional members a node may have: ``finished`` (bool: the runner stops after this step) and
# ``stats()`` (a JSON-ready dict merged into the runner's report).
