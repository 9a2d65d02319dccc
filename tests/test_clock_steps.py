"""Frames keep their place in time when the wall clock is stepped under a running node.

The kernel stamps frames with the wall clock; the runner turns the stamps into its
monotonic clock with an offset measured at start. A machine whose wall clock is stepped
mid-run (NTP, a virtual machine's time sync: +15.8 s was seen in a CI run, and every frame
then sat 15.8 s in the gateway's delay line) must not move the frames. The system clock of
this machine cannot be stepped by a test, so the step is made where the runner sees it: in
the offset it measured, which is what a step makes wrong."""

from __future__ import annotations

import time

import can
import pytest

from bench.runtime.realtime import MAX_RX_AGE_S, _BusIO, epoch_offset
from bench.transport import select_transport

from .conftest import SEGMENTS, wait_until

#: wall-clock rigs: real node processes on a real bus (pytest -m realtime)
pytestmark = pytest.mark.realtime


class Seen:
    tick_period = 0.001

    def __init__(self) -> None:
        self.stamps: list[tuple[float, float]] = []  # (node time, monotonic when handed over)

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        self.stamps.append((timestamp, time.monotonic()))


@pytest.mark.parametrize("step_s", [15.8, -15.8])
def test_a_wall_clock_step_does_not_move_the_frames(udp_port: int, step_s: float) -> None:
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    tx, rx = transport.open("plant"), transport.open("plant")
    host = Seen()
    # the offset as it was before the wall clock moved by step_s
    io = _BusIO(host.receive, {"plant": rx}, epoch_offset() - step_s, budget=64)
    try:
        for k in range(3):
            tx.send(can.Message(arbitration_id=0x100 + k, data=b"\x00", is_extended_id=False))
            wait_until(lambda n=k: (io.drain(), len(host.stamps) > n)[1], 5, "the frame")
    finally:
        tx.shutdown()
        rx.shutdown()
    for node_time, handed in host.stamps:
        assert handed - 0.5 < node_time <= handed + 0.005, (node_time, handed)
    assert io.clock_steps == 1  # measured again once, then right
    assert abs(step_s) > MAX_RX_AGE_S


def test_stamps_that_are_not_wall_clock_time_are_taken_as_received_now(udp_port: int) -> None:
    """An interface whose stamps count from its own start (not the wall clock): no clock
    step is counted, each frame is taken at the time it is read."""
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    tx, rx = transport.open("plant"), transport.open("plant")
    host = Seen()
    io = _BusIO(host.receive, {"plant": rx}, epoch_offset(), budget=64)
    io._readers = [("plant", lambda read=io._readers[0][1]: _device_time(read()))]
    try:
        tx.send(can.Message(arbitration_id=0x100, data=b"\x00", is_extended_id=False))
        wait_until(lambda: (io.drain(), host.stamps)[1], 5, "the frame")
    finally:
        tx.shutdown()
        rx.shutdown()
    ((node_time, handed),) = host.stamps
    assert handed - 0.05 < node_time <= handed and io.clock_steps == 0


def _device_time(item):
    """A frame as an interface with its own time base would give it: 12.5 s since power-up."""
    return item if item is None else (12.5, *item[1:])
