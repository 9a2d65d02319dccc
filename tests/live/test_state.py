"""The live page's data from real DBC frames (our encoder, the receiver the nodes use):
every frame counted, heartbeats to node health, counters to the gateway's latency."""

from __future__ import annotations

import math

import pytest

from bench.codec import Catalogue, Encoder
from bench.codec.busload import frame_bits_worst_case
from bench.live.source import EventsFile
from bench.live.state import FAULT_HOLD_S, HEARTBEAT_TIMEOUT_S, HISTORY_S, SAMPLE_S, LiveState

R = 0.42


@pytest.fixture
def rig(catalogue: Catalogue):
    return LiveState(catalogue, R, axles=4), Encoder(catalogue)


def _status(encoder: Encoder, name: str, state: str = "RUNNING", rejected: int = 0) -> tuple:
    code = encoder.catalogue.code(name, "State", state)
    values = {"State": code, "RxRejected": rejected, "Overruns": 0, "Flags": 0}
    return encoder.encode(name, values)


def test_speeds_and_pressures_are_sampled_from_the_latest_frames(rig, catalogue) -> None:
    state, enc = rig
    ok = catalogue.code("AxleSpeed1", "SensorStatus", "OK")
    vent = catalogue.code("BrakeCylinderPressure1", "ValveState", "VENT")
    for k in range(50):  # 0.5 s at 10 ms
        t = 100.0 + 0.01 * k
        state.receive("plant", *enc.encode("GroundTruthTrain", {"Speed": 20.0, "Distance": 0}), t)
        sensor = {"SensorStatus": ok, "Omega": 40.0}
        state.receive("vehicle", *enc.encode("AxleSpeed1", sensor), t)
        frame = {"ValveState": vent, "WspActive": 1, "Pressure": 250.0}
        state.receive("plant", *enc.encode("BrakeCylinderPressure1", frame), t)
    snap = state.snapshot(100.5)
    assert snap["frames"] == {"plant": 100, "vehicle": 50}
    assert snap["speed_kmh"] == pytest.approx(72.0, abs=0.01)
    assert snap["axles"][0]["valve"] == "Vent" and snap["axles"][0]["wsp"] is True
    train = snap["series"]["train_kmh"]
    # one point per SAMPLE_S of bus time, starting at the first frame
    assert len(train["t"]) == pytest.approx(0.5 / SAMPLE_S, abs=1)
    assert train["v"][-1] == pytest.approx(72.0, abs=0.01)
    axle = snap["series"]["axle1_kmh"]["v"][-1]
    assert axle == pytest.approx(3.6 * 40.0 * R, abs=0.01)
    # a page that has everything gets nothing twice
    again = state.snapshot(100.5, snap["cursor"])
    assert again["series"] == {}


def test_a_node_is_fault_once_its_heartbeat_stops_and_degraded_when_it_says_so(rig) -> None:
    state, enc = rig
    state.receive("plant", *_status(enc, "PlantStatus"), 10.0)
    state.receive("vehicle", *_status(enc, "EstimatorStatus", state="DEGRADED", rejected=7), 10.0)
    nodes = state.snapshot(10.2)["nodes"]
    assert nodes["plant"]["status"] == "OK"
    assert nodes["estimator"]["status"] == "DEGRADED" and nodes["estimator"]["rejected"] == 7
    assert nodes["driver"]["status"] == "NOT SEEN"
    for k in range(1, 4):  # the estimator beats on; the plant has gone quiet
        state.receive("vehicle", *_status(enc, "EstimatorStatus"), 10.0 + 0.1 * k)
    assert state.snapshot(10.0 + HEARTBEAT_TIMEOUT_S - 0.01)["nodes"]["plant"]["status"] == "OK"
    nodes = state.snapshot(10.0 + HEARTBEAT_TIMEOUT_S + 0.01)["nodes"]
    assert nodes["plant"]["status"] == "FAULT" and nodes["estimator"]["status"] == "OK"
    # back after 0.5 s (a restart): FAULT held for FAULT_HOLD_S, the outage counted
    state.receive("plant", *_status(enc, "PlantStatus"), 10.5)
    assert state.snapshot(10.5)["nodes"]["plant"] == {
        "status": "FAULT", "age_s": 0.0, "rejected": 0, "overruns": 0, "outages": 1,
    }  # fmt: skip
    beats = round(FAULT_HOLD_S / 0.1)
    for k in range(1, beats + 1):
        state.receive("plant", *_status(enc, "PlantStatus"), 10.5 + 0.1 * k)
    end = 10.5 + 0.1 * beats
    assert state.snapshot(end)["nodes"]["plant"]["status"] == "OK"
    state.receive("plant", *_status(enc, "PlantStatus", state="FAULT"), end + 0.1)
    assert state.snapshot(end + 0.1)["nodes"]["plant"]["status"] == "FAULT"


