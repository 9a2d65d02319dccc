"""The pure parts of the runtime: the check grid and the node host."""

from __future__ import annotations

import math

import pytest

from bench.codec import Catalogue, CatalogueError, Encoder, Receiver
from bench.paths import default_dbc_path
from bench.runtime import Health, Node, NodeState
from bench.runtime.host import NodeHost
from bench.runtime.schedule import CheckGrid


def test_a_check_grid_keeps_its_grid_after_a_late_check() -> None:
    grid = CheckGrid(0.005)
    assert grid.due(0.002) and not grid.due(0.0069)
    assert grid.due(0.0093)  # late (a stall): the next is still on the grid from 0.002
    assert not grid.due(0.0119) and grid.due(0.012)
    with pytest.raises(ValueError):
        CheckGrid(0.0)


class Echo(Node):
    """Plant-named test node: publishes the step count on AxleSpeed1."""

    name = "Plant"
    tick_period = 0.001
    subscribe = ("BrakeCylinderPressure1",)

    def __init__(self, bad_output: dict | None = None) -> None:
        self.steps = 0
        self.seen: list[float] = []
        self.bad_output = bad_output
        self.ok: int | None = None

    def bind(self, catalogue: Catalogue) -> None:
        self.ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")

    def step(self, now, inputs):
        self.steps += 1
        for frame in inputs.frames:
            self.seen.append(frame.signals["Pressure"])
        if self.bad_output is not None:
            return self.bad_output
        return {"AxleSpeed1": {"SensorStatus": self.ok, "Omega": float(self.steps)}}

    def health(self):
        return Health(NodeState.DEGRADED, flags=0x5)


def _run(host: NodeHost, seconds: float) -> list[tuple[str, int, bytes]]:
    frames = []
    for k in range(round(seconds / host.tick_period)):
        frames += host.step(k * host.tick_period)
    return frames


def test_host_sends_at_dbc_periods_with_heartbeat(catalogue: Catalogue) -> None:
    host = NodeHost(Echo(), catalogue)
    frames = _run(host, 1.0)
    by_id: dict[int, int] = {}
    for segment, frame_id, _ in frames:
        assert segment == "plant"
        by_id[frame_id] = by_id.get(frame_id, 0) + 1
    assert by_id[catalogue["AxleSpeed1"].frame_id] == 100  # 10 ms
    assert by_id[catalogue["PlantStatus"].frame_id] == 10  # 100 ms
    # messages the node has not produced yet are never sent with made-up values
    assert catalogue["GroundTruthTrain"].frame_id not in by_id
    receiver = Receiver(catalogue)
    status = [
        receiver.decode(fid, data, 0.0)
        for _, fid, data in frames
        if fid == catalogue["PlantStatus"].frame_id
    ]
    assert status[-1].signals["State"] == catalogue.code("PlantStatus", "State", "DEGRADED")
    assert status[-1].signals["Flags"] == 0x5


@pytest.mark.parametrize(("tick", "every"), [(0.001, 0.005), (0.002, 0.006)])
def test_the_timeout_checks_keep_their_grid_after_a_late_step(
    catalogue: Catalogue, tick: float, every: float
) -> None:
    node = Echo()
    node.tick_period = tick
    # (its messages but the status once a second: only the checks make a step needed here)
    slow = {m.name: 1.0 for m in catalogue.sent_by("Plant") if m.name != "PlantStatus"}
    host = NodeHost(node, catalogue, period_overrides=slow)
    host.step(0.0)
    # every 5 ms, rounded up to the node's ticks
    assert not host.needs_step(every - tick) and host.needs_step(every)
    host.step(every + tick)  # a stall: the check is made a tick late
    # the next is still on the grid, not 5 ms after the late one: a node woken for its
    # checks keeps to the same ticks
    assert not host.needs_step(2 * every - tick) and host.needs_step(2 * every)


def test_host_feeds_supervised_frames_and_counts_rejections(catalogue: Catalogue) -> None:
    node = Echo()
    host = NodeHost(node, catalogue)
    encoder = Encoder(catalogue)
    frame_id, payload = encoder.encode(
        "BrakeCylinderPressure1",
        {
            "ValveState": catalogue.code("BrakeCylinderPressure", "ValveState", "FILL"),
            "WspActive": 0,
            "Pressure": 380.0,
        },
    )
    host.receive("plant", frame_id, payload, 0.0)
    host.receive("plant", frame_id, payload, 0.0)  # repeated counter: rejected
    host.receive("plant", 0x7FF, b"", 0.0)  # unknown
    frames = host.step(0.0)
    assert node.seen == [pytest.approx(380.0)]
    assert host.receiver.rejected_total == 2
    status_id = catalogue["PlantStatus"].frame_id
    status = next(data for _, fid, data in frames if fid == status_id)
    decoded = Receiver(catalogue).decode(status_id, status, 0.0)
    assert decoded.signals["RxRejected"] == 2


def test_host_counts_unencodable_output_and_keeps_running(catalogue: Catalogue) -> None:
    ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")
    node = Echo(bad_output={"AxleSpeed1": {"SensorStatus": ok, "Omega": math.nan}})
    host = NodeHost(node, catalogue)
    frames = _run(host, 0.05)
    assert host.tx_errors == 5
    assert "non-finite" in host.last_error
    assert all(fid != catalogue["AxleSpeed1"].frame_id for _, fid, _ in frames)


def test_host_refuses_messages_the_node_does_not_send(catalogue: Catalogue) -> None:
    release = catalogue.code("BrakeCommand", "Mode", "RELEASE")
    node = Echo(bad_output={"BrakeCommand": {"Mode": release, "Demand": 0, "CarMass": 64000}})
    with pytest.raises(ValueError, match="does not send"):
        NodeHost(node, catalogue).step(0.0)


def test_host_binds_the_node_to_the_catalogue_once_and_on_resume(catalogue: Catalogue) -> None:
    node = Echo()
    host = NodeHost(node, catalogue)
    assert node.ok == catalogue.code("AxleSpeed", "SensorStatus", "OK")
    state = host.checkpoint(1.0)
    state["node"] = Echo()
    host.resume(state)
    assert host.node.ok == node.ok


def test_a_state_missing_from_the_heartbeat_table_fails_at_start_up(tmp_path) -> None:
    text = default_dbc_path().read_text()
    old = 'VAL_ 1793 State 0 "Init" 1 "Running" 2 "Degraded" 3 "Fault" 4 "Stopping" ;'
    assert old in text
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(text.replace(old, old.replace('"Degraded"', '"Limping"')))
    with pytest.raises(
        CatalogueError, match=r"PlantStatus\.State has no VAL_ entry for NodeState DEGRADED"
    ):
        NodeHost(Echo(), Catalogue.load(dbc))
