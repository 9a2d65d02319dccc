"""What a frame is to the estimator's bank, and the bank's inputs as columns for replays."""

from __future__ import annotations

import numpy as np
import pytest

from bench.codec import Catalogue, Frame
from bench.vehicle import load_vehicle
from estimator_node.node import LOAD, PRESSURE, SPEED, bank_input, make_bank
from estimator_node.replay import BankInputs


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("AxleSpeed1", (SPEED, 0, "Omega")),
        ("AxleSpeed32", (SPEED, 31, "Omega")),  # a whole train's axles, not only a car's
        ("BrakeCylinderPressure4", (PRESSURE, 3, "Pressure")),
        ("BrakeCylinderPressure12", (PRESSURE, 11, "Pressure")),
        ("BrakeCommand", (LOAD, 0, "CarMass")),
    ],
)
def test_the_banks_messages(name: str, expected: tuple) -> None:
    assert bank_input(name) == expected


@pytest.mark.parametrize(
    "name",
    ["AxleSpeed", "AxleSpeed0", "AxleSpeedX", "AxleSpeed1a", "GroundTruthAxle1", "Brake"],
)
def test_other_messages_are_not_the_banks(name: str) -> None:
    assert bank_input(name) is None


def test_inputs_of_frames_keep_their_order_and_skip_other_messages() -> None:
    no_pulse = int(Catalogue.load().choices("AxleSpeed", "SensorStatus").NO_PULSE)
    frames = [
        Frame("BrakeCommand", {"CarMass": 48000, "Counter": 1}, 0.0, 1),
        Frame("AxleSpeed2", {"Omega": 50.5, "SensorStatus": no_pulse, "Counter": 1}, 0.01, 1),
        Frame("GroundTruthTrain", {"Speed": 20.0, "Distance": 1.0}, 0.01, 1),
        Frame("BrakeCylinderPressure3", {"Pressure": 120.25, "Counter": 1}, 0.02, 1),
    ]
    inputs = BankInputs.of_frames(frames)
    assert len(inputs) == 3
    assert inputs.kind.tolist() == [LOAD, SPEED, PRESSURE]
    assert inputs.axle.tolist() == [0, 1, 2]
    assert inputs.t.tolist() == [0.0, 0.01, 0.02]
    assert inputs.value.tolist() == [48000.0, 50.5, 120.25]
    assert inputs.status.tolist() == [0, no_pulse, 0]
    assert inputs.where(inputs.kind != LOAD).kind.tolist() == [SPEED, PRESSURE]
    assert BankInputs.of_frames([]) == BankInputs.of_rows([])


def test_columns_of_different_lengths_are_refused() -> None:
    with pytest.raises(ValueError, match="different lengths"):
        BankInputs(np.zeros(2), np.zeros(2), np.zeros(3), np.zeros(2), np.zeros(2))


def test_a_follower_follows_from_the_first_sample() -> None:
    """Followers share one record of the paired inputs: one added once inputs came would
    be handed inputs from before it followed, so it is refused."""
    bank = make_bank(load_vehicle("emu_car"), None, 0.0, available=False, sample_s=0.01)
    bank.follow(lambda: None)
    bank.follow(lambda: None)  # a second before any sample is fine
    for k in range(20):
        bank.pressure(0, 0.01 * k, 200.0)
        bank.speed(0, 0.01 * k, 50.0)
    assert not bank.followed.empty
    with pytest.raises(ValueError, match="first sample"):
        bank.follow(lambda: None)
