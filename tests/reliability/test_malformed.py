"""Malformed input, per node: 100 000 bad frames at a node running as a real process.

Each node is started as its own process on a udp_multicast bus, flooded on its segment by
:mod:`tests.support.flood` (unknown identifiers, wrong DLCs, known but unsubscribed
identifiers, bad CRCs, counter repeats and jumps, raw values beyond the DBC range, random
frames, and enough valid frames to keep it running normally) at 20 000 frames/s, while the
test keeps reading what the node sends on that segment. Then the node is stopped and its
report must account for every frame:

* no crash, exit code 0;
* ``received`` is exactly the number of frames sent (the node hears only the flood:
  udp_loopback drops its own frames) and every one is in exactly one bucket;
* the buckets are those of a pure receiver fed the same frames (see ``_check_buckets`` for
  the two that depend on the sender's pauses);
* every input timed out when the flood ended, and its heartbeat said RUNNING during
  the flood (DEGRADED only after an input timed out during it);
* its outputs stayed valid (every frame accepted by a fresh receiver).

These are counts: they hold on a slow machine. How the node kept time under the flood
(wake-up lateness, the gaps of its outputs, timeouts during the flood, the sender's
stalls) is printed, not judged: that is a benchmark's business (benchmarks/receive.py).
The node and the sender run under SCHED_FIFO where allowed.

The gateway consumes nothing: its forwarded streams (AxleSpeed on the plant segment) count
what they are given, its unrouted receiver the rest.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import time
from collections import Counter
from dataclasses import dataclass, field

import can
import pytest

from bench.codec import Catalogue, Receiver
from bench.runtime.node import NodeState
from bench.transport import select_transport
from tests.conftest import SEGMENTS, Processes, wait_for_file
from tests.support.flood import (
    BATCH,
    GATEWAY,
    N_FRAMES,
    RATE,
    expected_counts,
    fifo_allowed,
    make_flood,
    send_paced,
)

#: wall-clock rigs: real node processes on a real bus (pytest -m realtime)
pytestmark = pytest.mark.realtime

#: Listening before the flood (the node's first outputs) and after it (the node drains its
#: socket, the gateway releases what is in flight: 100 ms latency).
SETTLE_S = 0.3
TAIL_S = 0.4
#: A pause of the sender longer than this may starve a 30 ms timeout (accepted frames of a
#: message are a few ms apart in the flood): the node then really missed an input.
STALL_S = 0.015
RT_PRIORITY = int(os.environ.get("BENCH_TEST_RT_PRIORITY", "10")) or None


@dataclass(frozen=True)
class Case:
    node: str  # DBC node name
    segment: str  # where it is flooded and listened to
    args: tuple[str, ...]
    rate: float = RATE  # frames per second the flood is sent at


CASES = {
    # the plant steps its physics at 1 kHz besides: at 20 000 frames/s it spent its whole
    # receive budget (30 % of a tick) on 67 % of its ticks, and on a slower moment of these
    # two cores on 92 %, when its socket overflowed (3 % of the flood lost, so no bucket
    # could be counted). Half the rate leaves it the margin the other nodes have.
    "plant": Case("Plant", "plant", ("-m", "plant", "--scenario", "C1"), rate=RATE / 2),
    "brake_unit": Case("BrakeUnit", "vehicle", ("-m", "brake_unit_emulator")),
    "estimator": Case("Estimator", "vehicle", ("-m", "estimator_node")),
    # the gateway decodes, impairs, re-encodes and delays every frame it routes: at 20 000
    # frames/s it shed its receive budget on most ticks, and in a slow spell of these two
    # cores (hypervisor steal) its socket overflowed in three of four attempts over two CI
    # runs (1-15 % of the routed frames lost). Half the rate, as the plant.
    "gateway": Case(GATEWAY, "plant", ("-m", "bench.gateway", "--scenario", "C1"), rate=RATE / 2),
}


@dataclass
class Outputs:
    """What the node sends on the segment, through a fresh receiver, with arrival times."""

    catalogue: Catalogue
    names: list[str]
    receiver: Receiver = field(init=False)
    arrivals: dict[str, list[float]] = field(init=False)
    states: list[tuple[float, str]] = field(default_factory=list)  # (time, status State name)

    def __post_init__(self) -> None:
        self.receiver = Receiver(self.catalogue, self.names)
        self.arrivals = {name: [] for name in self.names}

    def on(self, msg: can.Message) -> None:
        frame = self.receiver.decode(msg.arbitration_id, bytes(msg.data), msg.timestamp)
        if frame is not None:
            self.arrivals[frame.name].append(msg.timestamp)
            if frame.name.endswith("Status"):
                state = self.catalogue.choices(frame.name, "State")(int(frame.signals["State"]))
                self.states.append((msg.timestamp, state.name))

    def listen(self, bus: can.BusABC, until: float) -> None:
        """Read the bus until ``until`` (monotonic); the flood's own frames are dropped by
        the bus (udp_loopback), so what comes back is the node's."""
        while (remaining := until - time.monotonic()) > 0:
            msg = bus.recv(remaining)
            if msg is None:
                return
            self.on(msg)

    def gap_p99(self, name: str) -> float:
        """The 99th percentile of ``name``'s inter-arrival gaps, and never the largest gap:
        a heartbeat has some 60 gaps in a run, whose p99 would be the maximum; one late
        frame in a run is allowed for every message (a 10 ms message: 1 %, some 5)."""
        times = self.arrivals[name]
        gaps = sorted(b - a for a, b in itertools.pairwise(times))
        if len(gaps) < 2:
            return math.inf
        return gaps[min(len(gaps) - 2, max(0, math.ceil(0.99 * len(gaps)) - 1))]


