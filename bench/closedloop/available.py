"""The available-adhesion estimate on a closed-loop run, scored against the plant's truth.

``run_condition`` (bench.closedloop.accuracy) plays a seed condition with the bench's nominal
impairment; here the estimator's side is rebuilt from what a vehicle-segment node receives:
the axle speeds ``omega_rx`` (100 ms late, 0.05 rad/s of noise), the paper method's mu_hat
(``estimate`` with the configured pressure delay 0.21 s), and the car's mass (from the brake
command). From those: the train-speed reference (:class:`SpeedReference`, its deceleration
from the mu_hat, its radius ratios learnt while no brake acts), each axle's creep against
it, and one :class:`AvailableAdhesion` per axle. Nothing of the plant's truth goes in.

Scoring: percentage error |avail_true - avail_hat| / avail_true over the braking window
(``bench.analysis.metrics.braking_window``) on the samples where the estimate is valid,
with the estimate shifted back by the lag of the estimator's inputs (the lag the mu accuracy
metric finds by cross-correlation for the same run's mu_hat: gateway latency plus the
estimator's filter). Coverage: share of the window's samples with a valid estimate, all of
the window and from the axle's first valid sample on.

Tuning was done on seeds 31-34 only (TRAINING_SEEDS); tests use other seeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np

from bench.analysis.metrics import braking_window
from brake_unit_emulator.bcu import Mode
from estimator_node.available import AvailableAdhesion, AvailableConfig, SpeedLaw
from estimator_node.reference import SpeedReference
from plant.polach import CONDITIONS, PolachParams, peak_adhesion

from .accuracy import CONDITIONS as CONDITIONS_RUN
from .accuracy import estimate, run_condition, score
from .rig import ClosedLoop, Trace

GRAVITY = 9.81
TRAINING_SEEDS = (31, 32, 33, 34)
PRESSURE_DELAY = 0.21  # 2 x 100 ms gateway + 10 ms sensor window, as the accuracy tests
#: a sample counts as free rolling when no cylinder was above the application threshold for
#: this long before it (the speeds arrive one gateway latency late, the pressure acts one
#: latency after the unit sets it)
FREE_ROLLING_S = 0.4
#: samples by which the paper method's mu_hat lags the creep computed from the same speeds:
#: its filter (the mu accuracy metric finds 0.14 s against the truth, 0.10 s of which is the
#: gateway). Pairing them at the same sample instead lets a change of adhesion zone look
#: like a slide (the adhesion and the creep then move in the same sample).
PAIR_DELAY = 4


@dataclass
class Tracked:
    """Per-sample outputs on the trace's times; per-axle arrays, NaN where invalid."""

    reference: np.ndarray  # m/s
    creep: list[np.ndarray]
    available: list[np.ndarray]  # NaN where not valid
    held: list[np.ndarray]  # the estimate whether valid or not (NaN before any slide)
    slides: list[int]
    cost_us: float  # mean wall time of one axle's AvailableAdhesion.update


@dataclass(frozen=True)
class AvailableScore:
    median: float  # percent, valid samples in the window, lag removed
    p95: float
    max: float
    samples: int
    coverage: float  # valid share of the window
    coverage_after_first: float  # valid share of the window from each axle's first valid
    first_valid_s: float | None  # earliest first valid, s after the brake application
    lag_s: float
    slides: list[int]
    reference_error_ms: dict  # v_ref - v (m/s, lag removed): mean, p5, p95
    cost_us: float  # mean wall time of one axle's update

    def as_dict(self) -> dict:
        return asdict(self)


#: Speeds (m/s) of the speed law's table: dense where the law bends (walking pace).
LAW_SPEEDS = (
    0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.5, 15.0, 20.0, 25.0, 30.0,
    35.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0,
)  # fmt: skip


