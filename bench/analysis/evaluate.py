"""The numbers of a run: accuracy (design.md section 5) and what explains it.

* accuracy of the online estimate (the paper's method, from the vehicle segment) against
  the ground truth (plant segment), and of the Kalman baseline run offline on the very frames
  the estimator received (the recorded vehicle segment): the same information, honestly
  side by side;
* stopping distance from the brake command to standstill, WSP cycles per axle (vents),
  air consumed, and the WSP-test measures (bench.analysis.utilisation): adhesion
  utilisation per axle and for the car, the stop against the ideal adhesion-limited stop,
  the longest lock and the deepest slip;
* bus load per segment, measured from the logs, next to the load the DBC implies;
* the gateway's one-way latency, measured by matching each forwarded frame with its
  original on the other segment (same identifier and alive counter, nearest the configured
  latency), next to the configured latency;
* node health from their reports: lateness, overruns, rejected frames;
* faults: node failures and restarts, timeouts and what the nodes did about them
  (bench.analysis.faults).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bench.analysis.faults import faults
from bench.analysis.logs import RunData
from bench.analysis.metrics import GRID_S, Accuracy, accuracy, braking_window
from bench.analysis.utilisation import (
    deepest_slips,
    ideal_stopping_distance,
    longest_locks,
    utilisation,
)
from bench.codec import Catalogue
from bench.codec.busload import segment_load
from bench.jit import kernel
from bench.vehicle import load_vehicle
from estimator_node.bank import Follower
from estimator_node.fixed_lag import FixedLagConfig
from estimator_node.node import (
    METHODS,
    SPEED,
    bank_input,
    make_bank,
    make_estimator_factory,
    sensor_codes,
)
from estimator_node.replay import BankInputs, run_bank, supervise


def brake_application(run: RunData) -> float | None:
    """Time of the first brake command that is not a release."""
    command = run.series("vehicle", "BrakeCommand")
    if command is None:
        return None
    release = run.catalogue.code("BrakeCommand", "Mode", "RELEASE")
    applied = np.nonzero(command["Mode"] != release)[0]
    return float(command.t[applied[0]]) if applied.size else None


def truth(run: RunData) -> tuple[np.ndarray, list[np.ndarray]] | None:
    series = [run.series("plant", f"GroundTruthAxle{i + 1}") for i in range(run.axles)]
    if not series or any(s is None or len(s) < 10 for s in series):
        return None
    t = series[0].t
    return t, [np.interp(t, s.t, s["Mu"]) for s in series]


@dataclass(frozen=True)
class Estimates:
    """One method's estimates per axle, each on the time it is of (its speed sample's time
    minus the method's published lag: how a consumer on the bus aligns it)."""

    method: str
    times: list[np.ndarray]
    #: every estimate the method produced (NaN only before it converged or while its input
    #: was stale): the "all samples" of the headline
    mu: list[np.ndarray]
    valid: list[np.ndarray]  # as flagged: converged, inputs fresh, the force observable
    lag_s: float  # published


def method_name(catalogue: Catalogue, code: int) -> str:
    """The estimator method of an AdhesionEstimate.Method code (``FIXED_LAG``: fixed-lag)."""
    return catalogue.choices("AdhesionEstimate", "Method")(code).name.lower().replace("_", "-")


def online_estimates(run: RunData) -> Estimates | None:
    """What the estimator node sent on the vehicle segment (None: it sent nothing)."""
    series = [run.series("vehicle", f"AdhesionEstimate{i + 1}") for i in range(run.axles)]
    if any(s is None or len(s) == 0 for s in series):
        return None
    first = series[0].signals
    method = method_name(run.catalogue, int(first["Method"][0])) if "Method" in first else "paper"
    lag_s = float(first["Lag"][0]) / 1e3 if "Lag" in first else 0.0
    times, values, valid = [], [], []
    for s in series:
        valid_flag = s["Valid"] > 0
        produced = valid_flag
        if "Converged" in s.signals:
            produced = (s["Converged"] > 0) & (s["InputStale"] == 0)
        times.append(s.t - lag_s)
        values.append(np.where(produced, s["Mu"], np.nan))
        valid.append(valid_flag)
    return Estimates(method, times, values, valid, lag_s)


