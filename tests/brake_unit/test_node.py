"""The brake unit node: in-process through the host, and fail-safe as a real process."""

from __future__ import annotations

import json
import os
import signal
import time

import can
import pytest

from bench.codec import Catalogue, CatalogueError, Encoder, Receiver
from bench.codec.catalogue import decode_map
from bench.paths import default_dbc_path
from bench.runtime import NodeState
from bench.runtime.host import NodeHost
from bench.vehicle import load_vehicle
from brake_unit_emulator.bcu import Mode
from brake_unit_emulator.node import BrakeUnitNode
from brake_unit_emulator.pneumatics import FILL, VENT, Valve
from brake_unit_emulator.wsp import WheelSlideProtection
from brake_unit_emulator.wsp_adaptive import AdaptiveSlideProtection

from ..conftest import Processes, open_test_bus, time_scale_for, wait_for_file

SAMPLE_S = Catalogue.load().period("AxleSpeed")
SPEEDS = [f"AxleSpeed{i}" for i in range(1, 5)]
PRESSURES = [f"BrakeCylinderPressure{i}" for i in range(1, 5)]


def command(catalogue: Catalogue, mode: Mode) -> dict[str, float]:
    code = catalogue.code("BrakeCommand", "Mode", mode.name)
    return {"Mode": code, "Demand": 100.0, "CarMass": 64000.0}


def speed(catalogue: Catalogue, v: float) -> dict[str, float]:
    ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")
    return {"Omega": max(0.0, v) / 0.42, "SensorStatus": ok}


class Rig:
    def __init__(self, catalogue: Catalogue) -> None:
        self.node = BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=SAMPLE_S)
        self.host = NodeHost(self.node, catalogue)
        self.catalogue = catalogue
        self.encoder = Encoder(catalogue)
        self.reader = Receiver(catalogue)
        self.valve_of = decode_map(catalogue.choices("BrakeCylinderPressure", "ValveState"), Valve)
        self.t = 0.0

    def run(self, seconds: float, mode: Mode | None, speeds) -> None:
        for _ in range(round(seconds / 0.001)):
            ms = round(self.t * 1000)
            if mode is not None and ms % 20 == 0:
                self.host.receive(
                    "vehicle",
                    *self.encoder.encode("BrakeCommand", command(self.catalogue, mode)),
                    self.t,
                )
            if ms % 10 == 0:
                for name, v in zip(SPEEDS, speeds(self.t), strict=True):
                    if v is not None:
                        self.host.receive(
                            "vehicle", *self.encoder.encode(name, speed(self.catalogue, v)), self.t
                        )
            for _, frame_id, data in self.host.step(self.t):
                self.reader.decode(frame_id, data, self.t)
            self.t += 0.001

    def pressure(self, axle: int) -> float:
        return self.reader.latest(PRESSURES[axle]).signals["Pressure"]

    def valve(self, axle: int) -> Valve:
        return self.valve_of[int(self.reader.latest(PRESSURES[axle]).signals["ValveState"])]


def test_emergency_command_fills_the_cylinders(catalogue: Catalogue) -> None:
    rig = Rig(catalogue)
    rig.run(0.5, Mode.RELEASE, lambda t: [60.0] * 4)
    assert rig.pressure(0) < 1.0
    rig.run(1.5, Mode.EMERGENCY, lambda t: [60.0] * 4)
    assert all(rig.pressure(i) > 340.0 for i in range(4))
    state = rig.reader.latest("BrakeControlState").signals
    emergency = catalogue.code("BrakeControlState", "FsmState", "EMERGENCY")
    assert state["FsmState"] == emergency and state["TargetPressure"] > 370
    assert state["AirConsumed"] > 10.0


def test_lost_command_brakes_within_timeout_plus_fill_time(catalogue: Catalogue) -> None:
    rig = Rig(catalogue)
    rig.run(1.0, Mode.RELEASE, lambda t: [60.0] * 4)  # released, commands flowing
    lost_at = rig.t
    reached = None
    while rig.t < lost_at + 3.0 and reached is None:
        rig.run(0.01, None, lambda t: [60.0] * 4)
        if min(rig.pressure(i) for i in range(4)) >= 0.9 * 380.0:
            reached = rig.t - lost_at
    # command timeout (0.1 s) + the receiver's 3 cycles (60 ms) + the 1 s fill to 90 %
    assert reached is not None and reached <= 0.1 + 0.06 + 1.0 * 1.1
    assert rig.node.health().state == NodeState.DEGRADED
    assert rig.node.health().flags & 0x81 == 0x81  # command invalid + safety braking latched
    assert rig.node.bcu.failsafe_events == 1


def test_axle_without_valid_speed_is_never_vented(catalogue: Catalogue) -> None:
    rig = Rig(catalogue)
    rig.run(1.0, Mode.EMERGENCY, lambda t: [60.0 - 1.0 * t] * 4)

    def sliding(t: float):
        v = 60.0 - 1.0 * t
        return [v - 15.0 * (t - 1.0)] * 3 + [None]  # axle 4 has gone silent

    valves = []
    for _ in range(100):
        rig.run(0.01, Mode.EMERGENCY, sliding)
        valves.append([rig.valve(i) for i in range(4)])
    assert any(v[0] == VENT for v in valves)
    assert all(v[3] == FILL for v in valves)
    assert rig.node.health().flags & (1 << 4)  # axle 4 flagged
    assert rig.node.speed_invalid_events == 1


