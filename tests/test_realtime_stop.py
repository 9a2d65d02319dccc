"""What a node's runner does with the frames that reached it when it is told to stop, and
how long it may read in a tick when time is scaled: real buses, the runner's own code."""

from __future__ import annotations

import can
import pytest

from bench.runtime.clock import DeadlineClock
from bench.runtime.realtime import StopFlag, _WallClock, run_realtime
from bench.runtime.scheduler import Slot
from bench.transport import select_transport

from .conftest import SEGMENTS, wait_until

#: wall-clock rigs: real buses between real sockets (pytest -m realtime)
pytestmark = pytest.mark.realtime

FRAMES = 100


class Counting:
    """A host that keeps what it is handed and counts its steps."""

    tick_period = 0.001
    overruns = 0
    finished = False

    def __init__(self) -> None:
        self.received: list[int] = []
        self.steps = 0

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        self.received.append(frame_id)

    def step(self, now: float) -> list:
        self.steps += 1
        return [("plant", 0x7FF, b"\x00")]  # what it would send, if it were stepped

    def stats(self) -> dict[str, object]:
        return {}


def test_frames_waiting_at_the_stop_are_read_and_nothing_is_stepped(udp_port: int) -> None:
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    tx, rx, witness = (transport.open("plant") for _ in range(3))
    heard: list[can.Message] = []
    try:
        for k in range(FRAMES):
            tx.send(can.Message(arbitration_id=0x100 + k, data=bytes([k]), is_extended_id=False))
        # every frame reached the witness, so the node's socket holds them too
        wait_until(
            lambda: (
                (heard.append(m) if (m := witness.recv(0.01)) else None, len(heard))[1] >= FRAMES
            ),
            10,
            "the frames at a second socket",
        )
        stop = StopFlag()
        stop.set("test")  # told to stop before its first tick
        host = Counting()
        report = run_realtime(host, {"plant": rx}, stop=stop)
        sent_after = tx.recv(0.2)  # anything the node sent on its way out
    finally:
        tx.shutdown()
        witness.shutdown()
    assert host.received == [0x100 + k for k in range(FRAMES)]
    assert report.rx_frames == FRAMES and report.buses_closed
    assert host.steps == 0 and sent_after is None


@pytest.mark.parametrize("scale", [1.0, 0.25])
def test_a_ticks_reading_budget_is_a_share_of_the_tick_on_the_wall_clock(
    udp_port: int, scale: float
) -> None:
    """At a quarter of real time a 1 ms tick lasts 4 ms: its 30 % for reading is 1.2 ms."""
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    bus = transport.open("plant")
    try:
        host = Counting()
        slot = Slot("counting", host, ("plant",))
        clock = DeadlineClock(scale=scale)
        wall = _WallClock(slot, {"plant": bus}, clock, StopFlag(), 0.0, None, 64, 0.3)
        assert wall.io.time_budget == pytest.approx(0.3 * 0.001 / scale)
    finally:
        bus.shutdown()
