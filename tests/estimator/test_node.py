"""The estimator node: held and flagged on stale inputs, on a real bus, real interfaces."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from bench.closedloop.frames import vehicle_frames
from bench.closedloop.rig import ClosedLoop
from bench.codec import Catalogue, Receiver
from bench.runtime import NodeState
from bench.runtime.host import NodeHost
from bench.vehicle import load_vehicle
from estimator_node.bank import EstimatorBank
from estimator_node.node import EstimatorNode, assumptions_from_vehicle, make_estimator_factory

from ..conftest import REPO, Processes, open_test_bus, time_scale_for, wait_for_file
from ..support.cli import estimator_cli as _cli


@pytest.fixture(scope="module")
def c2():
    loop = ClosedLoop("C2", latency=0.1, speed_noise=0.05, pressure_noise=3.0)
    return loop, loop.run(limit=8.0)


def make_host(catalogue: Catalogue, method: str = "paper") -> tuple[EstimatorNode, NodeHost]:
    assumptions = assumptions_from_vehicle(load_vehicle(), sample_s=catalogue.period("AxleSpeed"))
    bank = EstimatorBank(make_estimator_factory(method, assumptions), assumptions, 0.21)
    node = EstimatorNode(bank, method)
    return node, NodeHost(node, catalogue)


def drive(host: NodeHost, frames, until: float | None = None, drop=lambda fid: False):
    """Feed frames and step the host at its ticks; return decoded estimates by time."""
    reader = Receiver(host.catalogue)
    out = []
    frames = list(frames)
    i = k = 0
    t = 0.0
    end = until if until is not None else frames[-1][0]
    while t <= end + 1e-9:
        while i < len(frames) and frames[i][0] <= t + 1e-9:
            ft, fid, data = frames[i]
            if not drop(fid):
                host.receive("vehicle", fid, data, ft)
            i += 1
        for _, fid, data in host.step(t):
            frame = reader.decode(fid, data, t)
            if frame is not None and frame.name.startswith("AdhesionEstimate"):
                out.append((t, frame))
        k += 1
        t = k * host.tick_period
    return out


def test_estimates_published_and_valid_after_settling(catalogue, c2) -> None:
    loop, trace = c2
    _node, host = make_host(catalogue)
    out = drive(host, vehicle_frames(catalogue, loop, trace))
    axle1 = [(t, f.signals) for t, f in out if f.name == "AdhesionEstimate1"]
    times = [t for t, _ in axle1]
    assert all(abs((b - a) - 0.010) < 1e-6 for a, b in itertools.pairwise(times))
    late = [s for t, s in axle1 if t > 5.0]
    paper = catalogue.code("AdhesionEstimate", "Method", "PAPER")
    assert all(s["Valid"] == 1 and s["InputStale"] == 0 and s["Method"] == paper for s in late)
    true_mu = [m[0] for t, m in zip(trace.t, trace.mu, strict=True) if t > 5.0]
    mean_est = sum(s["Mu"] for s in late) / len(late)
    assert mean_est == pytest.approx(sum(true_mu) / len(true_mu), rel=0.03)
    early = axle1[0][1]
    assert early["Valid"] == 0  # nothing made up before the inputs are there


def test_lost_speed_holds_the_estimate_and_flags_it(catalogue, c2) -> None:
    loop, trace = c2
    node, host = make_host(catalogue)
    frames = list(vehicle_frames(catalogue, loop, trace))
    speed2 = catalogue["AxleSpeed2"].frame_id
    # axle 2's speed stops after 5 s
    cut = [(t, fid, d) for t, fid, d in frames if not (fid == speed2 and t > 5.0)]

    out = drive(host, cut)
    axle2 = [(t, f.signals) for t, f in out if f.name == "AdhesionEstimate2"]
    after = [s for t, s in axle2 if t > 5.2]
    assert after and all(s["InputStale"] == 1 and s["Valid"] == 0 for s in after)
    held = {round(s["Mu"], 4) for s in after}
    assert len(held) == 1  # held, not drifting
    assert node.health().state == NodeState.DEGRADED
    assert node.health().flags & 0b0010
    others = [s for t, f in out if f.name == "AdhesionEstimate1" and t > 5.2 for s in [f.signals]]
    assert all(s["Valid"] == 1 for s in others)


def test_lost_pressure_also_holds(catalogue, c2) -> None:
    loop, trace = c2
    _node, host = make_host(catalogue, "kalman")
    frames = list(vehicle_frames(catalogue, loop, trace))
    p3 = catalogue["BrakeCylinderPressure3"].frame_id
    out = drive(host, [(t, f, d) for t, f, d in frames if not (f == p3 and t > 5.0)])
    axle3 = [f.signals for t, f in out if f.name == "AdhesionEstimate3" and t > 5.3]
    kalman = catalogue.code("AdhesionEstimate", "Method", "KALMAN")
    assert axle3 and all(s["InputStale"] == 1 and s["Method"] == kalman for s in axle3)


@pytest.mark.realtime
def test_estimator_process_on_a_real_bus(
    procs: Processes, bus_args, tmp_path, catalogue, c2
) -> None:
    loop, trace = c2
    # on SocketCAN slower than real time, this sender too (:func:`time_scale_for`): on the
    # vcan lane's emulated CPU a sender at full speed falls behind the trace and its
    # bursts reach the node with their time stamps bunched, which no estimator can undo
    scale = time_scale_for(bus_args)
    ready, report = tmp_path / "ready", tmp_path / "est.json"
    proc = procs.spawn(
        [
            "-m",
            "estimator_node",
            *bus_args,
            "--pressure-delay",
            "0.21",
            "--ready-file",
            str(ready),
            "--report",
            str(report),
            "--time-scale",
            f"{scale:g}",
        ],
        "estimator",
    )
    wait_for_file(ready, 60, proc)
    bus = open_test_bus(bus_args, "vehicle")
    # the messages are built before and the node's frames decoded after the sending loop,
    # so that the sender keeps to the trace's times on a slow CPU too (the vcan lane's
    # emulated one, where a late sender's frames reach the node stale)
    frames = [
        (t, can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        for t, fid, data in vehicle_frames(catalogue, loop, trace)
    ]
    heard = []
    sent = []  # (when the send returned, frame id): about when the node's kernel stamped it
    try:
        start = time.monotonic()
        i = 0
        # ``now``: the trace's time (the node's clock runs at ``scale`` too)
        while (now := (time.monotonic() - start) * scale) < trace.t[-1] + 0.3:
            while i < len(frames) and frames[i][0] <= now:
                bus.send(frames[i][1])
                sent.append(((time.monotonic() - start) * scale, frames[i][1].arbitration_id))
                i += 1
            msg = bus.recv(0.001)
            if msg is not None:
                heard.append((now, msg.arbitration_id, bytes(msg.data)))
    finally:
        bus.shutdown()
    reader = Receiver(catalogue)
    estimates = []
    for now, fid, data in heard:
        frame = reader.decode(fid, data, now)
        if frame is not None and frame.name == "AdhesionEstimate1":
            estimates.append((now, frame.signals))
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=20) == 0, procs.log(proc)
    # converged estimates: Valid also needs fresh inputs, which a sender stalled beyond 3
    # cycles (the vcan lane's emulated VM) cannot promise; a held estimate is still the
    # node's own, and must be right
    late = [s["Mu"] for t, s in estimates if t > 5.0 and s["Converged"]]
    true_mu = [m[0] for t, m in zip(trace.t, trace.mu, strict=True) if t > 5.0]
    assert late and sum(late) / len(late) == pytest.approx(sum(true_mu) / len(true_mu), rel=0.05)
    written = json.loads(report.read_text())
    stats = written["host"]["node_stats"]
    # how many of the 800 speed frames per axle reach the node depends on the CPU (on the vcan
    # lane's emulated VM under load, 172 did on an axle); what the node does with those it
    # gets does not: each is paired with the pressure 0.21 s before it, none waits for one
    # in vain, and none is counted twice; but those with no pressure that old yet. Which
    # those can be is the sender's log's to say: sent before the axle's first pressure plus
    # the delay (a sender stalled at the start sends a burst, all of it too early: 152 of 710
    # seen on the emulated VM), give or take 20 ms between the log and the node's kernel
    # stamps, and a frame more for each one the node did not get (a first pressure lost makes
    # the next one the first: the emulated VM's node, too slow for the traffic, got 3706 of
    # 6400, and 35 speeds were too early where the log says 23; here none is lost)
    lost = max(0, len(sent) - written["rx_frames"])
    for axle, (speeds, paired, unpaired, early, gave_up) in enumerate(zip(
        stats["speeds"], stats["paired"], stats["unpaired"], stats["too_early"],
        stats["gave_up"], strict=True,
    )):  # fmt: skip
        pressure_id = catalogue[f"BrakeCylinderPressure{axle + 1}"].frame_id
        first_pressure = min(t for t, fid in sent if fid == pressure_id)
        speed_id = catalogue[f"AxleSpeed{axle + 1}"].frame_id
        could_be_early = sum(
            1 for t, fid in sent if fid == speed_id and t - 0.21 < first_pressure + 0.02
        )
        assert speeds > 0
        assert paired + unpaired <= speeds
        assert gave_up == 0 and unpaired == early
        assert early <= could_be_early + lost, (axle, early, could_be_early, lost)


@pytest.mark.parametrize(
    "args",
    [
        ["--interface", "socketcan", "--channel", "nosuchcan9"],
        ["--interface", "pcan", "--channel", "PCAN_USBBUS1"],
        ["--interface", "kvaser", "--channel", "0"],
        ["--interface", "nonsense", "--channel", "0"],
    ],
)
def test_missing_interface_is_one_clear_line(args) -> None:
    result = _cli(*args, "--duration", "0.5")
    assert result.returncode == 2
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.stderr


def test_python_can_configuration_is_honoured(tmp_path) -> None:
    report = tmp_path / "report.json"
    result = _cli(
        "--duration",
        "0.3",
        "--report",
        str(report),
        env={"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "estimator-test", "BENCH_TRANSPORT": ""},
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(report.read_text())["transport"] == "config"
    assert "python-can config [estimator]" in result.stderr


def test_python_can_config_file_context(tmp_path) -> None:
    """python-can's own config file (~/.canrc on Linux), section [estimator]."""
    (tmp_path / ".canrc").write_text("[estimator]\ninterface = virtual\nchannel = from-file\n")
    report = tmp_path / "report.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    result = subprocess.run(
        [sys.executable, "-m", "estimator_node", "--duration", "0.3", "--report", str(report)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env=env | {"HOME": str(tmp_path), "BENCH_TRANSPORT": ""},
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(report.read_text())["transport"] == "config"
    assert "python-can config [estimator]" in result.stderr