def supervised_vehicle_inputs(run: RunData, catalogue: Catalogue) -> BankInputs:
    """The recorded vehicle segment as the estimator's bank takes it (decoded once, replayed
    by any number of methods): the inputs of the frames the segment's decode accepted, of
    the messages the estimator receives, in the log's order. A receiver's verdicts on a
    message depend on that message's frames alone, so they are the estimator's own; only a
    log whose stamps go back within a message (which the estimator's receiver would skip)
    is supervised again frame by frame."""
    segment = run.segments["vehicle"]
    names = [
        *(f"{family}{i + 1}" for family in ("AxleSpeed", "BrakeCylinderPressure")
          for i in range(run.axles)),
        "BrakeCommand",
    ]  # fmt: skip
    monotonic = all(
        raw is None or bool(np.all(np.diff(raw[0]) >= 0.0))
        for raw in (segment.raw.get(name) for name in names)
    )
    series = [(name, segment.get(name)) for name in names]
    if not monotonic or any(s is not None and s.order is None for _, s in series):
        return BankInputs.of_frames(supervise(segment.items, catalogue, run.axles)[0])
    order, columns = [], []
    for name, s in series:
        if s is None:
            continue
        kind, axle, signal = bank_input(name)
        n = len(s.t)
        status = s.signals["SensorStatus"] if kind == SPEED else np.zeros(n)
        order.append(s.order)
        columns.append((np.full(n, kind), np.full(n, axle), s.t, s.signals[signal], status))
    if not columns:
        return BankInputs.of_rows([])
    placed = np.argsort(np.concatenate(order), kind="stable")
    kind, axle, t, value, status = (
        np.concatenate(parts)[placed] for parts in zip(*columns, strict=True)
    )
    return BankInputs(
        kind.astype(np.int64),
        axle.astype(np.int64),
        t.astype(np.float64),
        value.astype(np.float64),
        status.astype(np.int64),
    )


def replayed_estimates(
    run: RunData,
    catalogue: Catalogue,
    method: str,
    pressure_delay: float | None,
    inputs: BankInputs | None = None,
    **overrides: float,
) -> Estimates:
    """``method`` run offline on the recorded vehicle segment: the frames the estimator
    received, so the same information as the online one (``inputs``: already supervised)."""
    return replay_methods(run, catalogue, [(method, overrides)], pressure_delay, inputs)[0]


def replay_methods(
    run: RunData,
    catalogue: Catalogue,
    methods: Sequence[tuple[str, dict[str, float]]],
    pressure_delay: float | None,
    inputs: BankInputs | None = None,
) -> list[Estimates]:
    """Each (method, overrides) of ``methods`` replayed on the recorded vehicle segment, all
    on one pairing of the inputs (a bank and its followers: the same inputs as separate
    replays, value for value). Only the adhesion in use: the available adhesion scored is
    the node's own. The bank only pairs: every method follows it, each run compiled over
    the paired inputs afterwards."""
    scenario = run.manifest.get("scenario", {})
    vehicle = load_vehicle(scenario.get("vehicle", "emu_car"))
    radius = (scenario.get("estimator") or {}).get("wheel_radius_m")
    bank = make_bank(
        vehicle,
        None,
        pressure_delay,
        radius,
        available=False,
        sample_s=catalogue.period("AxleSpeed"),
    )
    for method, overrides in methods:
        bank.follow(make_estimator_factory(method, bank.assumptions, **overrides))
    if inputs is None:
        inputs = supervised_vehicle_inputs(run, catalogue)
    run_bank(inputs, bank, sensor_codes(catalogue))
    return [
        _followed(method, follower, run.axles)
        for (method, _), follower in zip(methods, bank.followers, strict=True)
    ]


