"""One non-blocking frame reader for any python-can bus: the receive loops' fast path.

A reader returns the next frame as ``(kernel time stamp, identifier, payload)``, None when
nothing is waiting, or :data:`UNDECODABLE` for anything that is not a classic data frame
(error and remote frames, a datagram the interface cannot unpack). Buses of ours with a
``read_nowait`` (udp_multicast) are read through it, a third of the cost of ``recv``; any
other python-can bus through ``recv(0)``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import can

from bench.transport.udp_loopback import UNDECODABLE

log = logging.getLogger(__name__)

Reader = Callable[[], "tuple[float, int, bytes] | object | None"]


def frame_reader(bus: can.BusABC) -> Reader:
    """The fastest non-blocking reader of ``bus`` (the first receive failure is logged)."""
    fast = getattr(bus, "read_nowait", None)
    if callable(fast):
        return fast
    warned = False

    def read() -> tuple[float, int, bytes] | object | None:
        nonlocal warned
        try:
            msg = bus.recv(0.0)
        except can.CanError as exc:
            if not warned:
                warned = True
                log.warning("receive failed: %s", exc)
            return UNDECODABLE
        if msg is None:
            return None
        if msg.is_error_frame or msg.is_remote_frame:
            return UNDECODABLE
        return msg.timestamp, msg.arbitration_id, bytes(msg.data)

    return read