def _rejected(counts: dict[str, int]) -> int:
    return sum(
        n for k, n in counts.items() if k.startswith("rejected_") and k != "rejected_timeout"
    )


def _check_buckets(got: dict[str, int], want: dict[str, int], stalls: int, inputs: int) -> None:
    """The node's receiver against a pure one fed the same frames on nominal time stamps.

    Exact for the stateless buckets (unknown identifier, DLC, ignored, CRC) and for
    ``out_of_range`` (those frames are in sequence, and after an outage the counter is not
    looked at: out of range either way). Counter repeats and jumps depend on the sender's
    pauses: after an outage (no accepted frame of that message for 3 cycle times, in the
    kernel's stamps, which are the send times) a receiver starts the sequence afresh and
    accepts the frame instead. The flood gives every subscribed message an accepted frame
    every few ms, so an outage needs the sender to pause for more than ``STALL_S``, and each
    pause turns at most one repeat or jump of each of the ``inputs`` messages into an
    accepted frame. Hence: repeats and jumps at most the nominal counts, short of them by at
    most ``stalls x inputs``, and what they lack is exactly what ``accepted`` has in
    excess."""
    assert got["received"] == want["received"]
    for key in (
        "ignored",
        "rejected_unknown_id",
        "rejected_wrong_dlc",
        "rejected_crc_failure",
        "rejected_out_of_range",
        "rejected_non_finite",
        "rejected_auth_failure",
        "rejected_replay",
    ):
        assert got.get(key, 0) == want.get(key, 0), (key, got, want)
    missing = 0
    for key in ("rejected_counter_repeat", "rejected_counter_jump"):
        assert got[key] <= want[key], (key, got, want)
        missing += want[key] - got[key]
    assert missing <= stalls * inputs, (missing, stalls, got, want)
    assert got["accepted"] == want["accepted"] + missing, (got, want)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_node_survives_a_malformed_flood(
    case: str, procs: Processes, udp_port: int, tmp_path, catalogue: Catalogue
) -> None:
    spec = CASES[case]
    flood = make_flood(catalogue, spec.node, spec.segment, N_FRAMES)
    assert len(flood) == N_FRAMES
    ready, report_path = tmp_path / "ready", tmp_path / "report.json"
    rt = RT_PRIORITY if RT_PRIORITY and fifo_allowed() else None
    proc = procs.spawn(
        [
            *spec.args,
            "--transport",
            "udp_multicast",
            "--udp-port",
            str(udp_port),
            "--ready-file",
            str(ready),
            "--report",
            str(report_path),
            *(["--rt-priority", str(rt)] if rt else []),
        ],
        case,
    )
    wait_for_file(ready, 60, proc)
    sends = [m.name for m in catalogue.sent_by(spec.node) if spec.segment in m.segments]
    outputs = Outputs(catalogue, sends)
    bus = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port).open(spec.segment)
    started = time.monotonic()
    try:
        outputs.listen(bus, time.monotonic() + SETTLE_S)
        flood_start = time.time()
        paced = send_paced(
            bus,
            flood.frames,
            spec.rate,
            BATCH,
            idle=lambda until: outputs.listen(bus, until),
            rt_priority=rt,
        )
        flood_end = time.time()
        outputs.listen(bus, time.monotonic() + TAIL_S)
        listener_drops = bus.kernel_drops()
    finally:
        bus.shutdown()
    assert proc.poll() is None, procs.log(proc)  # no crash during the flood
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=20) == 0, procs.log(proc)
    wall = time.monotonic() - started
    report = json.loads(report_path.read_text())
    host = report["host"]

    lateness = report["lateness"]
    stalls = paced.stalls(STALL_S)
    rx = host["unrouted"] if spec.node == GATEWAY else host["rx"]
    # timing, for the record (a benchmark's business, not this test's)
    summary = {
        "node": spec.node,
        "rt_priority": rt,
        "sent": paced.sent,
        "rate": round(paced.rate),
        "max_behind_ms": round(1e3 * paced.max_behind_s, 2),
        "longest_sender_gap_ms": round(1e3 * max(paced.batch_gaps, default=0.0), 2),
        "sender_stalls": stalls,
        "rx": rx,
        "lateness": lateness,
        "overruns": report["overruns"],
        "skipped_ticks": report["skipped_ticks"],
        "rx_shed_ticks": report["rx_shed_ticks"],
        "gap_p99_ms": {n: round(1e3 * outputs.gap_p99(n), 2) for n in sends},
        "timeouts_during_flood": (
            None if spec.node == GATEWAY else rx["rejected_timeout"] - len(flood.subscribe)
        ),
        "heartbeats": dict(Counter(s for _, s in outputs.states)),
        "listener_kernel_drops": listener_drops,
        "wall_s": round(wall, 1),
    }
    print(json.dumps(summary))
    (tmp_path / "summary.json").write_text(json.dumps(summary, indent=2))

    # every frame sent reached the node and is accounted for
    assert paced.sent == N_FRAMES
    if spec.node == GATEWAY:
        unrouted = host["unrouted"]
        streams = {  # the streams out of the flooded segment (the others saw nothing)
            name: s
            for name, s in host["streams"].items()
            if s["direction"].startswith(spec.segment)
        }
        assert set(streams) == set(flood.subscribe)
        others = [s for name, s in host["streams"].items() if name not in streams]
        assert others and all(s["received"] == 0 for s in others)
        routed_ids = {catalogue[name].frame_id for name in streams}
        for name, stream in streams.items():
            frame_id = catalogue[name].frame_id
            assert stream["received"] == sum(1 for i, _ in flood.frames if i == frame_id)
            # C1: no loss, no duplication: every routed frame is forwarded, malformed or not
            assert stream["forwarded"] == stream["received"], (name, stream)
        routed = sum(s["received"] for s in streams.values())
        assert routed + unrouted["received"] == N_FRAMES, (streams, unrouted)
        assert host["released"] + host["in_flight"] == routed
        want = expected_counts(catalogue, flood, subscribe=[], frame_ids=flood.ids() - routed_ids)
        assert unrouted == {k: want.get(k, 0) for k in unrouted}, (unrouted, want)
    else:
        assert rx["received"] == N_FRAMES, rx
        assert rx["accepted"] + rx["ignored"] + _rejected(rx) == rx["received"], rx
        _check_buckets(rx, expected_counts(catalogue, flood), stalls, len(flood.subscribe))
        assert host["tx_errors"] == 0, host["last_error"]
        # every input timed out when the flood ended, once
        assert rx["rejected_timeout"] >= len(flood.subscribe), summary
    # nothing lost in the socket (the runner counts the kernel's drops) or read and dropped
    assert set(report["rx_kernel_dropped"].values()) == {0}, summary
    assert report["rx_frames"] == N_FRAMES, summary

    # its outputs stayed valid, as this end heard them: a frame this end's socket lost
    # (its kernel drops) makes at most one counter jump of the next one, nothing else
    out = outputs.receiver.counts()
    assert out["received"] > 0, out
    assert out["accepted"] + out.get("rejected_counter_jump", 0) == out["received"], out
    assert out.get("rejected_counter_jump", 0) <= listener_drops, (out, listener_drops)
    for name in sends:
        assert outputs.arrivals[name], f"{spec.node} sent no {name} during the flood"

    # the valid frames of the flood kept it running: its heartbeat says RUNNING, and
    # DEGRADED only if an input timed out during the flood (then the input really was
    # missing: after the flood every input times out, and a node may say so)
    states = [s for t, s in outputs.states if flood_start + 0.1 <= t <= flood_end]
    assert NodeState.RUNNING.name in states, outputs.states
    if spec.node == GATEWAY or summary["timeouts_during_flood"] == 0:
        assert set(states) == {NodeState.RUNNING.name}, (states, summary)
    else:
        allowed = {NodeState.RUNNING.name, NodeState.DEGRADED.name}
        assert set(states) <= allowed, (states, summary)