def _followed(method: str, follower: Follower, axles: int) -> Estimates:
    """A follower's estimates as the bank's own rows would give them (not produced: NaN)."""
    times, values, valid = [], [], []
    for axle in range(axles):
        refers_to, mu, ok, produced = follower.estimates(axle)
        times.append(refers_to)
        values.append(np.where(produced, mu, np.nan))
        valid.append(ok)
    return Estimates(method, times, values, valid, follower.estimators[0].lag_s)


def stopping(run: RunData, t_apply: float | None) -> dict:
    train = run.series("plant", "GroundTruthTrain")
    if train is None or t_apply is None:
        return {}
    speed, distance = train["Speed"], train["Distance"]
    stopped = np.nonzero((train.t > t_apply) & (speed < 0.01))[0]
    v_apply = float(np.interp(t_apply, train.t, speed))
    x_apply = float(np.interp(t_apply, train.t, distance))
    out = {"speed_at_command_kmh": 3.6 * v_apply, "stopped": bool(stopped.size)}
    if stopped.size:
        out["stopping_distance_m"] = float(distance[stopped[0]]) - x_apply
        out["stopping_time_s"] = float(train.t[stopped[0]]) - t_apply
    else:
        out["distance_so_far_m"] = float(distance[-1]) - x_apply
    return out


def wsp_test(run: RunData, t_apply: float | None) -> dict | None:
    """The WSP-test measures of the run (bench.analysis.utilisation), or None without the
    ground truth they need (a run recorded before the plant published the available
    adhesion, or one that never braked)."""
    axles = [run.series("plant", f"GroundTruthAxle{i + 1}") for i in range(run.axles)]
    available = run.series("plant", "GroundTruthAvailable")
    train = run.series("plant", "GroundTruthTrain")
    command = run.series("vehicle", "BrakeCommand")
    if t_apply is None or available is None or train is None or any(a is None for a in axles):
        return None
    t = available.t
    speed = np.interp(t, train.t, train["Speed"])
    mu_used = [np.interp(t, a.t, a["Mu"]) for a in axles]
    mu_avail = [available[f"MuAvailable{i + 1}"] for i in range(run.axles)]
    window = braking_window(train.t, train["Speed"], t_apply)
    if window[1] <= window[0]:
        return None
    scenario = run.manifest.get("scenario", {})
    vehicle = load_vehicle(scenario.get("vehicle", "emu_car"))
    mass = float(np.median(command["CarMass"])) if command is not None else vehicle.mass_full_kg
    v_start = float(np.interp(t_apply, train.t, train["Speed"]))
    r = vehicle.resistance
    mu_mean = np.mean(mu_avail, axis=0)
    ideal = ideal_stopping_distance(speed, mu_mean, v_start, (r.a, r.b, r.c), mass)
    stop = stopping(run, t_apply).get("stopping_distance_m")
    return {
        "utilisation": utilisation(t, mu_used, mu_avail, window).as_dict(),
        "window_s": list(window),
        "ideal_stopping_distance_m": ideal,
        "stop_vs_ideal": stop / ideal if stop is not None and ideal > 0 else None,
        "longest_lock_s": longest_locks(t, [np.interp(t, a.t, a["Omega"]) for a in axles], speed),
        "deepest_slip_m_s": deepest_slips(
            t, [np.interp(t, a.t, a["Creep"]) for a in axles], speed, window
        ),
        "vents_per_axle": wsp_cycles(run),
    }


def wsp_cycles(run: RunData) -> list[int]:
    """Vents per axle: how often its anti-slip valve went to VENT."""
    vent = run.catalogue.code("BrakeCylinderPressure", "ValveState", "VENT")
    cycles = []
    for i in range(run.axles):
        s = run.series("vehicle", f"BrakeCylinderPressure{i + 1}")
        if s is None:
            cycles.append(0)
            continue
        venting = s["ValveState"] == vent
        cycles.append(int(np.count_nonzero(venting[1:] & ~venting[:-1]) + int(venting[0])))
    return cycles