@pytest.mark.realtime
def test_fail_safe_as_a_process_on_a_real_bus(
    procs: Processes, bus_args, tmp_path, catalogue: Catalogue
) -> None:
    """Released while commands come, the fail-safe brake once they stop (on SocketCAN
    slower than real time, this sender too: :func:`time_scale_for`)."""
    scale = time_scale_for(bus_args)
    ready, report = tmp_path / "ready", tmp_path / "bu.json"
    unit = procs.spawn(
        [
            "-m",
            "brake_unit_emulator",
            *bus_args,
            "--ready-file",
            str(ready),
            "--report",
            str(report),
            "--time-scale",
            f"{scale:g}",
        ],
        "brake_unit",
    )
    wait_for_file(ready, 60, unit)
    bus = open_test_bus(bus_args, "vehicle", catalogue, ("BrakeCylinderPressure1",))
    encoder, reader = Encoder(catalogue), Receiver(catalogue)
    pressure: list[tuple[float, float]] = []
    try:
        start = time.monotonic()
        next_cmd = next_speed = start
        stop_commands_at = start + 1.5 / scale
        while (now := time.monotonic()) - start < 4.0 / scale:
            if now >= next_cmd and now < stop_commands_at:
                frame_id, data = encoder.encode("BrakeCommand", command(catalogue, Mode.RELEASE))
                bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
                next_cmd += 0.020 / scale
            if now >= next_speed:
                for name in SPEEDS:
                    frame_id, data = encoder.encode(name, speed(catalogue, 60.0))
                    bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
                next_speed += 0.010 / scale
            msg = bus.recv(0.002)
            if msg is not None:
                frame = reader.decode(msg.arbitration_id, bytes(msg.data), now)
                # frames that reached the socket before its filter was set come too
                if frame is not None and frame.name == "BrakeCylinderPressure1":
                    pressure.append(((now - start) * scale, frame.signals["Pressure"]))
    finally:
        bus.shutdown()
    os.kill(unit.pid, signal.SIGTERM)
    assert unit.wait(timeout=20) == 0, procs.log(unit)
    released = [p for t, p in pressure if 0.5 < t < 1.5]
    assert released and max(released) < 5.0
    braked = [t for t, p in pressure if p >= 0.9 * 380.0]
    assert braked, "no fail-safe braking"
    # commands stopped at 1.5 s: receiver timeout + BCU timeout + fill time, with slack for
    # the bus and process scheduling
    assert braked[0] - 1.5 <= 0.1 + 0.06 + 1.1 + 0.3
    stats = json.loads(report.read_text())["host"]["node_stats"]
    assert stats["failsafe_events"] == 1 and stats["bcu_state"] == "FAILSAFE"


@pytest.mark.parametrize(
    ("old", "new", "error"),
    [
        ('2 "Vent"', '2 "Dump"', "ValveState has no VAL_ entry for Valve VENT"),
        ('3 "Failsafe"', '3 "Tripped"', "FsmState has no VAL_ entry for BcuState FAILSAFE"),
        ('1 "Service" 2 "Emergency" ;\nVAL_ 272', '1 "Service" 2 "Quick" ;\nVAL_ 272', "EMERGENCY"),
        ('2 "Fault" ;', '2 "Broken" ;', "AxleSpeed.SensorStatus has no VAL_ entry FAULT"),
    ],
)
def test_codes_the_unit_needs_are_checked_when_the_host_is_built(
    tmp_path, old: str, new: str, error: str
) -> None:
    text = default_dbc_path().read_text()
    assert old in text
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(text.replace(old, new))
    with pytest.raises(CatalogueError, match=error):
        NodeHost(BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=SAMPLE_S), Catalogue.load(dbc))


@pytest.mark.parametrize("wsp", ["adaptive", "off"])
def test_node_cli_help_and_bad_vehicle(wsp: str, tmp_path) -> None:
    import subprocess
    import sys

    args = [sys.executable, "-m", "brake_unit_emulator", "--vehicle", str(tmp_path / "x.toml")]
    args += ["--wsp", wsp]
    result = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "vehicle file not found" in result.stderr


@pytest.mark.parametrize(
    ("wsp", "kind"),
    [
        ("adaptive", AdaptiveSlideProtection),
        ("classic", WheelSlideProtection),
        ("off", type(None)),
    ],
)
def test_wsp_is_selected_by_name(wsp, kind) -> None:
    node = BrakeUnitNode.from_vehicle(load_vehicle(), wsp=wsp, loop_delay_s=0.21, sample_s=SAMPLE_S)
    assert isinstance(node.wsp, kind)
    if node.wsp is not None:
        assert node.wsp.config.loop_delay_s == 0.21


def test_default_wsp_is_adaptive_and_bad_names_are_refused() -> None:
    assert isinstance(
        BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=SAMPLE_S).wsp, AdaptiveSlideProtection
    )
    with pytest.raises(ValueError, match="wsp must be one of"):
        BrakeUnitNode.from_vehicle(load_vehicle(), wsp="fuzzy", sample_s=SAMPLE_S)


@pytest.mark.parametrize(
    ("argv", "kind"),
    [
        ([], AdaptiveSlideProtection),
        (["--wsp", "classic"], WheelSlideProtection),
        (["--wsp", "off"], type(None)),
    ],
)
def test_cli_wsp_flag(argv, kind) -> None:
    from brake_unit_emulator.__main__ import build_parser, node_from_args

    args = build_parser().parse_args(argv)
    assert isinstance(node_from_args(args).wsp, kind)
