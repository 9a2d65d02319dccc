"""A node's messages on their cycle times, packed in one compiled call per step.

The host's :class:`Transmitter` keeps every message the node sends as a row of its signals
in one buffer, with its period, next deadline and alive counter. At each step one kernel
finds the messages due (each on absolute deadlines from the first step, so no drift; a
message that missed several periods sent once, not in a burst) and packs them with their
counter and CRC; Python only turns the packed bytes into frames. A node that writes its
rows in place (``rows``, :meth:`Transmitter.block`) costs nothing per message between its
step and the bus.

Secured messages (SecOC) are packed by the host's :class:`~bench.codec.Encoder`: their MAC
is computed in Python, with the freshness value it keeps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from bench.codec import Catalogue, EncodeError, Encoder
from bench.codec.catalogue import family_of
from bench.codec.e2e import COUNTER_MODULO
from bench.codec.encoder import Values, as_row, check_packed, filled_row
from bench.codec.kernels import (
    SPAN_DATA_ID,
    SPAN_FIELDS_FROM,
    SPAN_FIELDS_TO,
    SPAN_SIGNALS_FROM,
    SPAN_SIGNALS_TO,
    joined_tables,
    pack_payload,
)
from bench.jit import COMPILED, kernel

# a message's integer columns: where its row is in the values, where its payload goes in
# the packed bytes, its last alive counter, what it holds (TX_*), whether it is secured
TX_ROW, TX_ROW_END, TX_OUT, TX_OUT_END, TX_COUNTER, TX_HOLDS, TX_SECURED = range(7)
# what a message holds: nothing computed yet (never sent with made-up values), values, or
# values it cannot be sent with (an EncodeError each time it is due)
HOLDS_NOTHING, HOLDS_VALUES, HOLDS_REFUSED = range(3)
# a due message's report besides pack_payload's status: not sent, or for the encoder
UNSENT, SECURED = -1, -2


@kernel
def transmit(
    fields_i, fields_f, signals, spans, tx, deadlines, periods, values, horizon, out, report
):
    """The messages due by ``horizon``, each moved on to its next deadline (one period on,
    or past every one it missed), and packed into ``out``: ``report[k]`` is the ``k``-th
    due message, its status (pack_payload's, UNSENT or SECURED), and pack_payload's
    ``where`` and saturated mask. Returns (how many were due, the earliest deadline)."""
    n = 0
    earliest = math.inf
    for m in range(len(deadlines)):
        deadline = deadlines[m]
        if deadline <= horizon:
            period = periods[m]
            missed = math.floor((horizon - deadline) / period)
            deadline = deadlines[m] = deadline + (missed + 1) * period
            report[n][0] = m
            report[n][2] = 0
            report[n][3] = 0
            holds = tx[m][TX_HOLDS]
            if holds == HOLDS_NOTHING:
                report[n][1] = UNSENT
            elif tx[m][TX_SECURED]:
                report[n][1] = SECURED
            else:
                counter = (tx[m][TX_COUNTER] + 1) % COUNTER_MODULO
                tx[m][TX_COUNTER] = counter
                if holds == HOLDS_REFUSED:
                    report[n][1] = UNSENT
                else:
                    span = spans[m]
                    f0, f1 = span[SPAN_FIELDS_FROM], span[SPAN_FIELDS_TO]
                    s0, s1 = span[SPAN_SIGNALS_FROM], span[SPAN_SIGNALS_TO]
                    status, where, mask = pack_payload(
                        fields_i[f0:f1], fields_f[f0:f1], signals[s0:s1], span[SPAN_DATA_ID],
                        values[tx[m][TX_ROW] : tx[m][TX_ROW_END]], counter, 0, True,
                        out[tx[m][TX_OUT] : tx[m][TX_OUT_END]],
                    )  # fmt: skip
                    report[n][1] = status
                    report[n][2] = where
                    report[n][3] = mask
            n += 1
        if deadline < earliest:
            earliest = deadline
    return n, earliest


class Transmitter:
    """The messages ``periods`` names (in that order: the order they go out in a step),
    each on its own grid from the first step. ``tolerance``: a deadline up to this far
    ahead counts as due (half a tick: a message goes out on the tick nearest its deadline)."""

    def __init__(
        self,
        catalogue: Catalogue,
        periods: Mapping[str, float],
        encoder: Encoder,
        tolerance: float = 1e-9,
    ) -> None:
        for name, period in periods.items():
            if not period > 0:
                raise ValueError(f"{name}: period must be positive, got {period}")
        self.names = tuple(periods)
        self.specs = [catalogue[name] for name in self.names]
        self.encoder = encoder
        self.tolerance = tolerance
        self.index = {name: m for m, name in enumerate(self.names)}
        n = len(self.names)
        # the rows of a family (AxleSpeed1..4) one after the other, for a node's 2-D block
        families = list(dict.fromkeys(family_of(name) for name in self.names))
        layout = sorted(range(n), key=lambda m: families.index(family_of(self.names[m])))
        tx = np.zeros((n, 7), np.int64)
        row = out = 0
        for m in layout:
            width = len(self.specs[m].codec.signal_names)
            tx[m, [TX_ROW, TX_ROW_END]] = (row, row + width)
            row += width
        for m, spec in enumerate(self.specs):
            tx[m, [TX_OUT, TX_OUT_END]] = (out, out + spec.length)
            tx[m, TX_COUNTER] = -1
            tx[m, TX_SECURED] = spec.auth_byte is not None
            out += spec.length
        #: each message's row (start, end) in the values, and its payload's in the bytes
        self._slices = [(int(a), int(b)) for a, b in tx[:, [TX_ROW, TX_ROW_END]]]
        self._payloads = [(int(a), int(b)) for a, b in tx[:, [TX_OUT, TX_OUT_END]]]
        self._secured_ids = {m for m, spec in enumerate(self.specs) if spec.auth_byte is not None}
        self._values = np.zeros(max(row, 1))
        self._tables = joined_tables([spec.codec for spec in self.specs])
        # arrays for the compiled kernel; plain Python objects for it run as Python
        # (BENCH_JIT=off), where numpy scalars would make each step slow
        deadlines = [-math.inf] * n
        periods_ = [float(periods[name]) for name in self.names]
        report = [[0, 0, 0, 0] for _ in range(max(n, 1))]
        if COMPILED:
            self._tx = tx
            self._deadlines = np.array(deadlines, np.float64)
            self._periods = np.array(periods_, np.float64)
            self._report = np.array(report, np.int64)
            self._out = np.zeros(max(out, 1), np.uint8)
        else:
            self._tx = tx.tolist()
            self._deadlines, self._periods, self._report = deadlines, periods_, report
            self._out = memoryview(bytearray(max(out, 1)))
        self._started = False
        self._earliest = -math.inf
        #: each message's row of signals (in the catalogue's order), where its values are
        self.rows = {
            name: self._values[slice(*self._slices[m])] for m, name in enumerate(self.names)
        }
        #: each message's row by its index, and what it holds (the kernel's TX_HOLDS)
        self._own = [self.rows[name] for name in self.names]
        self._holds = [HOLDS_NOTHING] * n
        self._refusals: dict[int, EncodeError] = {}
        self._secured: dict[int, Values] = {}

    def warm(self) -> None:
        """Load the kernel now, not at the first step (a node process would miss deadlines
        there): called on copies of its state, with nothing due."""
        fields_i, fields_f, signals, spans = self._tables
        if COMPILED:
            transmit(
                fields_i, fields_f, signals, spans, self._tx.copy(), self._deadlines.copy(),
                self._periods, self._values.copy(), -math.inf, self._out.copy(),
                self._report.copy(),
            )  # fmt: skip

    # -- what the node computed ---------------------------------------------------------------

    def block(self, names: Sequence[str]) -> np.ndarray:
        """The rows of ``names`` (alike messages of one family) as one 2-D array, written
        in place by a node that fills them with a kernel."""
        width = len(self.rows[names[0]])
        start = self._slices[self.index[names[0]]][0]
        block = self._values[start : start + width * len(names)].reshape(len(names), width)
        for i, name in enumerate(names):
            if self._slices[self.index[name]] != (start + i * width, start + (i + 1) * width):
                raise ValueError(f"{', '.join(names)}: not one family's rows, in order")
        return block

    def offer(self, name: str, values: Values) -> None:
        """The node's latest values of ``name``: its own row (written in place), another
        row, or a mapping of signal names; sent at its next deadline as they are then."""
        m = self.index[name]
        if values is self._own[m]:  # its row, written in place: nothing to copy
            if self._holds[m] != HOLDS_VALUES:
                self._hold(m, HOLDS_VALUES)
            return
        if m in self._secured_ids:
            self._secured[m] = values
            self._hold(m, HOLDS_VALUES)
            return
        row = self._own[m]
        try:
            if type(values) is np.ndarray:
                row[:] = as_row(self.specs[m], values)
            else:
                filled_row(self.specs[m], values, row)
        except EncodeError as exc:
            self._refusals[m] = exc
            self._hold(m, HOLDS_REFUSED)
            return
        if self._holds[m] != HOLDS_VALUES:
            self._hold(m, HOLDS_VALUES)

    def _hold(self, m: int, holds: int) -> None:
        self._holds[m] = holds
        self._tx[m][TX_HOLDS] = holds
        if holds == HOLDS_VALUES:
            self._refusals.pop(m, None)

    # -- the schedule -------------------------------------------------------------------------

    def any_due(self, now: float) -> bool:
        """Would :meth:`transmit` at ``now`` find a message due?"""
        return not self._started or now + self.tolerance >= self._earliest

    def due_at(self, name: str, now: float) -> bool:
        """Is ``name`` due at ``now`` (for a message whose values are made only then)?"""
        if not self._started:
            return True
        return now + self.tolerance >= self._deadlines[self.index[name]]

    def transmit(self, now: float) -> tuple[list[tuple[int, bytes]], list[EncodeError]]:
        """The frames due at ``now``, in order, ``(frame_id, payload)``, and the errors of
        those that could not be packed (counted by the caller; the others go out)."""
        if not self._started:
            self._deadlines[:] = [now] * len(self.names)
            self._started = True
        horizon = now + self.tolerance
        if horizon < self._earliest:
            return [], []
        fields_i, fields_f, signals, spans = self._tables
        values = self._values if COMPILED else self._values.tolist()
        n, self._earliest = transmit(
            fields_i, fields_f, signals, spans, self._tx, self._deadlines, self._periods,
            values, horizon, self._out, self._report,
        )  # fmt: skip
        if not n:
            return [], []
        frames: list[tuple[int, bytes]] = []
        errors: list[EncodeError] = []
        blob = bytes(self._out)
        payloads = self._payloads
        report = self._report[:n]
        for m, status, where, mask in report.tolist() if COMPILED else report:
            spec = self.specs[m]
            if status == UNSENT:
                refusal = self._refusals.get(m)
                if refusal is not None:
                    errors.append(refusal)
                continue
            if status == SECURED:
                try:
                    frames.append(self.encoder.encode(spec.name, self._secured[m]))
                except EncodeError as exc:
                    errors.append(exc)
                continue
            if status or mask:
                try:
                    check_packed(spec, status, where, mask, self.rows[spec.name].tolist(),
                                 self.encoder.saturated)  # fmt: skip
                except EncodeError as exc:
                    errors.append(exc)
                    continue
            start, end = payloads[m]
            frames.append((spec.frame_id, blob[start:end]))
        return frames, errors