def bus_load(run: RunData, catalogue: Catalogue) -> dict:
    out = {}
    for name, segment in run.segments.items():
        expected = segment_load(catalogue, name)
        measured = segment.dlc_bits / segment.span_s / expected.bitrate if segment.span_s else 0
        out[name] = {
            "frames": segment.frames,
            "frames_per_s": segment.frames / segment.span_s if segment.span_s else 0.0,
            "load_measured": measured,
            "load_dbc": expected.load,
            "rejected": segment.rejections,
        }
    return out


def gateway_latency(run: RunData, catalogue: Catalogue, configured: dict[str, float]) -> dict:
    """Median / p99 one-way latency per direction (each family's from its sender's segment
    to the one the gateway carries it to), frames matched by counter."""
    out = {}
    for family in ("AxleSpeed", "BrakeCylinderPressure"):
        first = catalogue[f"{family}1"]
        origin, target = first.origin, first.forwarded_to
        if target is None:
            continue
        latencies: list[float] = []
        expected = configured.get(family, 0.1)
        for i in range(run.axles):
            name = f"{family}{i + 1}"
            src, dst = run.segments[origin].raw.get(name), run.segments[target].raw.get(name)
            if src is None or dst is None:
                continue
            latencies.extend(_match(src, dst, expected))
        if latencies:
            lat = np.asarray(latencies)
            out[f"{origin}->{target}"] = {
                "configured_ms": 1e3 * expected,
                "median_ms": float(1e3 * np.median(lat)),
                "p99_ms": float(1e3 * np.percentile(lat, 99)),
                "matched_frames": int(lat.size),
            }
    return out


def _match(
    src: tuple[np.ndarray, np.ndarray],
    dst: tuple[np.ndarray, np.ndarray],
    expected: float,
    window: float = 0.07,
) -> list[float]:
    """The one-way latency of each destination frame: to the source frame of the same alive
    counter, sent at most ``window`` from ``expected`` before it, nearest to ``expected``."""
    latencies, n = _match_frames(
        np.asarray(src[0], float), np.asarray(src[1], np.int64),
        np.asarray(dst[0], float), np.asarray(dst[1], np.int64), expected, window,
    )  # fmt: skip
    return latencies[:n].tolist()


@kernel
def _match_frames(src_t, src_c, dst_t, dst_c, expected, window):
    out = np.empty(dst_t.shape[0])
    n = 0
    for k in range(dst_t.shape[0]):
        t = dst_t[k]
        lo = np.searchsorted(src_t, t - expected - window)
        hi = np.searchsorted(src_t, t - expected + window)
        best = -1
        distance = 0.0
        for j in range(lo, hi):
            if src_c[j] == dst_c[k] and src_t[j] <= t:
                d = abs(t - src_t[j] - expected)
                if best < 0 or d < distance:
                    best, distance = j, d
        if best >= 0:
            out[n] = t - src_t[best]
            n += 1
    return out, n


def node_health(run: RunData) -> dict:
    out = {}
    for name, report in run.nodes.items():
        host = report.get("host", {})
        rx = host.get("rx", {})
        out[name] = {
            "ticks": report.get("ticks"),
            "overruns": report.get("overruns"),
            "lateness_p99_ms": (report.get("lateness") or {}).get("p99_ms"),
            "rx_accepted": rx.get("accepted"),
            "rx_rejected": sum(
                v for k, v in rx.items() if k.startswith("rejected_") and "timeout" not in k
            ),
            "stopped_by": report.get("stopped_by"),
        }
    return out


#: The fixed-lag method's lags for the accuracy-against-lag figure, s
TRADEOFF_LAGS_S = (0.02, 0.05, 0.1, 0.15, 0.2)


@dataclass(frozen=True)
class MethodEstimates:
    """The estimates a run is judged on: per method (the node's own as it ran, the others
    replayed), and the fixed-lag method at the lags of the accuracy-against-lag figure."""

    online: str | None  # the method the estimator node ran
    methods: dict[str, Estimates]
    tradeoff: list[Estimates]


