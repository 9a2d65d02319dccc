"""Estimator accuracy on a closed-loop run (plant + brake unit cores, impaired crossing).

``run_condition`` plays a seed condition through :class:`ClosedLoop` with the bench's
nominal impairment and feeds what a vehicle-segment node receives to an estimator bank;
``score`` computes the accuracy metric of the report (docs/report.md).
"""

from __future__ import annotations

import numpy as np

from bench.analysis.metrics import Accuracy, accuracy, braking_window
from brake_unit_emulator.bcu import Mode
from estimator_node.bank import EstimatorBank
from estimator_node.node import assumptions_from_vehicle, make_estimator_factory

from .rig import ClosedLoop, Trace

CONDITIONS = {
    "C1": dict(mode=Mode.EMERGENCY),
    "C2": dict(mode=Mode.EMERGENCY),
    "C3": dict(mode=Mode.SERVICE, demand=100.0),
    "C4": dict(mode=Mode.EMERGENCY),
    "C5": dict(mode=Mode.EMERGENCY),
}


def run_condition(
    name: str,
    latency: float = 0.1,
    noise_scale: float = 1.0,
    seed: int = 1,
    compensate: bool = True,
    wsp: str = "adaptive",
) -> tuple[ClosedLoop, Trace]:
    """A seed condition with the bench's impairment and WSP (the default one unless
    ``wsp`` says otherwise); ``compensate``: the WSP compensates its loop delay, as the
    bench configures it."""
    loop = ClosedLoop(
        name,
        wsp=wsp,
        latency=latency,
        speed_noise=0.05 * noise_scale,
        pressure_noise=3.0 * noise_scale,
        seed=seed,
        wsp_delay_compensation=compensate,
        **CONDITIONS[name],
    )
    return loop, loop.run(stop_below=0.5)


def estimate(
    loop: ClosedLoop,
    trace: Trace,
    method: str = "paper",
    pressure_delay: float | None = 0.2,
    **overrides,
) -> list[np.ndarray]:
    """mu_hat per axle on the trace's sample times, from what the estimator receives; each
    estimate at the time it is of (a fixed-lag method's, its published lag earlier)."""
    assumptions = assumptions_from_vehicle(loop.vehicle, sample_s=loop.sample_s)
    bank = EstimatorBank(
        make_estimator_factory(method, assumptions, **overrides),
        assumptions,
        pressure_delay_s=pressure_delay,
    )
    bank.set_mass(loop.mass)
    n = loop.vehicle.axles
    out = [np.full(len(trace.t), np.nan) for _ in range(n)]
    for k, t in enumerate(trace.t):
        for i in range(n):
            bank.pressure(i, t, trace.pressure_rx[k][i])
        for i in range(n):
            omega = trace.omega_rx[k][i]
            if omega is None:
                continue
            est = bank.speed(i, t, omega)
            j = k - round(est.lag_s / loop.sample_s) if est is not None else -1
            if j >= 0:
                out[i][j] = est.mu
    return out


def score(
    loop: ClosedLoop, trace: Trace, mu_hat: list[np.ndarray], lag_s: float | None = None
) -> Accuracy:
    t = np.asarray(trace.t)
    truth = [np.asarray([m[i] for m in trace.mu]) for i in range(loop.vehicle.axles)]
    window = braking_window(t, np.asarray(trace.v), loop.brake_at)
    return accuracy(
        t, truth, [t] * len(mu_hat), mu_hat, window, lag_s=lag_s, configured_lag_s=loop.latency
    )
