"""The impairment gateway: the model against its configuration, and a real gateway process."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import statistics
import time
from dataclasses import replace

import can
import pytest

from bench.codec import Catalogue, Encoder, Receiver
from bench.config import ConfigError
from bench.gateway.host import READ_MARGIN_S, GatewayHost
from bench.gateway.impairment import ImpairmentModel
from bench.scenario import GatewaySetup, ImpairmentRule
from bench.transport import select_transport

from ..conftest import SEGMENTS, Processes, wait_for_file

QUIET = GatewaySetup(noise=())


def frames(catalogue: Catalogue, name: str, n: int, period: float = 0.01, **values):
    encoder = Encoder(catalogue)
    spec = catalogue[name]
    base = {s.name: values.get(s.name, 0.5 * (s.minimum + s.maximum)) for s in spec.signals}
    for k in range(n):
        yield k * period, *encoder.encode(name, base)


def run(model: ImpairmentModel, segment: str, stream):
    out = []
    for t, fid, data in stream:
        out.append((t, model.process(segment, fid, data, t)))
    return out


def test_latency_is_exact_and_order_kept(catalogue: Catalogue) -> None:
    model = ImpairmentModel(catalogue, replace(QUIET, latency_s=0.1))
    for t, copies in run(model, "plant", frames(catalogue, "AxleSpeed1", 50)):
        assert len(copies) == 1
        release, target, _, _ = copies[0]
        assert target == "vehicle" and release == pytest.approx(t + 0.1)


def test_only_what_the_dbc_routes_crosses(catalogue: Catalogue) -> None:
    model = ImpairmentModel(catalogue, QUIET)
    assert run(model, "plant", frames(catalogue, "GroundTruthTrain", 5)) == [
        (t, []) for t in (0.0, 0.01, 0.02, 0.03, 0.04)
    ]
    # a pressure frame seen on the plant side (already forwarded) does not go back
    assert all(
        not c for _, c in run(model, "plant", frames(catalogue, "BrakeCylinderPressure1", 5))
    )
    assert all(c for _, c in run(model, "vehicle", frames(catalogue, "BrakeCylinderPressure1", 5)))


def test_drop_rate_and_bursts(catalogue: Catalogue) -> None:
    n = 20000
    model = ImpairmentModel(catalogue, replace(QUIET, drop=0.1), seed=3)
    lost = sum(1 for _, c in run(model, "plant", frames(catalogue, "AxleSpeed1", n)) if not c)
    sigma = math.sqrt(n * 0.1 * 0.9)
    assert abs(lost - 0.1 * n) < 4 * sigma
    model = ImpairmentModel(
        catalogue, replace(QUIET, burst_probability=0.01, burst_length=10), seed=4
    )
    kept = [bool(c) for _, c in run(model, "plant", frames(catalogue, "AxleSpeed1", n))]
    runs, current = [], 0
    for ok in kept:
        if not ok:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    assert runs and all(r % 10 == 0 for r in runs)  # bursts of exactly 10 (or back to back)


def test_noise_sigma_and_valid_reencoding(catalogue: Catalogue) -> None:
    setup = replace(QUIET, noise=(("AxleSpeed.Omega", 0.5),))
    model = ImpairmentModel(catalogue, setup, seed=5)
    receiver = Receiver(catalogue)
    values, counters = [], []
    for _, copies in run(model, "plant", frames(catalogue, "AxleSpeed2", 4000, Omega=100.0)):
        ((_, _, fid, data),) = copies
        frame = receiver.decode(fid, data, 0.0)
        assert frame is not None  # CRC valid, counter in sequence
        values.append(frame.signals["Omega"])
        counters.append(frame.counter)
    assert statistics.pstdev(values) == pytest.approx(0.5, rel=0.05)
    assert statistics.fmean(values) == pytest.approx(100.0, abs=0.05)
    assert counters[:17] == [i % 16 for i in range(17)]  # the sender's counter kept


def test_noise_saturates_at_the_signal_range(catalogue: Catalogue) -> None:
    setup = replace(QUIET, noise=(("BrakeCylinderPressure.Pressure", 3.0),))
    model = ImpairmentModel(catalogue, setup, seed=6)
    receiver = Receiver(catalogue)
    fill = catalogue.code("BrakeCylinderPressure", "ValveState", "FILL")
    stream = frames(
        catalogue, "BrakeCylinderPressure3", 500, Pressure=0.0, ValveState=fill, WspActive=0
    )
    for _, copies in run(model, "vehicle", stream):
        frame = receiver.decode(copies[0][2], copies[0][3], 0.0)
        assert frame is not None and frame.signals["Pressure"] >= 0.0
    assert receiver.rejected_total == 0


def test_corruption_fails_the_crc_and_bad_frames_pass_untouched(catalogue: Catalogue) -> None:
    model = ImpairmentModel(catalogue, replace(QUIET, corrupt=1.0), seed=7)
    receiver = Receiver(catalogue)
    for _, copies in run(model, "plant", frames(catalogue, "AxleSpeed1", 200)):
        receiver.decode(copies[0][2], copies[0][3], 0.0)
    assert receiver.accepted == 0 and receiver.rejected_total == 200
    noisy = ImpairmentModel(catalogue, GatewaySetup(), seed=8)
    _, fid, data = next(frames(catalogue, "AxleSpeed1", 1))
    bad = bytes([data[0] ^ 1]) + data[1:]
    ((_, _, _, out),) = noisy.process("plant", fid, bad, 0.0)
    assert out == bad and noisy.stats()["AxleSpeed1"]["bad_crc_passed"] == 1


def test_duplicates_reorder_and_jitter(catalogue: Catalogue) -> None:
    model = ImpairmentModel(catalogue, replace(QUIET, duplicate=1.0), seed=9)
    copies = model.process("plant", *next(frames(catalogue, "AxleSpeed1", 1))[1:], 0.0)
    assert len(copies) == 2 and copies[1][0] > copies[0][0]
    model = ImpairmentModel(catalogue, replace(QUIET, reorder=0.2, latency_s=0.05), seed=10)
    releases = [c[0][0] for _, c in run(model, "plant", frames(catalogue, "AxleSpeed1", 2000))]
    overtaken = sum(1 for a, b in itertools.pairwise(releases) if b < a)
    assert 300 < overtaken < 500
    model = ImpairmentModel(catalogue, replace(QUIET, jitter_s=0.005, latency_s=0.1), seed=11)
    delays = [
        c[0][0] - t
        for t, c in run(model, "plant", frames(catalogue, "AxleSpeed1", 4000, period=0.05))
    ]
    assert statistics.pstdev(delays) == pytest.approx(0.005, rel=0.1)
    assert min(delays) >= 0.1 - 0.015 - 1e-9 and max(delays) <= 0.1 + 0.015 + 1e-9


def test_rules_per_direction_and_message(catalogue: Catalogue) -> None:
    setup = replace(
        QUIET,
        rules=(
            ImpairmentRule(direction="plant->vehicle", messages=("AxleSpeed",), latency_s=0.02),
            ImpairmentRule(
                direction="vehicle->plant", messages=("BrakeCylinderPressure4",), drop=1.0
            ),
        ),
    )
    model = ImpairmentModel(catalogue, setup)
    assert model.impairment("AxleSpeed3").latency_s == pytest.approx(0.02)
    assert model.impairment("BrakeCylinderPressure1").latency_s == pytest.approx(0.1)
    assert model.impairment("BrakeCylinderPressure4").drop == 1.0
    assert model.impairment("BrakeCylinderPressure3").drop == 0.0


def test_the_shortest_delay_bounds_how_long_the_gateway_leaves_its_buses_unread(
    catalogue: Catalogue,
) -> None:
    setup = replace(
        QUIET,
        jitter_s=0.005,
        rules=(
            ImpairmentRule(direction="plant->vehicle", messages=("AxleSpeed",), latency_s=0.03),
        ),
    )
    # the AxleSpeed frames' 30 ms less 3 sigma of jitter; the rest wait 100 ms less that
    assert ImpairmentModel(catalogue, setup).shortest_delay() == pytest.approx(0.015)
    assert (
        ImpairmentModel(catalogue, replace(QUIET, latency_s=0.002, jitter_s=0.01)).shortest_delay()
        == 0.0
    )
    host = GatewayHost(catalogue, setup)
    assert host.max_idle_s == pytest.approx(0.015 - READ_MARGIN_S)
    # a frame read that long after it arrived is still read before its release
    for arrived in (0.0, 0.0041, 0.0123):
        host.receive("plant", *next(frames(catalogue, "AxleSpeed1", 1))[1:], arrived)
        assert host.next_wakeup() > arrived + host.max_idle_s + READ_MARGIN_S - 1e-9
        host.step(host.next_wakeup())


def test_the_gateway_needs_a_step_only_for_a_release_or_its_status(catalogue: Catalogue) -> None:
    host = GatewayHost(catalogue, QUIET)
    status = catalogue["GatewayStatus"].frame_id
    assert host.needs_step(0.0)  # its first status
    assert {fid for _, fid, _ in host.step(0.0)} == {status}
    assert not host.needs_step(0.002) and host.step(0.002) == []
    fid, data = next(frames(catalogue, "AxleSpeed1", 1))[1:]
    host.receive("plant", fid, data, 0.02)
    assert not host.needs_step(0.0989)
    assert host.needs_step(0.099)  # its status, 100 ms on (within half a 2 ms tick)
    assert {fid for _, fid, _ in host.step(0.1)} == {status}
    assert not host.needs_step(0.1199)
    release = host.next_wakeup()  # the frame's, 100 ms after it came
    assert release == pytest.approx(0.12) and host.needs_step(release)
    assert not host.needs_tick(release)  # asked ahead: its release is a wake of its own
    assert host.step(release) == [("vehicle", fid, data)]
    assert not host.needs_step(0.13)


@pytest.mark.parametrize(
    ("noise", "message"),
    [
        ((("Nope.Omega", 1.0),), "no message 'Nope'"),
        ((("AxleSpeed.Speed", 1.0),), "has no signal 'Speed'"),
        ((("GroundTruthTrain.Speed", 1.0),), "does not cross the gateway"),
    ],
)
def test_bad_noise_rules_are_clear(catalogue: Catalogue, noise, message) -> None:
    with pytest.raises(ConfigError, match=message):
        ImpairmentModel(catalogue, replace(QUIET, noise=noise))


@pytest.mark.realtime
def test_gateway_process_latency_loss_and_noise(
    procs: Processes, udp_port: int, tmp_path, catalogue: Catalogue
) -> None:
    """A real gateway between two real segments: measured one-way latency (kernel receive
    stamp minus send time), loss rate and noise against what it was told."""
    ready, report = tmp_path / "ready", tmp_path / "gw.json"
    gateway = procs.spawn(
        [
            "-m",
            "bench.gateway",
            "--latency",
            "100ms",
            "--drop",
            "0.05",
            "--noise",
            "AxleSpeed.Omega=0.05",
            "--transport",
            "udp_multicast",
            "--udp-port",
            str(udp_port),
            "--ready-file",
            str(ready),
            "--report",
            str(report),
        ],
        "gateway",
    )
    wait_for_file(ready, 30, gateway)
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    plant, vehicle = transport.open("plant"), transport.open("vehicle")
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    sent: dict[tuple[int, int], float] = {}
    latencies, values = [], []
    names = [f"AxleSpeed{i}" for i in range(1, 5)]
    speed = {"Omega": 100.0, "SensorStatus": catalogue.code("AxleSpeed", "SensorStatus", "OK")}
    n_rounds = 700
    # the codec's kernels loaded before the clock starts (a first use can take this
    # process a few hundred ms), and rounds never closer than 10 ms: a late sender's burst
    # of rounds would alias in the counter, which runs mod 16, and be matched to the wrong one
    fid, data = Encoder(catalogue).encode(names[0], speed)  # (its own alive counters)
    Receiver(catalogue).decode(fid, data, 0.0)
    try:
        next_send = time.monotonic()
        rounds = 0
        end = None
        while end is None or time.monotonic() < end:
            now = time.monotonic()
            if rounds < n_rounds and now >= next_send:
                for name in names:
                    fid, data = encoder.encode(name, speed)
                    sent[(fid, rounds)] = time.time()
                    plant.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                rounds += 1
                next_send = max(next_send, now) + 0.010
                if rounds == n_rounds:
                    end = time.monotonic() + 0.5
            msg = vehicle.recv(0.001)
            if msg is None:
                continue
            frame = receiver.decode(msg.arbitration_id, bytes(msg.data), msg.timestamp)
            if frame is None or not frame.name.startswith("AxleSpeed"):
                continue
            # which round: the counter runs mod 16 and rounds are 10 ms apart
            candidates = [
                r
                for (fid, r) in sent
                if fid == msg.arbitration_id
                and r % 16 == frame.counter
                and 0.05 < msg.timestamp - sent[(fid, r)] < 0.15
            ]
            if candidates:
                latencies.append(msg.timestamp - sent[(msg.arbitration_id, candidates[-1])])
            values.append(frame.signals["Omega"])
    finally:
        plant.shutdown()
        vehicle.shutdown()
    os.kill(gateway.pid, signal.SIGTERM)
    assert gateway.wait(timeout=20) == 0, procs.log(gateway)
    total = n_rounds * len(names)
    received = len(values)
    sigma = math.sqrt(total * 0.05 * 0.95)
    assert abs((total - received) - 0.05 * total) < 4 * sigma  # binomial tolerance
    latencies.sort()
    median = latencies[len(latencies) // 2]
    p99 = latencies[int(0.99 * (len(latencies) - 1))]
    print(
        f"gateway one-way latency: min {latencies[0] * 1e3:.3f} ms, median "
        f"{median * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms"
    )
    # the latency it was told, never early; how late it is on a busy 2-core machine (the
    # median 100.56 ms in one CI run beside the other lanes' work; the tail typically
    # 100.6-100.7 ms, 103.1 ms in one CI run) is a figure for benchmarks/realtime.py, which
    # reports it against its target, not a function
    assert median == pytest.approx(0.100, abs=0.002)
    assert latencies[0] > 0.0995, latencies[:5]
    assert statistics.pstdev(values) == pytest.approx(0.05, rel=0.05)
    gateway_report = json.loads(report.read_text())
    stats = gateway_report["host"]["streams"]["AxleSpeed1"]
    assert stats["noised"] == stats["forwarded"] > 0
    # it woke for its releases and its status, and slept through the other 2 ms ticks (at
    # most 40 ms between wakes: every frame read well before its release)
    ticks_of_the_run = gateway_report["wall_s"] / 0.002
    print(f"gateway: woke at {gateway_report['ticks']} of {ticks_of_the_run:.0f} ticks")
    assert 0.02 * ticks_of_the_run < gateway_report["ticks"] < 0.1 * ticks_of_the_run
