"""The plant as a bench node: in-process through the host, and as a process on a real bus."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import can
import pytest

from bench.codec import Catalogue, CatalogueError, Encoder, Receiver
from bench.paths import default_dbc_path
from bench.runtime import NodeState
from bench.runtime.host import NodeHost
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from plant.node import PlantNode, build_train

from ..conftest import Processes, open_test_bus, time_scale_for, wait_for_file

PRESSURES = [f"BrakeCylinderPressure{i}" for i in range(1, 5)]


def bcp(catalogue: Catalogue, pressure: float) -> dict[str, float]:
    fill = catalogue.code("BrakeCylinderPressure", "ValveState", "FILL")
    return {"ValveState": fill, "WspActive": 0, "Pressure": pressure}


class Rig:
    """The plant node in a host, fed by a brake-unit-side encoder, read by a receiver."""

    def __init__(self, catalogue: Catalogue, scenario: str = "C2") -> None:
        self.node = PlantNode.from_scenario(load_scenario(scenario), load_vehicle())
        self.host = NodeHost(self.node, catalogue)
        self.catalogue = catalogue
        self.encoder = Encoder(catalogue)
        self.reader = Receiver(catalogue)
        self.t = 0.0
        self.seen: list = []

    def run(self, seconds: float, pressure: float | None) -> None:
        for _ in range(round(seconds / 0.001)):
            if pressure is not None and round(self.t * 1000) % 10 == 0:
                for name in PRESSURES:
                    self.host.receive(
                        "plant", *self.encoder.encode(name, bcp(self.catalogue, pressure)), self.t
                    )
            for _, frame_id, data in self.host.step(self.t):
                frame = self.reader.decode(frame_id, data, self.t)
                if frame is not None:
                    self.seen.append(frame)
            self.t += 0.001

    def last(self, name: str):
        return self.reader.latest(name).signals


def test_node_rolls_then_brakes_as_the_physics_says(catalogue: Catalogue) -> None:
    rig = Rig(catalogue)
    rig.run(1.0, 0.0)
    v0 = 250 / 3.6
    assert rig.last("AxleSpeed1")["Omega"] == pytest.approx(v0 / 0.42, abs=0.02)
    assert rig.last("GroundTruthTrain")["Speed"] == pytest.approx(v0, abs=0.002)
    rig.run(4.0, 300.0)
    speed = [f.signals["Speed"] for f in rig.seen if f.name == "GroundTruthTrain"]
    decel = (speed[-101] - speed[-1]) / 1.0  # last second
    vehicle = load_vehicle()
    force = 4 * vehicle.brake.brake_force(300.0, speed[-1], v0)
    mass_eff = 64000 + 4 * vehicle.wheelset_inertia_kgm2 / 0.42**2
    resistance = vehicle.resistance.force(64000, speed[-1])
    assert decel == pytest.approx((force + resistance) / mass_eff, rel=0.02)
    truth = rig.last("GroundTruthAxle1")
    # the rail carries the brake force less what decelerates the wheelset itself
    creep_force = force / 4 - vehicle.wheelset_inertia_kgm2 * decel / 0.42**2
    assert truth["Mu"] == pytest.approx(creep_force / vehicle.axle_load(64000), rel=0.02)
    assert 0 < truth["Creep"] < 0.01
    assert rig.last("AxleSpeed1")["Omega"] == pytest.approx(truth["Omega"], abs=0.05)
    assert rig.node.health().flags & (1 << 4)  # brakes applied
    assert rig.last("AxleSpeed1")["SensorStatus"] == catalogue.code(
        "AxleSpeed", "SensorStatus", "OK"
    )


def test_node_holds_last_pressure_when_frames_stop(catalogue: Catalogue) -> None:
    rig = Rig(catalogue)
    rig.run(0.5, 0.0)
    assert rig.node.health().state == NodeState.RUNNING
    rig.run(2.0, 300.0)
    speed_before = rig.last("GroundTruthTrain")["Speed"]
    rig.run(1.0, None)  # the brake unit falls silent
    health = rig.node.health()
    assert health.state == NodeState.DEGRADED
    assert health.flags & 0xF == 0xF
    assert rig.node.hold_events == 4
    assert list(rig.node.pressures) == [pytest.approx(300.0)] * 4
    decel = speed_before - rig.last("GroundTruthTrain")["Speed"]
    assert decel > 0.9  # still braking at ~1 m/s^2 on the held pressure
    status = rig.last("PlantStatus")
    degraded = catalogue.code("PlantStatus", "State", "DEGRADED")
    assert status["State"] == degraded and int(status["Flags"]) & 0xF == 0xF
    rig.run(0.2, 100.0)  # frames come back
    assert rig.node.health().state == NodeState.RUNNING
    assert list(rig.node.pressures) == [pytest.approx(100.0)] * 4


def test_bad_pressure_frames_are_rejected_not_applied(catalogue: Catalogue) -> None:
    rig = Rig(catalogue)
    rig.run(0.1, 200.0)
    frame_id, data = rig.encoder.encode("BrakeCylinderPressure1", bcp(catalogue, 400.0))
    corrupt = bytes([data[0] ^ 0xFF]) + data[1:]
    rig.host.receive("plant", frame_id, corrupt, rig.t)
    rig.host.receive("plant", frame_id, b"\x00", rig.t)
    rig.run(0.005, None)
    assert rig.node.pressures[0] == pytest.approx(200.0)
    assert rig.host.receiver.rejected_total == 2


@pytest.mark.realtime
def test_plant_process_on_a_real_bus(procs: Processes, bus_args, tmp_path, catalogue) -> None:
    """The plant over a real bus, this test its brake unit: 1 s rolling, then 300 kPa
    (on SocketCAN slower than real time, the sender too: :func:`time_scale_for`)."""
    scale = time_scale_for(bus_args)
    ready, report = tmp_path / "ready", tmp_path / "plant.json"
    plant = procs.spawn(
        [
            "-m",
            "plant",
            "--scenario",
            "C2",
            *bus_args,
            "--ready-file",
            str(ready),
            "--report",
            str(report),
            "--time-scale",
            f"{scale:g}",
        ],
        "plant",
    )
    wait_for_file(ready, 30, plant)
    watched = ("GroundTruthTrain", "AxleSpeed3", "PlantStatus")
    bus = open_test_bus(bus_args, "plant", catalogue, watched)
    encoder, reader = Encoder(catalogue), Receiver(catalogue)
    samples: dict[str, list[dict]] = {}
    sent = 0
    try:
        start = time.monotonic()
        next_send = start
        while (now := time.monotonic()) - start < 4.0 / scale:
            if now >= next_send:
                pressure = 0.0 if (now - start) * scale < 1.0 else 300.0
                for name in PRESSURES:
                    frame_id, data = encoder.encode(name, bcp(catalogue, pressure))
                    bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
                    sent += 1
                next_send += 0.010 / scale
            msg = bus.recv(0.002)
            if msg is not None:
                frame = reader.decode(msg.arbitration_id, bytes(msg.data), now)
                if frame is not None:
                    samples.setdefault(frame.name, []).append(frame.signals)
        # stopped while its pressures still come: a timeout in its report is one that
        # happened during the test, not the silence between this loop and the signal
        os.kill(plant.pid, signal.SIGTERM)
        give_up = time.monotonic() + 20.0
        while time.monotonic() < give_up:
            for name in PRESSURES:
                frame_id, data = encoder.encode(name, bcp(catalogue, 300.0))
                bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            try:
                plant.wait(timeout=0.010 / scale)  # its exit, polled at the sender's period
            except subprocess.TimeoutExpired:
                continue
            break
    finally:
        bus.shutdown()
    assert plant.wait(timeout=20) == 0, procs.log(plant)
    assert reader.rejected_total == 0
    data = json.loads(report.read_text())
    stats = data["host"]["node_stats"]
    # windows by the plant's own distance, before and after it saw the brake applied: the
    # harness's clock says little on a machine where the plant or the harness runs behind
    applied_at = stats["distance_at_application_m"]
    assert applied_at is not None, stats
    speeds = samples["GroundTruthTrain"]
    rolling = [s["Speed"] for s in speeds if s["Distance"] < applied_at]
    assert len(rolling) > 10 and max(rolling) - min(rolling) < 0.01  # no brake: constant speed
    # the deceleration from v0^2 - v1^2 = 2 a s, speed against distance
    braking = [s for s in speeds if s["Distance"] > applied_at + 10.0]
    first, last_ = braking[0], braking[-1]
    travelled = last_["Distance"] - first["Distance"]
    assert travelled > 40, (first, last_)
    decel = (first["Speed"] ** 2 - last_["Speed"] ** 2) / (2 * travelled)
    # against the force balance at the mean speed: four pads at 300 kPa (pad friction from
    # the application speed) plus running resistance, over the body and the wheels' inertia
    vehicle = load_vehicle()
    train = build_train(load_scenario("C2"), vehicle)
    v0, v = rolling[-1], (first["Speed"] + last_["Speed"]) / 2
    brakes = sum(vehicle.brake.brake_force(300.0, v, v0) for _ in train.radii)
    rotating = sum(train.inertia / r**2 for r in train.radii)
    resistance = vehicle.resistance.force(train.mass, v)
    expected = (brakes + resistance) / (train.mass + rotating)
    assert decel == pytest.approx(expected, rel=0.02), (decel, expected)
    assert samples["AxleSpeed3"][0]["Omega"] > samples["AxleSpeed3"][-1]["Omega"]
    # every pressure sent before SIGTERM was taken: read while it ran, or after its last
    # step (a plant too slow for the traffic, as on the SocketCAN lane's emulated VM, leaves a
    # backlog: 140 frames there once, with reading shed at 285 of its 341 wakes)
    runner = {k: data[k] for k in ("rx_frames", "rx_shed_ticks", "rx_kernel_dropped", "ticks")}
    assert sent > 400 and data["host"]["rx"]["accepted"] >= sent, (sent, data["host"]["rx"], runner)
    # RUNNING, unless the pressures timed out on the way (this test's sender, or the plant,
    # stalled beyond 3 cycles: on the software-emulated VM of the vcan lane it happens);
    # then DEGRADED is the right answer, with the event counted and its axles flagged
    state = catalogue.choices("PlantStatus", "State")
    last = samples["PlantStatus"][-1]
    if stats["pressure_hold_events"] == 0:
        assert last["State"] == state.RUNNING, (last, data["host"])
    else:
        assert last["State"] in (state.RUNNING, state.DEGRADED), last
    if last["State"] == state.DEGRADED:
        assert int(last["Flags"]) & 0xF and stats["pressure_hold_events"] > 0, (last, stats)


def test_a_sensor_status_missing_from_the_dbc_fails_when_the_host_is_built(tmp_path) -> None:
    text = default_dbc_path().read_text()
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(text.replace('1 "NoPulse"', '1 "Silent"'))
    node = PlantNode.from_scenario(load_scenario("C2"), load_vehicle())
    with pytest.raises(CatalogueError, match="no VAL_ entry for SensorStatus NO_PULSE"):
        NodeHost(node, Catalogue.load(dbc))


@pytest.mark.parametrize(
    ("old", "new", "error"),
    [
        # one axle's message unlike the others
        ("SG_ Creep : 32|16@1- (5E-005,0)", "SG_ Slip : 32|16@1- (5E-005,0)",
         "the axles' messages must have the same signals"),
        # every axle's, so a signal the plant writes is missing
        (" SG_ Creep ", " SG_ Slip ", "GroundTruthAxle: signals Mu, Creep, Omega expected"),
    ],
)  # fmt: skip
def test_a_dbc_without_the_rows_the_plant_writes_fails_when_the_host_is_built(
    tmp_path, old: str, new: str, error: str
) -> None:
    from bench.config import ConfigError

    text = default_dbc_path().read_text()
    assert old in text
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(text.replace(old, new, 1 if old.startswith("SG_") else -1))
    node = PlantNode.from_scenario(load_scenario("C2"), load_vehicle())
    with pytest.raises(ConfigError, match=error):
        NodeHost(node, Catalogue.load(dbc))