def polach_speed_law(
    stiffness: float,
    normal_force: float,
    contacts: int = 2,
    conditions: Iterable[PolachParams] | None = None,
    speeds: Iterable[float] = LAW_SPEEDS,
) -> SpeedLaw:
    """The peak-versus-speed law of Polach's model for this contact (``stiffness``: (1/4) G
    pi a b c11 of the vehicle file) and axle load, the geometric mean over ``conditions``
    (default: the four published sets of :data:`plant.polach.CONDITIONS`) of each set's
    peak relative to its value at standstill. Some 0.1 s of work: build it once per load."""
    sets = list(CONDITIONS.values() if conditions is None else conditions)
    speeds = list(speeds)
    log_sum = [0.0] * len(speeds)
    for p in sets:
        peaks = [peak_adhesion(p, v, normal_force, stiffness, contacts)[0] for v in speeds]
        for k, mu in enumerate(peaks):
            log_sum[k] += math.log(mu / peaks[0])
    return SpeedLaw(speeds, [math.exp(s / len(sets)) for s in log_sum])


def speed_law_for(loop: ClosedLoop, law: str = "flat") -> Callable[[float], float]:
    """``flat``: none (the estimator's default); ``polach``: the law of the four published
    sets for the vehicle's contact; a set's name: that set's law alone."""
    vehicle = loop.vehicle
    if law == "flat":
        return SpeedLaw.flat()
    q = vehicle.axle_load(loop.mass)
    contact = vehicle.contact
    sets = None if law == "polach" else [CONDITIONS[law]]
    return polach_speed_law(contact.stiffness, q, contact.contacts_per_wheelset, sets)


def mu_inputs(
    loop: ClosedLoop, trace: Trace, source: str = "paper", seed: int = 0
) -> list[np.ndarray]:
    """mu_hat per axle as the estimator has it: ``paper`` (the estimator's own), or
    ``truth``: the plant's mu one gateway latency late plus 2 % noise (a sanity check of the
    method without the estimator's errors)."""
    if source == "paper":
        return estimate(loop, trace, "paper", pressure_delay=PRESSURE_DELAY)
    if source != "truth":
        raise ValueError(f"unknown mu source {source!r}")
    rng = np.random.default_rng(seed)
    mu = np.asarray(trace.mu, dtype=float)
    shift = round(loop.latency / loop.sample_s)
    late = np.vstack([np.full((shift, mu.shape[1]), np.nan), mu[: len(mu) - shift]])
    return [late[:, i] * (1.0 + 0.02 * rng.standard_normal(len(late))) for i in range(mu.shape[1])]


def track(
    loop: ClosedLoop,
    trace: Trace,
    mu_hat: list[np.ndarray],
    config: AvailableConfig | None = None,
    law: str = "flat",
    pair_delay: int = PAIR_DELAY,
    decel_from_mu: bool = True,
) -> Tracked:
    """Reference, creep and available adhesion per sample, from the estimator's inputs.
    ``pair_delay``: samples by which mu_hat is taken as lagging the creep."""
    import time

    vehicle = loop.vehicle
    n = vehicle.axles
    threshold = vehicle.brake.application_threshold_kpa
    ref = SpeedReference(vehicle.wheel_radius_m, n)
    speed_law = speed_law_for(loop, law)
    estimators = [AvailableAdhesion(config, speed_law) for _ in range(n)]
    samples = len(trace.t)
    v_ref = np.full(samples, np.nan)
    creep = [np.full(samples, np.nan) for _ in range(n)]
    available = [np.full(samples, np.nan) for _ in range(n)]
    held = [np.full(samples, np.nan) for _ in range(n)]
    mass = trace.mass_rx[0] if trace.mass_rx else loop.mass
    last_applied = -math.inf
    cost = 0.0
    calls = 0
    for k, t in enumerate(trace.t):
        if max(trace.pressure_rx[k]) > threshold:
            last_applied = t
        mus = [m[k] for m in mu_hat]
        decel = None
        finite = [m for m in mus if math.isfinite(m)]
        if decel_from_mu and finite and ref.speed is not None:
            resistance = vehicle.resistance.force(mass, ref.speed) / mass
            decel = GRAVITY * sum(finite) / len(finite) + resistance
        free = t - last_applied > FREE_ROLLING_S
        v_ref[k] = ref.update(t, trace.omega_rx[k], free_rolling=free, decel=decel)
        for i in range(n):
            creep[i][k] = c = ref.creep(i)
            if c is None:
                creep[i][k] = math.nan
        j = k - pair_delay
        for i in range(n):
            c = creep[i][j] if j >= 0 else math.nan
            speed = v_ref[j] if j >= 0 else math.nan
            mu = mu_hat[i][k]
            start = time.perf_counter()
            value, valid = estimators[i].update(
                t,
                None if math.isnan(speed) else float(speed),
                None if math.isnan(c) else float(c),
                float(mu),
                math.isfinite(mu),
            )
            cost += time.perf_counter() - start
            calls += 1
            held[i][k] = value
            if valid:
                available[i][k] = value
    return Tracked(
        v_ref, creep, available, held, [e.slides for e in estimators], 1e6 * cost / calls
    )