def test_a_restart_the_supervisor_saw_is_fault_though_no_heartbeat_was_missed(rig) -> None:
    """A warm spare is back within three heartbeat cycles: the bus shows no gap, and the
    supervisor's event alone marks the outage; when there was a gap too, it is one outage."""
    state, enc = rig
    for k in range(5):
        state.receive("plant", *_status(enc, "PlantStatus"), 10.0 + 0.1 * k)
    state.node_failed("plant", 10.45)  # killed after its beat at 10.4, back for 10.6
    state.node_failed("recorder", 10.45)  # no heartbeat, no health: nothing to mark
    state.node_failed("driver", 10.45)  # not seen yet: nothing either
    state.receive("plant", *_status(enc, "PlantStatus"), 10.6)
    nodes = state.snapshot(10.6)["nodes"]
    assert nodes["plant"]["status"] == "FAULT" and nodes["plant"]["outages"] == 1
    assert nodes["driver"]["status"] == "NOT SEEN" and "recorder" not in nodes
    assert state.snapshot(10.45 + FAULT_HOLD_S - 0.01)["nodes"]["plant"]["status"] == "FAULT"
    beats = [10.6 + 0.1 * k for k in range(1, round(FAULT_HOLD_S / 0.1) + 1)]
    for t in beats:
        state.receive("plant", *_status(enc, "PlantStatus"), t)
    assert state.snapshot(beats[-1])["nodes"]["plant"]["status"] == "OK"
    # a slower restart: the event during the gap and the gap itself are one outage
    start = beats[-1]
    state.node_failed("plant", start + 0.05)
    state.receive("plant", *_status(enc, "PlantStatus"), start + 1.0)
    assert state.snapshot(start + 1.0)["nodes"]["plant"]["outages"] == 2
    # and the other way round: a gap counted first, its event read afterwards
    state.receive("plant", *_status(enc, "PlantStatus"), start + 2.0)
    state.node_failed("plant", start + 1.5)
    assert state.snapshot(start + 2.0)["nodes"]["plant"]["outages"] == 3


def test_the_events_file_is_read_line_by_line_as_it_grows(tmp_path) -> None:
    events = EventsFile(tmp_path / "events.jsonl")
    assert events.new() == []  # no file yet: no event
    path = events.path
    path.write_text('{"node": "plant", "detected_epoch": 12.5, "action": "restart"}\n')
    assert events.new() == [{"node": "plant", "detected_epoch": 12.5}]
    assert events.new() == []
    with open(path, "a") as out:
        out.write('not json\n[1]\n{"node": "gateway"}\n{"node": "estimator", "detec')
    assert events.new() == [] and events.skipped == 3
    with open(path, "a") as out:  # the line being written, finished
        out.write('ted_epoch": 13.0}\n')
    assert events.new() == [{"node": "estimator", "detected_epoch": 13.0}]


def test_gateway_latency_from_the_counters_of_forwarded_frames(rig, catalogue) -> None:
    state, _ = rig
    ok = catalogue.code("AxleSpeed2", "SensorStatus", "OK")
    sent = Encoder(catalogue)  # the plant's frames, then the same bytes 100 ms later
    frames = []
    for k in range(40):
        t = 0.01 * k
        fid, data = sent.encode("AxleSpeed2", {"SensorStatus": ok, "Omega": 30.0})
        frames.append(("plant", fid, data, t))
        frames.append(("vehicle", fid, data, t + 0.1))
    for segment, fid, data, t in sorted(frames, key=lambda f: f[3]):
        state.receive(segment, fid, data, t)
    latency = state.snapshot(0.5)["latency_ms"]
    assert latency["plant->vehicle"] == pytest.approx(100.0, abs=1e-6)
    assert latency["vehicle->plant"] is None