def estimate_methods(
    run: RunData,
    catalogue: Catalogue,
    methods: tuple[str, ...] = METHODS,
    tradeoff_lags_s: tuple[float, ...] = TRADEOFF_LAGS_S,
) -> MethodEstimates:
    """The node's estimate from the vehicle segment; every other method of ``methods`` and
    the fixed-lag method at each of ``tradeoff_lags_s`` replayed on the recorded frames."""
    delay = _estimator_delay(run)
    online = online_estimates(run)
    out: dict[str, Estimates] = {}
    replays: list[tuple[str, dict[str, float]]] = []
    for method in dict.fromkeys([*([online.method] if online else []), *methods]):
        if online is not None and method == online.method:
            out[method] = online
        else:
            replays.append((method, {}))
    named = len(replays)
    # the fixed-lag method already judged at its own lag (the node's, or the replay's
    # default) is not replayed again for the accuracy against lag
    if "fixed-lag" in out:
        judged_lag = out["fixed-lag"].lag_s
    elif ("fixed-lag", {}) in replays:
        judged_lag = FixedLagConfig().lag_s
    else:
        judged_lag = None
    for lag in tradeoff_lags_s:
        if lag != judged_lag:
            replays.append(("fixed-lag", {"lag_s": lag}))
    replayed = replay_methods(run, catalogue, replays, delay) if replays else []
    for estimates in replayed[:named]:
        out[estimates.method] = estimates
    tradeoff = replayed[named:]
    return MethodEstimates(online.method if online else None, out, tradeoff)


def evaluate(
    run: RunData,
    catalogue: Catalogue,
    methods: tuple[str, ...] = METHODS,
    tradeoff_lags_s: tuple[float, ...] = TRADEOFF_LAGS_S,
    estimates: MethodEstimates | None = None,
) -> dict:
    """Everything metrics.json holds. The accuracy of every method of ``methods``: the one
    the estimator node ran as it ran, the others replayed on the recorded vehicle segment;
    and of the fixed-lag method at each of ``tradeoff_lags_s`` (the accuracy against lag).
    ``estimates``: those of estimate_methods, if already made (the figures use them too)."""
    manifest = run.manifest
    gateway = manifest.get("gateway", {})
    speed_latency = gateway.get("latency_s", 0.1)
    t_apply = brake_application(run)
    result: dict = {
        "scenario": manifest.get("scenario", {}).get("name"),
        "transport": manifest.get("transport", {}).get("name"),
        "outcome": manifest.get("outcome"),
        "brake_command_s": t_apply,
        "stopping": stopping(run, t_apply),
        "wsp_cycles": wsp_cycles(run),
        "bus_load": bus_load(run, catalogue),
        "gateway_latency": gateway_latency(
            run, catalogue, {"AxleSpeed": speed_latency, "BrakeCylinderPressure": speed_latency}
        ),
        "nodes": node_health(run),
        "degraded": bool(manifest.get("degraded", False)),
        "faults": faults(run, speed_latency),
    }
    state = run.series("vehicle", "BrakeControlState")
    if state is not None and len(state):
        result["air_consumed_nl"] = float(state["AirConsumed"][-1])
    result["wsp"] = wsp_test(run, t_apply)
    if result["wsp"] is not None:
        result["wsp"]["air_consumed_nl"] = result.get("air_consumed_nl")
    gt = truth(run)
    train = run.series("plant", "GroundTruthTrain")
    if gt is None or train is None or t_apply is None:
        result["accuracy"] = None
        return result
    t_truth, mu_truth = gt
    window = braking_window(train.t, train["Speed"], t_apply)
    if window[1] <= window[0]:
        result["accuracy"] = None
        return result
    delay = _estimator_delay(run)

    def score(estimates: Estimates) -> Accuracy | None:
        if not all(len(t) > 10 for t in estimates.times):
            return None
        return accuracy(
            t_truth,
            mu_truth,
            estimates.times,
            estimates.mu,
            window,
            configured_lag_s=speed_latency,
            valid=estimates.valid,
        )

    if estimates is None:
        estimates = estimate_methods(run, catalogue, methods, tradeoff_lags_s)
    accuracies: dict[str, tuple[Accuracy, Estimates]] = {}
    for method, series in estimates.methods.items():
        acc = score(series)
        if acc is not None:
            accuracies[method] = (acc, series)
    tradeoff = [_tradeoff_point(m, a, e) for m, (a, e) in accuracies.items()]
    for series in estimates.tradeoff:
        acc = score(series)
        if acc is not None:
            tradeoff.append(_tradeoff_point(series.method, acc, series))
    result["accuracy"] = {
        method: {
            **acc.as_dict(),
            "published_lag_s": est.lag_s,
            "online": method == estimates.online,
        }
        for method, (acc, est) in accuracies.items()
    }
    result["lag_tradeoff"] = sorted(tradeoff, key=lambda p: (p["method"], p["published_lag_s"]))
    if estimates.online in accuracies:  # the node's re-convergence, at its lag
        acc, est = accuracies[estimates.online]
        result["faults"] = faults(run, acc.lag_s + est.lag_s)
        result["available"] = available_accuracy(run, window, acc.lag_s + est.lag_s)
    result["online_method"] = estimates.online
    result["accuracy_window_s"] = list(window)
    result["pressure_delay_s"] = delay
    return result