def score_available(
    loop: ClosedLoop, trace: Trace, tracked: Tracked, lag_s: float
) -> AvailableScore:
    """The percentage error of the valid estimates and the coverage (module docstring)."""
    t = np.asarray(trace.t)
    truth = np.asarray(trace.available, dtype=float)
    start, end = braking_window(t, np.asarray(trace.v), loop.brake_at)
    shift = round(lag_s / loop.sample_s)
    inside = (t >= start) & (t <= end)
    idx = np.nonzero(inside)[0]
    idx = idx[idx + shift < len(t)]
    errors, covered, after, firsts = [], 0, [], []
    for est in tracked.available:
        e = est[idx + shift]  # the estimate that stands for the truth at idx
        ok = np.isfinite(e)
        covered += int(ok.sum())
        if ok.any():
            first = int(np.argmax(ok))
            firsts.append(float(t[idx[first]]))
            after.append(float(ok[first:].mean()))
        errors.append(np.abs(truth[idx][ok] - e[ok]) / truth[idx][ok] * 100.0)
    pct = np.concatenate(errors)
    v = np.asarray(trace.v)
    v_err = tracked.reference[idx + shift] - v[idx + shift - round(loop.latency / loop.sample_s)]
    nan = float("nan")
    t_apply = trace.t_apply if trace.t_apply is not None else loop.brake_at
    return AvailableScore(
        median=float(np.median(pct)) if pct.size else nan,
        p95=float(np.percentile(pct, 95)) if pct.size else nan,
        max=float(np.max(pct)) if pct.size else nan,
        samples=int(pct.size),
        coverage=covered / (len(idx) * len(tracked.available)),
        coverage_after_first=float(np.mean(after)) if after else 0.0,
        first_valid_s=min(firsts) - t_apply if firsts else None,
        lag_s=lag_s,
        slides=list(tracked.slides),
        reference_error_ms={
            "mean": float(np.mean(v_err)),
            "p5": float(np.percentile(v_err, 5)),
            "p95": float(np.percentile(v_err, 95)),
        },
        cost_us=tracked.cost_us,
    )


def play(name: str, seed: int, wsp: str = "adaptive") -> tuple[ClosedLoop, Trace]:
    """A seed condition (bench.closedloop.accuracy.run_condition), or another scenario braked
    in emergency with the same impairment (``adhesion_drop``)."""
    if name in CONDITIONS_RUN:
        return run_condition(name, seed=seed, wsp=wsp)
    loop = ClosedLoop(
        name,
        wsp=wsp,
        latency=0.1,
        speed_noise=0.05,
        pressure_noise=3.0,
        seed=seed,
        wsp_delay_compensation=True,
        mode=Mode.EMERGENCY,
    )
    return loop, loop.run(stop_below=0.5)


def evaluate(
    name: str,
    seed: int,
    wsp: str = "adaptive",
    source: str = "paper",
    config: AvailableConfig | None = None,
    law: str = "flat",
) -> AvailableScore:
    """One condition and seed, end to end."""
    loop, trace = play(name, seed, wsp)
    return evaluate_trace(loop, trace, source, config, law)


def evaluate_trace(
    loop: ClosedLoop,
    trace: Trace,
    source: str = "paper",
    config: AvailableConfig | None = None,
    law: str = "flat",
) -> AvailableScore:
    """The available-adhesion score of a run already played."""
    mu_hat = mu_inputs(loop, trace, source)
    lag = score(loop, trace, mu_hat).lag_s
    return score_available(loop, trace, track(loop, trace, mu_hat, config, law), lag)
