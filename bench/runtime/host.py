"""The node host: a pure node plus the bench's bus conventions, still pure.

It owns what every node needs and none should write again: supervised decoding of what the
node subscribes to, E2E encoding of what it sends, transmission at each message's DBC cycle
time, and the ``<Node>Status`` heartbeat. Frames go in and come out as plain
``(segment, frame_id, payload)`` tuples, so a real-time runner or a lock-step simulator can
drive it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from bench.codec import Catalogue, Encoder, Frame, Receiver
from bench.codec.secoc import Signer, Verifier
from bench.runtime.node import Inputs, Node, NodeState
from bench.runtime.schedule import CheckGrid
from bench.runtime.transmit import Transmitter

#: ``(segment, frame_id, payload)``: what hosts exchange with runners.
RawFrame = tuple[str, int, bytes]

_U16 = 0xFFFF
TIMEOUT_CHECK_S = 0.005
#: Freshness values skipped on resume beyond the frames the gap could have held.
FV_MARGIN = 16


class NodeHost:
    """Drives one :class:`~bench.runtime.node.Node` on the bus conventions of the DBC."""

    def __init__(
        self,
        node: Node,
        catalogue: Catalogue,
        *,
        timeout_cycles: float = 3.0,
        period_overrides: Mapping[str, float] | None = None,
        secoc_key: bytes | None = None,
    ) -> None:
        """``secoc_key``: sign the secured messages the node sends and verify those it
        receives (bench.codec.secoc)."""
        self.node = node
        self.catalogue = catalogue
        self.tick_period = node.tick_period
        self.receiver = Receiver(
            catalogue,
            node.subscribe,
            timeout_cycles=timeout_cycles,
            verifier=Verifier(secoc_key) if secoc_key else None,
        )
        self.encoder = Encoder(catalogue, Signer(secoc_key) if secoc_key else None)
        # the node must be in the catalogue before its codes are looked up there
        self.segments: tuple[str, ...] = catalogue.segments_of(node.name)
        self.status_name = getattr(catalogue.status_message(node.name), "name", None)
        self._state_code = (
            catalogue.encode_map(self.status_name, "State", NodeState) if self.status_name else {}
        )
        overrides = dict(period_overrides or {})
        tx = catalogue.sent_by(node.name)
        self.transmitter = Transmitter(
            catalogue,
            {m.name: overrides.pop(m.name, m.cycle_time) for m in tx},
            self.encoder,
            tolerance=0.5 * node.tick_period,
        )
        if overrides:
            raise ValueError(f"{node.name} does not send {sorted(overrides)}")
        node.bind(catalogue)
        self._bind_rows()
        next(iter(catalogue)).codec.warm()  # every message's codec runs the same kernels
        self.transmitter.warm()
        self._pending: list[Frame] = []
        #: timeouts are 3 cycles (30 ms+): counted every 5 ms (or as often as the node
        #: says, ``timeout_check_s``), rounded up to the node's ticks
        check = getattr(node, "timeout_check_s", TIMEOUT_CHECK_S)
        self._timeout_checks = CheckGrid(
            math.ceil(check / self.tick_period - 1e-6) * self.tick_period
        )
        #: it takes frames, whose timeouts are checked (a node that takes none never is)
        self._watches = len(self.receiver.ignored_ids) < len(catalogue.by_id)
        self._resume_from: float | None = None
        self.overruns = 0  # kept up to date by the runner
        self.tx_frames = 0
        self.tx_errors = 0
        self.last_error = ""

    def _bind_rows(self) -> None:
        """A node that writes its messages' rows in place (an optional ``use_rows``) gets
        them from the transmitter."""
        use_rows = getattr(self.node, "use_rows", None)
        if callable(use_rows):
            use_rows(self.transmitter)

    @property
    def finished(self) -> bool:
        """The node says its job is done (a scenario played to its end, a test source)."""
        return bool(getattr(self.node, "finished", False))

    @property
    def integrates(self) -> bool:
        """The node advances over however much time passed since its last step (the plant's
        physics; the driver, whose commands depend on the time alone), so a simulator need
        step it only when a frame reaches it or when :meth:`needs_step` says so, with the
        same result as stepping it every tick."""
        return bool(getattr(self.node, "integrates", False))

    def needs_step(self, now: float) -> bool:
        """Would a step at ``now`` do more than integrate: frames to hand over, a
        transmission due, the timeout check, or the node's own next check
        (``Node.next_check``)?"""
        return (
            bool(self._pending)
            or (now >= self._timeout_checks.next and self._watches)
            or self.transmitter.any_due(now)
            or now >= getattr(self.node, "next_check", math.inf)
            or self._resume_from is not None
        )

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        """Hand over one received frame (any frame: the receiver supervises it)."""
        frame = self.receiver.decode(frame_id, data, timestamp)
        if frame is not None:
            self._pending.append(frame)

    @property
    def ignored_ids(self) -> frozenset[int]:
        """Frames of the catalogue the node does not take: a runner may count them with
        :meth:`ignore` instead of handing them over (the result is the same)."""
        return self.receiver.ignored_ids

    def ignore(self, frame_id: int, count: int = 1) -> None:
        self.receiver.ignore(count)

    # -- checkpoints (bench.runtime.checkpoint) ----------------------------------------------

    def checkpoint(self, now: float) -> dict[str, object]:
        """What a restarted process needs to carry on: the node, and SecOC freshness."""
        signer, verifier = self.encoder.signer, self.receiver.verifier
        return {
            "node": self.node,
            "time": now,
            "fv": dict(signer.fv) if signer else {},
            "last_fv": dict(verifier.last_fv) if verifier else {},
        }

    def resume(self, state: dict[str, object]) -> None:
        """Carry on from a checkpoint at the next step. Received frames and alive counters
        start afresh (as after a reboot: receivers resynchronise after a timeout); a
        signer's freshness values move on past any it may have sent since the checkpoint."""
        if type(state.get("node")) is not type(self.node):
            raise ValueError(f"the checkpoint is not of a {type(self.node).__name__}")
        self.node = state["node"]
        self.node.bind(self.catalogue)
        self._bind_rows()
        self._resume_from = float(state["time"])
        if self.encoder.signer is not None:
            self.encoder.signer.fv.update(state.get("fv") or {})
        if self.receiver.verifier is not None:
            self.receiver.verifier.last_fv.update(state.get("last_fv") or {})

    def _apply_resume(self, now: float) -> None:
        gap = max(0.0, now - self._resume_from)
        self._resume_from = None
        signer = self.encoder.signer
        if signer is not None:
            cycles = [self.catalogue[name].cycle_time for name in signer.fv]
            if cycles:
                signer.skip(math.ceil(gap / min(cycles)) + FV_MARGIN)

    def step(self, now: float) -> list[RawFrame]:
        """Run the node once at ``now``; return the frames due for transmission."""
        if self._resume_from is not None:
            self._apply_resume(now)
        receiver = self.receiver
        if self._timeout_checks.due(now):
            receiver.check_timeouts(now)
        pending, self._pending = self._pending, []
        outputs = self.node.step(now, Inputs(pending, receiver, now))
        transmitter = self.transmitter
        if not outputs.keys() <= transmitter.index.keys():
            unknown = sorted(set(outputs) - set(transmitter.index))
            raise ValueError(f"node {self.node.name} does not send {unknown[0]!r} (see the DBC)")
        for name, values in outputs.items():
            transmitter.offer(name, values)
        if not transmitter.any_due(now):
            return []
        status = self.status_name
        if status is not None and transmitter.due_at(status, now):
            transmitter.offer(status, self._status_values())
        sent, errors = transmitter.transmit(now)
        for error in errors:
            self.tx_errors += 1
            self.last_error = str(error)
        frames: list[RawFrame] = []
        for frame_id, payload in sent:
            for segment in self.segments:
                frames.append((segment, frame_id, payload))
        self.tx_frames += len(sent)
        return frames

    def _status_values(self) -> dict[str, float]:
        health = self.node.health()
        rejected = self.receiver.rejected_total + self.receiver.rejected_timeout_count()
        return {
            "State": self._state_code[health.state],
            "RxRejected": min(rejected, _U16),
            "Overruns": min(self.overruns, _U16),
            "Flags": health.flags & _U16,
        }

    def stats(self) -> dict[str, object]:
        """Counters for reports (JSON-ready), with the node's own if it keeps any."""
        node_stats = getattr(self.node, "stats", None)
        return {
            "node": self.node.name,
            "node_stats": node_stats() if callable(node_stats) else {},
            "rx": self.receiver.counts(),
            "tx_frames": self.tx_frames,
            "tx_errors": self.tx_errors,
            "tx_saturated": dict(self.encoder.saturated),
            "last_error": self.last_error,
            "overruns": self.overruns,
        }
