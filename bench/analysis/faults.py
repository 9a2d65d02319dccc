"""What went wrong in a run, and how the bench coped: node failures and restarts (from the
manifest), input timeouts and fail-safe reactions (from the node reports), degraded
heartbeats (from the logs), and how long the estimator took to be right again after a
restart.
"""

from __future__ import annotations

import numpy as np

from bench.analysis.logs import RunData

#: The estimator counts as re-converged once, on every axle, the median of its percentage
#: error over the next 0.5 s is within 5 % (lag removed): the section 5 bound, on the median
#: (the p95 of a whole C1 run is above 5 % even without a restart: WSP transients).
CONVERGED_PCT = 5.0
CONVERGED_SPAN_S = 0.5

#: Node-report counters that say an input was lost and what the node did about it.
REACTIONS = {
    "brake_unit": ("failsafe_events", "command_invalid_events", "speed_invalid_events"),
    "estimator": ("held_events",),
    "plant": ("pressure_hold_events",),
}
STATUS = {
    "Plant": ("plant", "PlantStatus"),
    "BrakeUnit": ("vehicle", "BrakeUnitStatus"),
    "Estimator": ("vehicle", "EstimatorStatus"),
    "Gateway": ("vehicle", "GatewayStatus"),
    "Driver": ("vehicle", "DriverStatus"),
}


def faults(run: RunData, lag_s: float) -> dict:
    """The faults section of metrics.json."""
    manifest = run.manifest
    events = [dict(e) for e in manifest.get("events", [])]
    for event in events:
        if event.get("node") == "estimator" and event.get("action") == "restart":
            event.update(estimator_reconvergence(run, event, lag_s))
    return {
        "degraded": bool(manifest.get("degraded", False)),
        "on_node_failure": manifest.get("on_node_failure"),
        "events": events,
        "restarts": manifest.get("restarts", {}),
        "timeouts": {
            name: (report.get("host", {}).get("rx") or {}).get("rejected_timeout", 0)
            for name, report in run.nodes.items()
        },
        "reactions": {
            name: {
                key: (run.nodes.get(name, {}).get("host", {}).get("node_stats") or {}).get(key)
                for key in keys
            }
            for name, keys in REACTIONS.items()
            if name in run.nodes
        },
        "degraded_heartbeat_s": degraded_time(run),
    }


def degraded_time(run: RunData) -> dict[str, float]:
    """Seconds each node reported DEGRADED or FAULT in its heartbeat."""
    out = {}
    for node, (segment, message) in STATUS.items():
        s = run.series(segment, message)
        if s is None or len(s) < 2:
            continue
        state = run.catalogue.choices(message, "State")
        bad = np.isin(s["State"], (state.DEGRADED, state.FAULT))
        gaps = np.diff(s.t)
        out[node] = round(float(np.sum(gaps[bad[:-1]])), 3)
    return out


def estimator_reconvergence(run: RunData, event: dict, lag_s: float) -> dict:
    """When the restarted estimator sent again, and when it was right again (s after its
    first frame), from the logs."""
    died = event.get("detected_epoch")
    if died is None:
        return {"reconverged_after_s": None, "why": "no time of detection"}
    truth = [run.series("plant", f"GroundTruthAxle{i + 1}") for i in range(run.axles)]
    estimates = [run.series("vehicle", f"AdhesionEstimate{i + 1}") for i in range(run.axles)]
    if any(s is None for s in (*truth, *estimates)):
        return {"reconverged_after_s": None, "why": "no estimates or ground truth"}
    first = [s.t[s.t > died] for s in estimates]
    if any(len(f) == 0 for f in first):
        return {"reconverged_after_s": None, "why": "no estimate after the restart"}
    back = float(min(f[0] for f in first))
    per_axle = []
    for true, est in zip(truth, estimates, strict=True):
        after = est.t > back
        t = est.t[after]
        mu = np.where(est["Valid"][after] > 0, est["Mu"][after], np.nan)
        ref = np.interp(t - lag_s, true.t, true["Mu"])
        pct = np.abs(mu - ref) / np.maximum(ref, 0.01) * 100.0  # NaN while not Valid
        per_axle.append(_first_converged(t, pct))
    if any(p is None for p in per_axle):
        return {"back_epoch": back, "reconverged_after_s": None, "why": "never re-converged"}
    converged = max(per_axle)
    return {
        "back_epoch": back,
        "first_estimate_after_detection_s": round(back - died, 3),
        "reconverged_after_s": round(converged - back, 3),
        "reconverged_per_axle_s": [round(p - back, 3) for p in per_axle],
    }


def _first_converged(t: np.ndarray, pct: np.ndarray) -> float | None:
    """First time from which the median error over the next span is within the bound (an
    estimate not yet Valid counts as wrong)."""
    wrong = np.where(np.isfinite(pct), pct, np.inf)
    ends = np.searchsorted(t, t + CONVERGED_SPAN_S)  # each span's end, exclusive
    for k in range(len(t)):
        if t[-1] < t[k] + CONVERGED_SPAN_S:
            return None
        if np.isfinite(wrong[k]) and np.median(wrong[k : ends[k]]) <= CONVERGED_PCT:
            return float(t[k])
    return None
