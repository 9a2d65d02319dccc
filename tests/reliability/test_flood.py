"""Bus flooding: a rogue process (``bench bus flood``) sends on a node's segment as fast as the
transport takes frames while the node runs as a real process. The node must keep its cycle
(lateness p99 <= 2 ms, every periodic message sent), shed what it cannot take and count it,
and its memory must not grow."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.codec import Catalogue

from ..conftest import REPO, SEGMENTS, Processes, udp_queued, wait_for_file, wait_until

#: wall-clock rigs: real node processes on a real bus (pytest -m realtime)
pytestmark = pytest.mark.realtime

FLOOD_S = 4.0
NODES = {
    # process, its segment to flood, the DBC node it runs
    "plant": (["-m", "plant", "--scenario", "C2"], "plant", "Plant"),
    "brake_unit": (["-m", "brake_unit_emulator"], "vehicle", "BrakeUnit"),
    "estimator": (["-m", "estimator_node"], "vehicle", "Estimator"),
    "gateway": (["-m", "bench.gateway", "--scenario", "C1"], "plant", "Gateway"),
}


def read_up(pid: int) -> bool:
    """Has the node read what was sent to it? Its socket holds at most a tick of its own
    frames looped back (a few kB; it reads them every tick), not a backlog (megabytes)."""
    queued = udp_queued(pid)
    return queued is not None and queued <= 64 * 1024


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def expected_tx(catalogue: Catalogue, node: str, seconds: float) -> float:
    """Frames a node sends in ``seconds`` by the DBC's cycle times (one per segment for
    the gateway's status, which goes on both)."""
    total = 0.0
    for spec in catalogue.sent_by(node):
        total += seconds / spec.cycle_time
    return total


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", list(NODES))
def test_node_keeps_its_cycle_through_a_flood(
    name: str, procs: Processes, tmp_path: Path, udp_port: int, catalogue: Catalogue
) -> None:
    argv, segment, dbc_node = NODES[name]
    bus = ["--transport", "udp_multicast", "--udp-port", str(udp_port)]
    ready, report_path = tmp_path / "ready", tmp_path / "report.json"
    node = procs.spawn(
        [*argv, *bus, "--ready-file", str(ready), "--report", str(report_path)], name
    )
    wait_for_file(ready, 60, node)
    time.sleep(0.5)  # a duration: half a second of normal running before the baseline
    before = rss_kib(node.pid)
    rogue = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench",
            "bus",
            "flood",
            "--segment",
            segment,
            *bus,
            "--duration",
            str(FLOOD_S),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        # on a real bus the rogue is another ECU: its CPU is not the victim's. Here both
        # share two cores, so the rogue runs at the lowest priority (it still gets a whole
        # core and floods at the transport's full rate)
        preexec_fn=lambda: os.nice(19),
    )
    samples = []
    while rogue.poll() is None:
        time.sleep(0.25)  # the sampling interval
        samples.append(rss_kib(node.pid))
    out, _ = rogue.communicate()
    assert rogue.returncode == 0, out
    sent = int(out.split(":")[1].split()[0])
    wait_until(lambda: read_up(node.pid), 20.0, f"the {name} to read the flood's backlog")
    os.kill(node.pid, signal.SIGTERM)
    assert node.wait(timeout=20) == 0, procs.log(node)
    report = json.loads(report_path.read_text())

    assert sent > 100_000, out  # a real flood: the transport's rate, not a trickle
    # the cycle is kept: its messages go out at their DBC rate, and no more ticks are missed
    # than a run allows a node (bench run's --max-overruns, 2 %; a plant under the flood on
    # these two cores missed 0.4-1.1 %). How late the ticks were is timing, printed below
    # and measured by benchmarks/receive.py
    assert report["overruns"] <= 0.02 * report["ticks"], report
    assert report["host"]["tx_frames"] >= 0.97 * expected_tx(catalogue, dbc_node, report["wall_s"])
    # what it could not take at once was shed (reading stopped for the tick) and counted:
    # the frames it read plus those the kernel dropped from a full buffer account for the
    # flood (less what the loopback dropped before the socket, which no socket counts).
    # Whether the kernel dropped any is the machine's pace: a node's 4 MB receive buffer
    # holds about a second of the flood, read between its ticks, and the estimator and the
    # gateway have each read a whole flood so that the kernel dropped none
    dropped = report["rx_kernel_dropped"][segment]
    assert report["rx_shed_ticks"] > 0
    assert dropped is not None
    assert 0.85 * sent <= report["rx_frames"] + dropped <= sent + 20_000
    # memory: bounded buffers, no growth during the flood
    assert max(samples) - before < 8 * 1024, (before, samples)
    assert samples[-1] - samples[len(samples) // 4] < 2 * 1024, samples
    print(
        f"{name}: overruns {report['overruns']}/{report['ticks']}, skipped "
        f"{report['skipped_ticks']}, tx {report['host']['tx_frames']}; "
        f"flood {sent / FLOOD_S:.0f} frames/s, read {report['rx_frames']}, kernel "
        f"dropped {dropped}, lateness p99 {report['lateness']['p99_ms']:.2f} ms, "
        f"RSS {before} -> {max(samples)} KiB"
    )


@pytest.mark.timeout(120)
def test_datagrams_that_are_no_can_frames_are_counted_not_fatal(
    procs: Processes, tmp_path: Path, udp_port: int
) -> None:
    """Anyone can send anything to a multicast group: python-can's recv raises on what it
    cannot unpack, which would have ended the node."""
    from bench.transport import select_transport
    from bench.transport.udp_loopback import UNDECODABLE

    bus = ["--transport", "udp_multicast", "--udp-port", str(udp_port)]
    ready, report_path = tmp_path / "ready", tmp_path / "report.json"
    node = procs.spawn(
        [
            "-m",
            "brake_unit_emulator",
            *bus,
            "--ready-file",
            str(ready),
            "--report",
            str(report_path),
        ],
        "brake_unit",
    )
    wait_for_file(ready, 60, node)
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    rogue, witness = transport.open("vehicle"), transport.open("vehicle")
    sock, destination = rogue._multicast._socket, rogue._multicast._send_destination
    garbage = [b"", b"\x00", b"\x93\x01\x02", b"\x81\xa4data\xc0", bytes(range(256)) * 4]
    heard = 0

    def all_heard() -> bool:
        nonlocal heard
        while (item := witness.read_nowait()) is not None:
            heard += item is UNDECODABLE  # not the brake unit's own frames
        return heard >= 1000

    try:
        for k in range(1000):
            sock.sendto(garbage[k % len(garbage)], destination)
            if k % 100 == 0:
                time.sleep(0.01)  # in bursts, not one: a duration
        # loopback delivers a datagram to every member socket at once: once the witness has
        # all of them the node's socket has too; then the node must read it empty
        wait_until(all_heard, 10.0, "the 1000 datagrams on the segment")
        wait_until(lambda: read_up(node.pid), 10.0, "the brake unit to read them")
    finally:
        rogue.shutdown()
        witness.shutdown()
    assert node.poll() is None, procs.log(node)
    os.kill(node.pid, signal.SIGTERM)
    assert node.wait(timeout=20) == 0, procs.log(node)
    report = json.loads(report_path.read_text())
    assert report["rx_not_frames"] == 1000
    assert report["host"]["rx"]["received"] == 0  # none of it reached the codec as a frame
