"""Input alignment on data it was not tuned on, and on the bench's own.

The independent model (tests/support/independent_model.py: another vehicle, adhesion law,
WSP and integrator than ours) writes its logs with the DBC-text encoder, each pressure
frame 0.1 ms after its speed frame; the true pressure delay is 0. The bench's closed loop
(bench/closedloop/rig.py) has a true delay of 2L + 10 ms at gateway latency L.

The delay estimator (estimator_node/alignment.py) was developed on seeds 21-25 of both
(the model's five cases, C1 at 0 / 50 / 100 ms); the assertions here run on seeds 1-5,
which it never saw. Its bounds are the issue's: within one sample (10 ms) of the truth, or
"not found" with the value used instead; never a wrong delay reported as found.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from bench.closedloop.rig import ClosedLoop
from bench.codec import Catalogue
from bench.vehicle import load_vehicle
from estimator_node import available, pairing
from estimator_node.alignment import DelayEstimator
from estimator_node.node import make_bank
from estimator_node.replay import (
    InputError,
    offline_csv,
    replay_frames,
    replay_log,
)

from ..support import independent_model as model
from ..support.cli import estimator_cli as _cli

SAMPLE = 0.010
SEEDS = {name: seed for seed, name in enumerate(model.CASES, start=1)}


@pytest.fixture(scope="module")
def cases(tmp_path_factory) -> dict[str, tuple[model.Run, Path, Path]]:
    """Per case: the run (seed 1-5), its candump log and its measurement CSV."""
    out = {}
    folder = tmp_path_factory.mktemp("independent")
    for name, seed in SEEDS.items():
        run = model.simulate(name, seed=seed)
        log, data = folder / f"{name}.log", folder / f"{name}.csv"
        model.write_candump(log, run)
        model.write_measurements(data, run)
        out[name] = (run, log, data)
    return out


def bank(delay: float | None):
    return make_bank(load_vehicle(model.VEHICLE_FILE), "paper", delay, sample_s=SAMPLE)


# -- a delay of 0 (or any small one) pairs every speed sample ------------------------------


@pytest.mark.acceptance
def test_delay_zero_pairs_whatever_order_the_two_frames_of_a_sample_come_in(cases) -> None:
    """Speed then pressure, or pressure then speed, with the same time stamps: the same
    estimate for every speed sample (before, speed-first left every sample unpaired)."""
    run = cases["low_emergency"][0]
    results = []
    for speed_first in (True, False):
        b = bank(0.0)
        b.set_mass(run.mass)
        made = []
        b.on_estimate = made.append
        for k, t in enumerate(run.t):
            for i in range(run.axles):
                if speed_first:
                    b.speed(i, t, run.omega[k, i])
                    b.pressure(i, t, run.pressure[k, i])
                else:
                    b.pressure(i, t, run.pressure[k, i])
                    b.speed(i, t, run.omega[k, i])
        b.finish()
        assert sum(b.paired) == run.axles * len(run.t) and not sum(b.gave_up)
        results.append([(e.axle, e.time, e.mu, e.stale) for e in made])
    assert len(results[0]) == run.axles * len(run.t)
    assert not any(stale for *_, stale in results[0])
    assert results[0] == results[1]


@pytest.mark.acceptance
@pytest.mark.parametrize("delay", [0.0, 0.005])
def test_replay_with_a_small_delay_estimates_every_sample(
    catalogue: Catalogue, cases, delay: float
) -> None:
    """The model's log, each pressure 0.1 ms after its speed: every speed sample gets a
    fresh estimate, as accurate as the CSV of the same run with delay 0."""
    run, log, data = cases["wet_emergency"]
    rows, receiver = replay_log(log, catalogue, bank(delay))
    assert receiver.rejected_total == 0 and receiver.accepted == receiver.received
    assert len(rows) == run.axles * (len(run.t) - 1)
    assert sum(r.valid for r in rows) > 0.95 * len(rows)
    offline = model.score(run, offline_csv(data, bank(0.0)))
    replayed = model.score(run, rows)
    assert replayed.shifted.p95 <= 1.25 * offline.shifted.p95


@pytest.mark.acceptance
def test_a_speed_waits_for_its_pressure_only_so_long(cases) -> None:
    """Pressures that never catch up (all speeds first): each speed is held after 0.1 s."""
    run = cases["high_emergency"][0]
    b = bank(0.0)
    n = 300
    for k in range(n):
        b.speed(0, run.t[k], run.omega[k, 0])
    for k in range(n):
        b.pressure(0, run.t[k], run.pressure[k, 0])
    b.finish()
    # the speeds of the last 0.1 s were still waiting when the pressures came
    assert (
        round(b.max_pressure_age / SAMPLE) <= b.paired[0] <= round(b.max_pressure_age / SAMPLE) + 1
    )
    assert b.gave_up[0] == n - b.paired[0]
    assert b.stats()["unpaired"][0] == b.gave_up[0]


@pytest.mark.acceptance
def test_a_log_out_of_time_order_says_how_many_samples_went_unpaired(tmp_path: Path, cases) -> None:
    """All speed frames first, then all pressure frames (each message in time order): the
    speeds gave up waiting, and the summary line says how many."""
    run = cases["high_emergency"][0]
    frames = model.frames(run)
    pressure_ids = {0x120 + i for i in range(4)}
    odd = [f for f in frames if f[1] not in pressure_ids] + [
        f for f in frames if f[1] in pressure_ids
    ]
    log = tmp_path / "odd.log"
    log.write_text("".join(f"({t:.6f}) vehicle {i:03X}#{d.hex()}\n" for t, i, d in odd))
    result = _cli(
        "replay",
        str(log),
        "--out",
        str(tmp_path / "e.csv"),
        "--pressure-delay",
        "0",
        "--vehicle",
        str(model.VEHICLE_FILE),
    )
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip().splitlines()[-1]
    unpaired = int(line.split(" speed samples unpaired")[0].rsplit(" ", 1)[-1])
    assert unpaired > 0.99 * run.axles * len(run.t)


@pytest.mark.acceptance
def test_a_delay_that_pairs_nothing_is_an_error_that_says_why(tmp_path: Path, cases) -> None:
    run, _, data = cases["high_emergency"]
    pressure_ids = {0x120 + i for i in range(4)}
    no_pressure = [f for f in model.frames(run) if f[1] not in pressure_ids]
    log = tmp_path / "speeds.log"
    log.write_text("".join(f"({t:.6f}) vehicle {i:03X}#{d.hex()}\n" for t, i, d in no_pressure))
    result = _cli(
        "replay",
        str(log),
        "--out",
        str(tmp_path / "e.csv"),
        "--pressure-delay",
        "0.2",
        "--vehicle",
        str(model.VEHICLE_FILE),
    )
    assert result.returncode == 2, result.stdout
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last == (
        f"error: {log}: no speed sample could be paired with a pressure received 0.200 s "
        "earlier: no pressure of axle 1 arrived"
    )
    # a CSV shorter than the delay
    short = tmp_path / "short.csv"
    short.write_text("".join(data.read_text().splitlines(True)[:401]))  # 1 s
    with pytest.raises(InputError, match=r"1\.500 s earlier.*shorter than the delay"):
        offline_csv(short, bank(1.5))


# -- auto: the true delay within one sample, or "not found" and what it uses instead --------


@pytest.fixture(scope="module")
def auto(catalogue: Catalogue, cases) -> dict[str, tuple]:
    """Per case, --pressure-delay auto two ways: replay (the whole log first) and online (as
    the node: the data as they come): (replay bank, replay rows, online bank)."""
    out = {}
    for name, (run, log, _) in cases.items():
        replayed = bank(None)
        rows, _ = replay_log(log, catalogue, replayed)
        online = bank(None)
        replay_frames(model.frames(run), catalogue, online)
        out[name] = (replayed, rows, online)
    return out


@pytest.mark.acceptance
@pytest.mark.parametrize("name", list(model.CASES))
def test_auto_finds_the_true_delay_on_the_independent_logs(cases, auto, name: str) -> None:
    """On the logs that slide hard the delay is found within a sample of 0, by replay and
    online; elsewhere it is found within a sample too, or it says it cannot tell and which
    value it uses instead."""
    run = cases[name][0]
    replayed, _, online = auto[name]
    for b in (replayed, online):
        found = b.delay_estimator.delay_s
        if name in ("low_emergency", "wet_emergency"):
            assert found is not None, b.alignment()
        if found is not None:
            assert abs(found) <= SAMPLE, b.alignment()
            assert b.delay_s == found and "found" in b.stats()["alignment"]
            assert b.delay_estimator.correlation < 0.0
        else:
            assert not run.case.sliding or name == "high_with_patch", b.alignment()
            assert "not found" in b.alignment() and "using 0.010 s" in b.alignment()
            assert b.delay_s == 0.010


@pytest.mark.acceptance
@pytest.mark.parametrize("name", [n for n, c in model.CASES.items() if c.sliding])
def test_auto_replay_is_as_accurate_as_the_true_delay(cases, auto, name: str) -> None:
    """On the sliding logs replay --pressure-delay auto is about as good as offline with the
    true delay (the issue measured 133-145 % against 10.9 % before)."""
    run, _, data = cases[name]
    offline = model.score(run, offline_csv(data, bank(0.0))).shifted.p95
    found = model.score(run, auto[name][1]).shifted.p95
    assert found <= 1.35 * offline, (found, offline)


@pytest.fixture(scope="module")
def bench_runs():
    """The bench's closed loop (C1, adaptive WSP compensating its loop delay, nominal
    noise) at 0, 50 and 100 ms of gateway latency, 40 s of it."""
    out = {}
    for latency in (0.0, 0.05, 0.1):
        loop = ClosedLoop(
            "C1",
            latency=latency,
            speed_noise=0.05,
            pressure_noise=3.0,
            wsp="adaptive",
            wsp_delay_compensation=True,
            seed=1,
        )
        out[latency] = (loop, loop.run(limit=40.0))
    return out


@pytest.mark.acceptance
@pytest.mark.parametrize("latency", [0.0, 0.05, 0.1])
def test_auto_still_finds_the_bench_delay(bench_runs, latency: float) -> None:
    """Online, as the node: the pressure a speed received at t pairs with was received
    2L + 10 ms before it."""
    loop, trace = bench_runs[latency]
    b = make_bank(loop.vehicle, "paper", None, sample_s=loop.sample_s)
    b.set_mass(loop.mass)
    for k, t in enumerate(trace.t):
        for i in range(loop.vehicle.axles):
            b.pressure(i, t, trace.pressure_rx[k][i])
        for i in range(loop.vehicle.axles):
            b.speed(i, t, trace.omega_rx[k][i])
    found = b.delay_estimator.delay_s
    assert found is not None, b.alignment()
    assert abs(found - (2 * latency + 0.010)) <= SAMPLE, b.alignment()


@pytest.mark.acceptance
def test_auto_says_when_it_cannot_tell(tmp_path: Path, cases) -> None:
    """No slide, the pressure held: the summary line says it has not found the delay and
    which value it uses instead (the bank's stats say the same to the node)."""
    _, log, data = cases["high_emergency"]
    out = tmp_path / "e.csv"
    vehicle = ["--vehicle", str(model.VEHICLE_FILE)]
    result = _cli("replay", str(log), "--out", str(out), *vehicle)
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip().splitlines()[-1]
    assert "pressure delay 0.010 s (auto: not found: " in line
    assert "using 0.010 s (the sensor window)" in line
    result = _cli(
        "offline", "--csv", str(data), "--out", str(out), "--pressure-delay", "auto", *vehicle
    )
    assert result.returncode == 0, result.stderr
    assert "auto: not found" in result.stdout


@pytest.mark.acceptance
def test_auto_says_what_it_found(tmp_path: Path, cases) -> None:
    _, log, _ = cases["low_emergency"]
    result = _cli(
        "replay", str(log), "--out", str(tmp_path / "e.csv"), "--vehicle", str(model.VEHICLE_FILE)
    )
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip().splitlines()[-1]
    assert "0 rejected" in line and "(auto: found 0.00" in line


# -- the delay estimator itself -------------------------------------------------------------


def _wheels_with_delay(delay: float, seed: int, respond: bool = True, seconds: float = 120.0):
    """Four wheels braked by cylinders that dump and refill every 0.7-1.3 s (first order,
    0.15 s); the brake force acts ``delay`` after the pressure is received; the adhesion
    force is smooth; speed noise 0.05 rad/s, pressure noise 3 kPa. Returns (t, axle, omega,
    pressure) every 10 ms, time-ordered."""
    rng = np.random.default_rng(seed)
    n, r, inertia, gain, dt = 4, 0.42, 140.0, 50.0, 0.001  # axles, m, kg m^2, N/kPa, s
    t = np.arange(round(seconds / dt)) * dt
    lag = round(delay / dt)
    out = []
    for i in range(n):
        edges = np.cumsum(rng.uniform(0.7, 1.3, int(seconds) + 2)) - rng.uniform(0.0, 0.7)
        target = np.where(np.searchsorted(edges, t) % 2 == 0, 300.0, 0.0)
        a = dt / 0.15
        pressure = lfilter([a], [1.0, a - 1.0], target)
        acting = np.concatenate([np.zeros(lag), pressure[: len(t) - lag]])
        force_mu = 9000.0 + 1000.0 * np.sin(0.3 * t + i)
        brake = gain * acting if respond else force_mu
        omega = 70.0 + np.cumsum(dt * r / inertia * (force_mu - brake))
        k = np.arange(0, len(t), 10)
        omega_m = omega[k] + rng.normal(0.0, 0.05, len(k))
        pressure_m = np.maximum(0.0, pressure[k] + rng.normal(0.0, 3.0, len(k)))
        out += [(t[j], i, w, p) for j, w, p in zip(k, omega_m, pressure_m, strict=True)]
    return sorted(out)


def _feed(samples, **options) -> DelayEstimator:
    estimator = DelayEstimator(0.42, 140.0, sample_s=SAMPLE, **options)
    for t, axle, omega, pressure in samples:
        estimator.add_pressure(axle, t, pressure)
        estimator.add_speed(axle, t, omega, 50.0)
    return estimator


@pytest.mark.parametrize("delay", [0.03, 0.15, 0.32])
def test_the_estimator_finds_a_delay_anywhere_in_its_range(delay: float) -> None:
    """Two minutes of four wheels, all of it in the window."""
    estimator = _feed(_wheels_with_delay(delay, seed=1), window_s=200.0)
    assert estimator.delay_s == pytest.approx(delay, abs=SAMPLE), estimator.status
    assert estimator.correlation < 0.0


def test_pressures_the_wheels_do_not_feel_give_no_delay() -> None:
    estimator = _feed(_wheels_with_delay(0.1, seed=2, respond=False), window_s=200.0)
    assert estimator.delay_s is None
    assert estimator.status.startswith("not found: "), estimator.status


def test_the_estimator_stays_small_when_a_stream_stops() -> None:
    """Speeds with no pressures (axle 1), pressures with no speeds (axle 2): bounded."""
    estimator = DelayEstimator(0.42, 140.0, sample_s=SAMPLE)
    for k in range(30000):
        estimator.add_speed(0, 0.01 * k, 100.0, 50.0)
        estimator.add_pressure(1, 0.01 * k, 100.0)
    sizes = [len(a.speed_t) + len(a.pressure_t) for a in estimator._axles.values()]
    assert max(sizes) < 3000


def test_samples_faster_than_the_first_buffers_hold_lose_nothing(monkeypatch) -> None:
    """Speeds and pressures every millisecond: the pressure histories (2.9 s of them) and
    the reference's periods (0.5 s) outgrow their first buffers, which double as they fill.
    Every estimate is the one of buffers big enough from the start."""
    vehicle = load_vehicle("emu_car")

    def run():
        b = make_bank(vehicle, "paper", 0.0, sample_s=0.001)
        made = []
        b.on_estimate = made.append
        for k in range(4000):
            t = 0.001 * k
            v = 30.0 - 0.8 * t
            for axle in range(vehicle.axles):
                b.pressure(axle, t, min(300.0, 400.0 * t))
                slide = 0.02 * (1.0 + np.sin(3.0 * t + axle)) if t > 1.0 else 0.0
                b.speed(axle, t, v * (1.0 - slide) / vehicle.wheel_radius_m)
        return made, b

    grown, b = run()
    assert b._times.shape[1] > pairing.HISTORY_ROWS  # they did grow
    assert b.available.times.shape[0] > available.HISTORY_ROWS
    for module, name in ((pairing, "HISTORY_ROWS"), (available, "HISTORY_ROWS")):
        monkeypatch.setattr(module, name, 16384)
    sized, big = run()
    assert big._times.shape[1] == 16384 and big.available.times.shape[0] == 16384
    assert len(grown) == 4 * 4000
    np.testing.assert_equal([tuple(e) for e in grown], [tuple(e) for e in sized])