def available_accuracy(run: RunData, window: tuple[float, float], lag_s: float) -> dict | None:
    """The estimator's available adhesion (``AdhesionAvailableEstimate``, the node's own)
    against the plant's (``GroundTruthAvailable``): percentage error over the braking
    window from each axle's first valid estimate on, the estimate shifted back by ``lag_s``
    (the lag of the node's adhesion estimate behind the truth); coverage from the first
    valid on. None without the frames."""
    estimate = run.series("vehicle", "AdhesionAvailableEstimate")
    truth_series = run.series("plant", "GroundTruthAvailable")
    if estimate is None or truth_series is None or len(estimate) < 2:
        return None
    grid = np.arange(window[0], window[1], GRID_S)
    errors, covered, scored, first = [], 0, 0, []
    for i in range(run.axles):
        valid = np.interp(grid + lag_s, estimate.t, estimate[f"Valid{i + 1}"].astype(float))
        mu = np.interp(grid + lag_s, estimate.t, estimate[f"MuAvailable{i + 1}"])
        true = np.interp(grid, truth_series.t, truth_series[f"MuAvailable{i + 1}"])
        ok = valid >= 1.0
        if not ok.any():
            continue
        start = int(np.argmax(ok))
        first.append(float(grid[start]))
        ok, mu, true = ok[start:], mu[start:], true[start:]
        scored += ok.size
        covered += int(ok.sum())
        errors.append(np.abs(mu[ok] - true[ok]) / true[ok] * 100.0)
    if not errors:
        return {"valid": False, "why": "no slide showed the peak of the curve"}
    pct = np.concatenate(errors)
    return {
        "valid": True,
        "median": float(np.median(pct)),
        "p95": float(np.percentile(pct, 95)),
        "max": float(np.max(pct)),
        "samples": int(pct.size),
        "coverage_after_first": covered / scored,
        "axles_with_an_estimate": len(errors),
        "axles": run.axles,
        "first_valid_after_window_start_s": min(first) - window[0],
        "lag_s": lag_s,
    }


def _tradeoff_point(method: str, acc: Accuracy, estimates: Estimates) -> dict:
    """One point of the accuracy against lag: the lag behind the truth is the published one
    plus the one the metric found after the estimate was aligned by it."""
    return {
        "method": method,
        "published_lag_s": estimates.lag_s,
        "lag_behind_truth_s": estimates.lag_s + acc.lag_s,
        "median": acc.shifted.median,
        "p95": acc.shifted.p95,
        "coverage": acc.coverage,
    }


def _estimator_delay(run: RunData) -> float | None:
    report = run.nodes.get("estimator", {})
    stats = report.get("host", {}).get("node_stats", {})
    return stats.get("pressure_delay_s")
