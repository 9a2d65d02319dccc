"""Configuration files: every mistake is one clear error naming the file and the field."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from bench.config import ConfigError
from bench.scenario import builtin_scenarios, load_scenario
from bench.vehicle import VEHICLES_DIR, load_vehicle
from plant.node import build_train

from .conftest import REPO


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_all_builtin_scenarios_load_and_build() -> None:
    names = {p.stem for p in builtin_scenarios()}
    assert {"C1", "C2", "C3", "C4", "C5", "adhesion_drop"} <= names
    vehicle = load_vehicle()
    for path in builtin_scenarios():
        scenario = load_scenario(path)
        build_train(scenario, vehicle)
    assert load_scenario("C5").train.wheel_radius_m == (0.40,) * 4


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[train\n", "not valid TOML"),
        ("[train]\nspeed = 3\n", "train.speed: unknown field"),
        ("[train]\ninitial_speed_kmh = 'fast'\n", "train.initial_speed_kmh: expected a number"),
        ("[train]\ninitial_speed_kmh = -5\n", "train.initial_speed_kmh: must be >= 0"),
        ("[train]\nload = 'heavy'\n", "train.load: must be 'full', 'empty'"),
        ("[train]\nwheel_radius_m = [0.42, 2.0]\n", "train.wheel_radius_m"),
        ("[adhesion]\ncondition = { kA = 0.1 }\n", "adhesion.condition.kS: missing"),
        ("[adhesion]\ncondition = 7\n", "adhesion.condition: expected a condition name"),
        ("[[adhesion.zone]]\ncondition = 'low'\nafter_s = 5\nuntil_s = 2\n", "empty zone"),
        ("colour = 'red'\n", "colour: unknown field"),
    ],
)
def test_bad_scenarios_name_the_field(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_scenario(write(tmp_path, text))


def test_unknown_condition_is_caught_when_building_the_plant(tmp_path: Path) -> None:
    scenario = load_scenario(write(tmp_path, "[adhesion]\ncondition = 'icy'\n"))
    with pytest.raises(ConfigError, match="unknown adhesion condition 'icy'"):
        build_train(scenario, load_vehicle())


def test_missing_files_are_clear() -> None:
    with pytest.raises(ConfigError, match="no built-in scenario 'C9'"):
        load_scenario("C9")
    with pytest.raises(ConfigError, match="vehicle file not found"):
        load_vehicle("/nonexistent/car.toml")


def test_bad_vehicle_field(tmp_path: Path) -> None:
    text = (VEHICLES_DIR / "emu_car.toml").read_text().replace("teeth = 100", "teeth = 20")
    with pytest.raises(ConfigError, match=re.escape("sensor.teeth: must be >= 60")):
        load_vehicle(write(tmp_path, text, "car.toml"))
    text = (VEHICLES_DIR / "emu_car.toml").read_text().replace("count = 4", "count = 4\nnoise = 1")
    with pytest.raises(ConfigError, match=re.escape("wheelset.noise: unknown field")):
        load_vehicle(write(tmp_path, text, "car.toml"))


def test_plant_cli_bad_scenario_one_line(tmp_path: Path) -> None:
    bad = write(tmp_path, "[train]\ninitial_speed_kmh = 'fast'\n")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "plant",
            "--scenario",
            str(bad),
            "--transport",
            "virtual",
            "--duration",
            "0.1",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "initial_speed_kmh" in result.stderr
