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
  the two that depend on time);
* no input timed out during the flood, and the node's heartbeat said RUNNING throughout;
* its outputs stayed valid (every frame accepted by a fresh receiver), its wake-ups on time
  (lateness p99) and its outputs on their DBC cycle (p99 of the gaps). The node and the
  sender run under SCHED_FIFO where allowed; if the machine still stalled the sender (the
  whole VM paused), the timing is not judged: the test is reported as xfail, saying so.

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
from dataclasses import dataclass, field

import can
import pytest

from bench.codec import Catalogue, Receiver
from bench.runtime.node import NodeState
from bench.transport import select_transport
from tests.conftest import Processes, wait_for_file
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

#: Listening before the flood (the node's first outputs) and after it (the node drains its
#: socket, the gateway releases what is in flight: 100 ms latency).
SETTLE_S = 0.3
TAIL_S = 0.4
#: Bounds, from measurements on a shared 2-CPU VM under SCHED_FIFO (some 15 runs of each
#: node): wake-up lateness p99 0.08-0.4 ms under the flood; output gaps p99 10.3-10.9 ms
#: for the 10 ms messages (12.2 once, the plant, with no stall of the sender to explain
#: it), 20.4-21.1 for 20 ms, 100.2-102 for the 100 ms heartbeats (second-largest gap).
#: 3 ms of slack keeps that outlier in and still fails a missed cycle (+10 ms), or the
#: estimator (5 ms tick) a tick late on more than 1 % of its frames.
LATENESS_P99_MS = 2.0
GAP_SLACK_S = 0.003
#: The node and the flood run under SCHED_FIFO where allowed (the runner's --rt-priority):
#: what is measured is then what the flood does to the node, not what other work on a
#: shared machine does to both. Without it the timing checks need a quiet machine.
#: A pause of the sender that may starve a 30 ms timeout (accepted frames of a message are
#: a few ms apart in the flood).
STALL_S = 0.015
RT_PRIORITY = int(os.environ.get("BENCH_TEST_RT_PRIORITY", "10")) or None


@dataclass(frozen=True)
class Case:
    node: str  # DBC node name
    segment: str  # where it is flooded and listened to
    args: tuple[str, ...]


CASES = {
    "plant": Case("Plant", "plant", ("-m", "plant", "--scenario", "C1")),
    "brake_unit": Case("BrakeUnit", "vehicle", ("-m", "brake_unit_emulator")),
    "estimator": Case("Estimator", "vehicle", ("-m", "estimator_node")),
    "gateway": Case(GATEWAY, "plant", ("-m", "bench.gateway", "--scenario", "C1")),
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


def _check_buckets(got: dict[str, int], want: dict[str, int]) -> None:
    """The node's receiver against a pure one fed the same frames on nominal time stamps.

    Exact for the stateless buckets (unknown identifier, DLC, ignored, CRC) and for
    ``out_of_range`` (those frames are in sequence, and after an outage the counter is not
    looked at: out of range either way). Counter repeats and jumps depend on time: after an
    outage (no accepted frame of that message for 3 cycle times) a receiver starts the
    sequence afresh and accepts the frame instead. The flood gives every subscribed message
    an accepted frame every few dozen frames (a few ms at 20 000 frames/s, far inside the
    30 ms timeout), so an outage needs the sender or the loopback to stall for more than
    ~20 ms; then a repeat or jump becomes an accepted frame, never anything else. Hence:
    repeats and jumps at most the nominal count and at least 99 % of it, and what they lack
    is exactly what ``accepted`` has in excess."""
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
        assert 0.99 * want[key] <= got[key] <= want[key], (key, got, want)
        missing += want[key] - got[key]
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
    bus = select_transport("udp_multicast", udp_port=udp_port).open(spec.segment)
    started = time.monotonic()
    try:
        outputs.listen(bus, time.monotonic() + SETTLE_S)
        flood_start = time.time()
        paced = send_paced(
            bus,
            flood.frames,
            RATE,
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
    summary = {
        "node": spec.node,
        "rt_priority": rt,
        "sent": paced.sent,
        "rate": round(paced.rate),
        "max_behind_ms": round(1e3 * paced.max_behind_s, 2),
        "sender_stalls": paced.stalls(STALL_S),
        "rx": host["unrouted"] if spec.node == GATEWAY else host["rx"],
        "lateness": lateness,
        "overruns": report["overruns"],
        "skipped_ticks": report["skipped_ticks"],
        "rx_shed_ticks": report["rx_shed_ticks"],
        "gap_p99_ms": {n: round(1e3 * outputs.gap_p99(n), 2) for n in sends},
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
        rx = host["rx"]
        assert rx["received"] == N_FRAMES, rx
        assert rx["accepted"] + rx["ignored"] + _rejected(rx) == rx["received"], rx
        _check_buckets(rx, expected_counts(catalogue, flood))
        assert host["tx_errors"] == 0, host["last_error"]
        # no input went missing during the flood: one timeout per message, when it ended (a
        # node that reads its socket more than 3 cycles late sees its inputs time out).
        # Unless the machine held the sender up for about a timeout (30 ms; every message
        # has an accepted frame every few ms): then the inputs were really missing.
        stalls = paced.stalls(STALL_S)
        assert (
            len(flood.subscribe) <= rx["rejected_timeout"] <= len(flood.subscribe) * (1 + stalls)
        ), summary
    # nothing lost in the socket (the runner counts the kernel's drops) or read and dropped
    assert set(report["rx_kernel_dropped"].values()) == {0}, summary
    assert report["rx_frames"] == N_FRAMES, summary

    # its outputs stayed valid (as this end heard them: all of them)
    assert listener_drops == 0, summary
    out = outputs.receiver.counts()
    assert out["received"] > 0 and out["accepted"] == out["received"], out
    for name in sends:
        assert outputs.arrivals[name], f"{spec.node} sent no {name} during the flood"

    # time: judged only if the machine let the flood run on time. A pause of the sender
    # (a FIFO process on its own CPU) is a pause of the whole VM, which the node had too.
    assert paced.rate >= 0.9 * RATE, summary
    if paced.stalls(STALL_S):
        longest = 1e3 * max(paced.batch_gaps)
        pytest.xfail(f"the machine stalled the sender ({longest:.0f} ms): timing not judged")
    # the node kept its time, its outputs their cycle ...
    assert lateness["p99_ms"] <= LATENESS_P99_MS, summary
    for name in sends:
        cycle = catalogue[name].cycle_time
        assert outputs.gap_p99(name) <= cycle + GAP_SLACK_S, (name, summary)
    # ... and the valid frames of the flood kept it running normally: its heartbeat says so
    # (after the flood its inputs time out, and a node may then say it is degraded)
    states = [s for t, s in outputs.states if flood_start + 0.1 <= t <= flood_end]
    assert len(states) >= 0.9 * paced.elapsed_s / 0.1 - 2, outputs.states
    assert set(states) == {NodeState.RUNNING.name}, states