def test_bus_load_over_the_last_second(rig) -> None:
    state, enc = rig
    for k in range(200):  # 200 frames of 8 bytes in 1 s
        state.receive(
            "plant", *enc.encode("GroundTruthTrain", {"Speed": 1.0, "Distance": 0}), k / 200
        )
    load = state.snapshot(1.0)["bus_load"]["plant"]
    assert load == pytest.approx(200 * frame_bits_worst_case(8) / 500_000, rel=1e-3)


def test_running_error_and_estimates_per_method(rig, catalogue) -> None:
    state, enc = rig
    paper = catalogue.code("AdhesionEstimate1", "Method", "PAPER")
    truth = {"Mu": 0.1, "Creep": 0.01, "Omega": 30.0}
    estimate = {"Valid": 1, "Converged": 1, "InputStale": 0, "Observable": 1, "Force": 0, "Lag": 0}
    for k in range(30):
        t = 0.02 * k
        state.receive("plant", *enc.encode("GroundTruthAxle1", truth), t)
        state.receive(
            "vehicle",
            *enc.encode("AdhesionEstimate1", {**estimate, "Mu": 0.105, "Method": paper}),
            t,
        )
    snap = state.snapshot(0.6)
    assert snap["errors"]["paper"] == pytest.approx(5.0, abs=0.01)
    assert snap["axles"][0]["estimates"] == {"paper": pytest.approx(0.105)}
    assert "mu_paper1" in snap["series"]


def test_bad_frames_are_counted_not_taken(rig, catalogue) -> None:
    state, enc = rig
    fid, data = enc.encode("GroundTruthTrain", {"Speed": 20.0, "Distance": 0})
    broken = bytes([data[0] ^ 0xFF]) + data[1:]  # CRC fails
    state.receive("plant", fid, broken, 0.0)
    state.receive("plant", 0x7FF, b"\x00", 0.0)  # not in the DBC
    state.receive("plant", fid, data[:3], 0.0)  # wrong length
    snap = state.snapshot(0.0)
    assert snap["frames"]["plant"] == 3 and snap["rejected"]["plant"] == 3
    assert snap["speed_kmh"] is None


def test_history_is_bounded(rig) -> None:
    state, enc = rig
    step = 0.5
    for k in range(int(2 * HISTORY_S / step)):
        state.receive(
            "plant", *enc.encode("GroundTruthTrain", {"Speed": 1.0, "Distance": 0}), k * step
        )
    t = state.series["train_kmh"].t
    assert t[-1] - t[0] <= HISTORY_S and math.isclose(t[-1], 2 * HISTORY_S - step)


def test_the_page_has_the_vehicles_axles(catalogue: Catalogue) -> None:
    """A two-axle vehicle: two axle rows and two axles' lines, whatever else is on the bus;
    its forwarded messages are the two axles' (the latency's counters)."""
    state, enc = LiveState(catalogue, R, axles=2), Encoder(catalogue)
    ok = catalogue.code("AxleSpeed1", "SensorStatus", "OK")
    for k in range(30):
        t = 5.0 + 0.01 * k
        for i in (1, 2, 3):
            frame = enc.encode(f"AxleSpeed{i}", {"SensorStatus": ok, "Omega": 9.0})
            state.receive("plant", *frame, t)
    snap = state.snapshot(5.3)
    assert len(snap["axles"]) == 2
    axle_lines = {key for key in snap["series"] if key.startswith("axle")}
    assert axle_lines == {"axle1_kmh", "axle2_kmh"}
    assert state.forwarded["plant->vehicle"] == {"AxleSpeed1", "AxleSpeed2"}
    with pytest.raises(ValueError, match="at least one axle"):
        LiveState(catalogue, R, axles=0)
