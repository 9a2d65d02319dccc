"""Checkpoints: a node restored from one carries on exactly where it left off, catches up
over the time it was down, and a bad checkpoint is a clear error (real files on disk)."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from bench.codec import Catalogue, Encoder, Receiver
from bench.codec.secoc import Verifier
from bench.driver.node import DriverNode
from bench.runtime.checkpoint import (
    CheckpointError,
    CheckpointWriter,
    load_checkpoint,
    save_checkpoint,
)
from bench.runtime.host import NodeHost
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from plant.node import PlantNode


def pressure(catalogue: Catalogue) -> dict[str, float]:
    fill = catalogue.code("BrakeCylinderPressure", "ValveState", "FILL")
    return {"Pressure": 150.0, "ValveState": fill, "WspActive": 0}


def plant_host(catalogue: Catalogue) -> NodeHost:
    return NodeHost(PlantNode.from_scenario(load_scenario("C2"), load_vehicle()), catalogue)


def drive(host: NodeHost, catalogue: Catalogue, t0: float, t1: float, encoder: Encoder):
    """Feed constant pressures every 10 ms from t0 to t1; the speeds the plant sends."""
    out = []
    reader = Receiver(catalogue, ["AxleSpeed1", "GroundTruthTrain"])
    for ms in range(round(t0 * 1000), round(t1 * 1000)):
        t = ms / 1000
        if ms % 10 == 0:
            for i in range(1, 5):
                frame_id, data = encoder.encode(f"BrakeCylinderPressure{i}", pressure(catalogue))
                host.receive("plant", frame_id, data, t)
        for _, frame_id, data in host.step(t):
            frame = reader.decode(frame_id, data, t)
            if frame is not None:
                out.append((t, frame.name, frame.signals))
    return out


def checkpointed_at_2s(catalogue: Catalogue, tmp_path: Path):
    """A plant that keeps running (and its pressure encoder), and one restored from a
    checkpoint file of its twin taken at 2 s."""
    reference, first = plant_host(catalogue), plant_host(catalogue)
    encoder = Encoder(catalogue)
    drive(reference, catalogue, 0.0, 2.0, encoder)
    drive(first, catalogue, 0.0, 2.0, Encoder(catalogue))
    path = tmp_path / "plant.ckpt"
    save_checkpoint(path, first.checkpoint(2.0))
    restored = plant_host(catalogue)
    restored.resume(load_checkpoint(path))
    return reference, encoder, restored


def test_restored_plant_continues_exactly(catalogue: Catalogue, tmp_path: Path) -> None:
    reference, encoder_a, restored = checkpointed_at_2s(catalogue, tmp_path)
    want = [x for x in drive(reference, catalogue, 2.0, 3.0, encoder_a) if x[1] != "PlantStatus"]
    got = [
        x for x in drive(restored, catalogue, 2.0, 3.0, Encoder(catalogue)) if x[1] != "PlantStatus"
    ]
    truth = [s for _, name, s in got if name == "GroundTruthTrain"]
    assert truth and truth[-1]["Speed"] < truth[0]["Speed"]  # it really brakes

    # the restored plant's receivers start afresh (a pressure frame or two of difference
    # while they resynchronise); the physics is the same: compare the train's state
    def states(frames):
        return [
            x
            for t, n, s in frames
            if n == "GroundTruthTrain"
            for x in (t, s["Speed"], s["Distance"])
        ]

    assert len(states(got)) == len(states(want)) > 100
    assert states(got) == pytest.approx(states(want), rel=1e-6)


def test_resumed_plant_integrates_the_time_it_was_down(
    catalogue: Catalogue, tmp_path: Path
) -> None:
    """Killed at 2 s, back at 3.5 s: it integrates the 1.5 s gap with the pressures it held
    (a cylinder keeps its air), so it is where a plant that never stopped would be."""
    reference, enc_a, restored = checkpointed_at_2s(catalogue, tmp_path)
    want = drive(reference, catalogue, 2.0, 4.0, enc_a)
    got = drive(restored, catalogue, 3.5, 4.0, Encoder(catalogue))
    v_want = [s["Speed"] for t, n, s in want if n == "GroundTruthTrain" and t >= 3.9]
    v_got = [s["Speed"] for t, n, s in got if n == "GroundTruthTrain" and t >= 3.9]
    assert v_got and v_got == pytest.approx(v_want, rel=1e-4)
    assert restored.node.train.t == pytest.approx(reference.node.train.t, abs=1e-9)


def test_resumed_signer_never_reuses_a_freshness_value(catalogue: Catalogue, tmp_path) -> None:
    key = bytes(16)
    scenario = load_scenario("C1")
    driver = NodeHost(DriverNode(scenario, 64000.0), catalogue, secoc_key=key)
    brake_unit_view = Receiver(catalogue, ["BrakeCommand"], verifier=Verifier(key))
    t, state = 0.0, None
    for _ in range(500):
        for _, frame_id, data in driver.step(t):
            if frame_id == catalogue["BrakeCommand"].frame_id:
                assert brake_unit_view.decode(frame_id, data, t) is not None
        t += 0.005
        if t > 1.0 and state is None:
            state = driver.checkpoint(t)
    save_checkpoint(tmp_path / "d.ckpt", state)
    again = NodeHost(DriverNode(scenario, 64000.0), catalogue, secoc_key=key)
    again.resume(load_checkpoint(tmp_path / "d.ckpt"))
    t += 1.5  # down for 1.5 s
    accepted = 0
    for _ in range(40):
        for _, frame_id, data in again.step(t):
            if frame_id == catalogue["BrakeCommand"].frame_id:
                accepted += brake_unit_view.decode(frame_id, data, t) is not None
        t += 0.005
    assert accepted >= 9, brake_unit_view.counts()
    assert brake_unit_view.counts()["rejected_replay"] == 0
    # and the driver kept its scenario clock: it is still braking as the scenario says
    assert again.node.mode == "emergency"


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"", "unreadable"), (b"not a pickle", "unreadable"), (pickle.dumps([1]), "not a bench")],
)
def test_bad_checkpoints_are_clear(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "x.ckpt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.ckpt")


def test_a_checkpoint_of_another_node_is_refused(catalogue: Catalogue, tmp_path) -> None:
    driver = NodeHost(DriverNode(load_scenario("C1"), 64000.0), catalogue)
    save_checkpoint(tmp_path / "d.ckpt", driver.checkpoint(0.0))
    with pytest.raises(ValueError, match="not of a PlantNode"):
        plant_host(catalogue).resume(load_checkpoint(tmp_path / "d.ckpt"))


def test_the_writer_thread_keeps_the_newest_snapshot_and_counts_failures(tmp_path: Path) -> None:
    """Snapshots taken on the tick are written by a thread: every one reaches the disk or is
    replaced by a newer one, the last is on disk after close, and a directory that does
    not exist is a counted failure, not an exception in the node's loop."""
    path = tmp_path / "n.ckpt"
    writer = CheckpointWriter(path)
    for i in range(200):
        writer.submit({"node": None, "time": float(i)})
    writer.close()
    assert writer.written + writer.replaced == 200 and writer.written >= 1
    assert writer.failed == 0
    assert load_checkpoint(path)["time"] == 199.0
    broken = CheckpointWriter(tmp_path / "missing" / "n.ckpt")
    broken.submit({"node": None, "time": 1.0})
    broken.close()
    assert broken.failed == 1 and broken.written == 0 and "No such file" in broken.first_error
