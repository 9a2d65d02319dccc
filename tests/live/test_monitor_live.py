"""``bench monitor`` on a real bus, without a browser: every frame sent is counted while a
page that never reads its stream hangs on, and a second page still gets its updates."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.request
from pathlib import Path

import can
import pytest

from bench.codec import Encoder

from ..conftest import Processes, open_test_bus, wait_until
from .conftest import free_port

FRAMES = 3000
RATE_HZ = 1000.0


class Page(threading.Thread):
    """A page that reads every update of /events: the latest snapshot and their count."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.latest, self.updates = url, None, 0

    def run(self) -> None:
        with urllib.request.urlopen(self.url + "events", timeout=30) as stream:
            for line in stream:
                if line.startswith(b"data: "):
                    self.latest = json.loads(line[6:])
                    self.updates += 1


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_every_frame_is_counted_whatever_the_pages_do(
    tmp_path: Path, udp_port: int, procs: Processes, catalogue
) -> None:
    bus_args = ["--transport", "udp_multicast", "--udp-port", str(udp_port)]
    port = free_port()
    report = tmp_path / "monitor.json"
    monitor = procs.spawn(
        ["-m", "bench", "monitor", *bus_args, "--port", str(port), "--rt-priority", "off",
         "--duration", "30", "--report", str(report)],
        "monitor",
    )  # fmt: skip
    wait_until(lambda: "monitor: http" in procs.log(monitor), 30, "the monitor to serve")
    url = f"http://127.0.0.1:{port}/"
    stuck = socket.create_connection(("127.0.0.1", port))  # asks for updates, never reads
    stuck.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    page = Page(url)
    page.start()
    bus = open_test_bus(bus_args, "plant")
    encoder = Encoder(catalogue)
    try:
        start = time.monotonic()
        for k in range(FRAMES):  # paced at RATE_HZ: a sensor's rate, not a flood
            fid, data = encoder.encode(
                "GroundTruthTrain", {"Speed": 10.0 + k * 1e-3, "Distance": k}
            )
            bus.send(can_message(fid, data))
            delay = start + (k + 1) / RATE_HZ - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        bus.shutdown()
    wait_until(
        lambda: page.latest is not None and page.latest["frames"]["plant"] == FRAMES,
        10,
        "every frame counted on the page",
    )
    assert page.latest["rejected"]["plant"] == 0
    assert page.latest["speed_kmh"] == pytest.approx(3.6 * (10.0 + (FRAMES - 1) * 1e-3), abs=0.01)
    assert page.updates > 1  # the other page kept getting updates (their rate: benchmark)
    stuck.close()


def can_message(fid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)
