"""The independent braking model (tests/support/independent_model.py) is what the alignment
tests take it for: not our plant, its slides where they should be, its files as described."""

from __future__ import annotations

import ast
import csv
from pathlib import Path

import can
import numpy as np
import pytest

from ..support import independent_model as model


@pytest.fixture(scope="module")
def runs() -> dict[str, model.Run]:
    return {name: model.simulate(name, seed=3) for name in model.CASES}


def test_it_uses_neither_our_plant_nor_our_brake_unit() -> None:
    tree = ast.parse(Path(model.__file__).read_text())
    modules = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    modules |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in modules if m.startswith(("plant", "brake_unit_emulator"))}, modules


def test_its_vehicle_is_not_the_bench_car(runs) -> None:
    vehicle = runs["low_emergency"].vehicle
    assert (vehicle.wheel_radius_m, vehicle.wheelset_inertia_kgm2) == (0.46, 96.0)
    assert vehicle.brake.cylinder_bore_m != 0.203 and vehicle.mass_full_kg == 52000


def test_deterministic_by_seed() -> None:
    a, b, c = (model.simulate("high_with_patch", seed=s, limit_s=8.0) for s in (3, 3, 4))
    assert np.array_equal(a.omega, b.omega) and np.array_equal(a.pressure, b.pressure)
    assert not np.array_equal(a.omega, c.omega)


def test_the_sliding_cases_slide_and_the_others_do_not(runs) -> None:
    for name, run in runs.items():
        vents = (
            (np.diff(run.valve, axis=0) != 0) & (run.valve[1:] == model.ThresholdWsp.DUMP)
        ).sum(axis=0)
        if run.case.sliding:
            assert (vents >= 5).all(), (name, vents)
        else:
            assert (vents == 0).all(), (name, vents)
            assert run.pressure_true.max() == pytest.approx(run.case.pressure_kpa, rel=0.01)


def test_adhesion_depends_on_the_axle(runs) -> None:
    """The leading axle runs on the dirtiest rail: while sliding its mean adhesion is the
    lowest, that of the last axle the highest."""
    run = runs["low_emergency"]
    braking = run.t > run.brake_at + 2.0
    mean = run.mu[braking].mean(axis=0)
    assert mean[0] < mean[1] < mean[3], mean


def test_noise_is_nominal(runs) -> None:
    run = runs["high_emergency"]
    moving = run.omega_true > 20.0
    speed_noise = (run.omega - run.omega_true)[moving].std()
    pressure_noise = (run.pressure - run.pressure_true)[run.pressure_true > 50.0].std()
    assert speed_noise == pytest.approx(model.SPEED_NOISE, rel=0.05)
    assert pressure_noise == pytest.approx(model.PRESSURE_NOISE, rel=0.05)


def test_each_pressure_frame_follows_its_speed_frame_by_0_1_ms(runs) -> None:
    run = runs["high_emergency"]
    frames = model.frames(run)
    times = [t for t, _, _ in frames]
    assert times == sorted(times)
    speeds = {i: [t for t, f, _ in frames if f == 0x110 + i] for i in range(4)}
    pressures = {i: [t for t, f, _ in frames if f == 0x120 + i] for i in range(4)}
    for i in range(4):
        gaps = np.asarray(pressures[i]) - np.asarray(speeds[i])
        assert np.allclose(gaps, model.PRESSURE_AFTER_SPEED, atol=1e-9)
    assert len(speeds[0]) == len(run.t)


def test_its_files(tmp_path: Path, runs) -> None:
    run = runs["high_with_patch"]
    log, blf, data = tmp_path / "v.log", tmp_path / "v.blf", tmp_path / "m.csv"
    count = model.write_candump(log, run)
    assert model.write_blf(blf, run) == count
    written = model.frames(run)
    for path in (log, blf):
        read = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]
        assert [r[1:] for r in read] == [w[1:] for w in written]
        # (a BLF keeps times that are not Unix times relative to its first frame)
        elapsed = np.asarray([r[0] for r in read]) - read[0][0]
        assert np.allclose(elapsed, np.asarray([w[0] for w in written]) - written[0][0], atol=2e-6)
    assert model.write_measurements(data, run) == 4 * len(run.t)
    with data.open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["time", "axle", "omega", "pressure", "load"]
    assert float(rows[5]["omega"]) == pytest.approx(run.omega[1, 1], abs=1e-4)
