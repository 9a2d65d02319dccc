"""The real-time runner between real OS processes on real buses."""

from __future__ import annotations

import json
import os
import signal

import pytest

from .conftest import Processes, group_alive, wait_for_file

#: wall-clock rigs: real node processes on a real bus (pytest -m realtime)
pytestmark = pytest.mark.realtime

RAMP = "tests/support/ramp_nodes.py"


def test_1000_frames_between_two_processes(procs: Processes, bus_args, tmp_path) -> None:
    sink = procs.spawn(
        [
            RAMP,
            "sink",
            *bus_args,
            "--report",
            str(tmp_path / "sink.json"),
            "--ready-file",
            str(tmp_path / "sink.ready"),
        ],
        "sink",
    )
    wait_for_file(tmp_path / "sink.ready", 30, sink)
    sender = procs.spawn(
        [
            RAMP,
            "sender",
            "--frames",
            "1000",
            "--period",
            "0.002",
            *bus_args,
            "--report",
            str(tmp_path / "sender.json"),
        ],
        "sender",
    )
    assert sender.wait(timeout=120) == 0, procs.log(sender)
    os.kill(sink.pid, signal.SIGTERM)
    assert sink.wait(timeout=30) == 0, procs.log(sink)

    sent = json.loads((tmp_path / "sender.json").read_text())
    got = json.loads((tmp_path / "sink.json").read_text())
    values = got["host"]["node_stats"]["values"]
    counters = got["host"]["node_stats"]["counters"]
    rx = got["host"]["rx"]
    assert sent["host"]["node_stats"]["sent"] == 1000
    assert len(values) == 1000  # none lost
    assert values == pytest.approx([0.1 * i for i in range(1, 1001)], abs=1e-6)  # order kept
    assert counters == [i % 16 for i in range(1000)]
    rejected = {
        k: v for k, v in rx.items() if k.startswith("rejected_") and k != "rejected_timeout"
    }
    assert sum(rejected.values()) == 0, rejected  # every E2E check passed


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_shutdown_leaves_no_process_and_closes_buses(procs, bus_args, tmp_path, sig) -> None:
    report = tmp_path / "report.json"
    ready = tmp_path / "ready"
    node = procs.spawn(
        [RAMP, "sink", *bus_args, "--report", str(report), "--ready-file", str(ready)], "sink"
    )
    wait_for_file(ready, 30, node)
    os.kill(node.pid, sig)
    assert node.wait(timeout=10) == 0, procs.log(node)
    assert group_alive(node.pid) == []
    data = json.loads(report.read_text())
    assert data["buses_closed"] is True
    assert data["stopped_by"] == sig.name
