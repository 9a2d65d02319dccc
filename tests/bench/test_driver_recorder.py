"""The driver's command sequence and the recorder's logs."""

from __future__ import annotations

import os
import signal
import time

import can
import pytest

from bench.codec import Catalogue, Encoder
from bench.driver.node import DriverNode
from bench.scenario import BrakeStep, Scenario
from bench.transport import select_transport

from ..conftest import SEGMENTS, Processes, wait_for_file, wait_until


def test_driver_plays_lead_in_then_steps(catalogue: Catalogue) -> None:
    scenario = Scenario(
        name="t",
        lead_in_s=2.0,
        brake=(
            BrakeStep(0.0, "service", 50.0),
            BrakeStep(3.0, "emergency"),
            BrakeStep(6.0, "release"),
        ),
    )
    node = DriverNode(scenario, 64000.0)
    node.bind(catalogue)
    mode = catalogue.choices("BrakeCommand", "Mode")
    release, service, emergency = mode.RELEASE, mode.SERVICE, mode.EMERGENCY
    seen = []
    for k in range(0, 1000):
        t = 100.0 + 0.01 * k
        out = node.step(t, None)
        seen.append(
            (round(t - 100.0, 2), out["BrakeCommand"]["Mode"], out["BrakeCommand"]["Demand"])
        )
    assert seen[0] == (0.0, release, 0.0)  # lead-in: released
    assert (2.0, service, 50.0) in seen and (1.99, release, 0.0) in seen
    assert (5.0, emergency, 100.0) in seen and (8.0, release, 0.0) in seen
    assert node.health().flags == release
    assert all(out["BrakeCommand"]["CarMass"] == 64000.0 for out in [node.step(200.0, None)])


@pytest.mark.realtime
def test_recorder_log_is_readable_after_a_kill(
    procs: Processes, udp_port: int, tmp_path, catalogue
) -> None:
    ready = tmp_path / "ready"
    recorder = procs.spawn(
        [
            "-m",
            "bench.recorder",
            "--out",
            str(tmp_path),
            "--transport",
            "udp_multicast",
            "--udp-port",
            str(udp_port),
            "--ready-file",
            str(ready),
        ],
        "recorder",
    )
    wait_for_file(ready, 30, recorder)
    bus = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port).open("plant")
    encoder = Encoder(catalogue)
    try:
        for _ in range(300):
            ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")
            fid, data = encoder.encode("AxleSpeed1", {"Omega": 12.0, "SensorStatus": ok})
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            time.sleep(0.002)  # paced like a node's traffic, not one burst
    finally:
        bus.shutdown()
    # written and flushed without a clean stop: the last frames of a quiet segment too
    log = tmp_path / "plant.log"
    wait_until(
        lambda: log.exists() and len(log.read_bytes().splitlines()) >= 300,
        10.0,
        "the recorder to flush 300 frames to plant.log",
    )
    os.kill(recorder.pid, signal.SIGKILL)
    recorder.wait(timeout=10)
    frames = list(can.LogReader(str(tmp_path / "plant.log")))
    assert len(frames) == 300
    assert all(f.arbitration_id == 0x110 and f.channel == "plant" for f in frames)
    assert abs(frames[0].timestamp - time.time()) < 60  # wall-clock (epoch) time stamps
