"""The plant's compiled kernel: physics steps, the speed sensors' tooth edges and the
ground-truth sums of a sensor window, as many steps as the caller asks in one call.

Everything is flat state (``plant.dynamics``' arrays, a sensor row per axle, a row of sums
per quantity), so the node adapter calls this once per tick, or once for many ticks when
nothing reaches the plant in between, and the result is the same either way (tested).
"""

from __future__ import annotations

import numpy as np

from bench.jit import kernel
from plant import sensor
from plant.dynamics import CREEP_FORCE, MIN_REFERENCE_SPEED, OMEGA, RADIUS, THETA, T, V, train_step

#: rows of the window sums: ``sums[ROW, axle]``
SUM_FORCE, SUM_CREEP, SUM_OMEGA = range(3)
SUM_ROWS = 3


@kernel
def advance(
    par: np.ndarray,
    zones: np.ndarray,
    st: np.ndarray,
    ax: np.ndarray,
    sens: np.ndarray,
    sums: np.ndarray,
    pressures: np.ndarray,
    pitch: float,
    resolution: float,
    steps: int,
) -> None:
    """``steps`` physics steps at constant cylinder pressures, each followed by the sensors'
    edges and the window sums of creep force, creep and wheel speed."""
    n = ax.shape[1]
    theta0 = np.empty(n)
    for _ in range(steps):
        t0 = st[T]
        for i in range(n):
            theta0[i] = ax[THETA, i]
        train_step(par, zones, st, ax, pressures)
        v = st[V]
        v_ref = v if v > MIN_REFERENCE_SPEED else MIN_REFERENCE_SPEED
        for i in range(n):
            sensor.advance(sens[i], pitch, resolution, t0, theta0[i], st[T], ax[THETA, i])
            sums[SUM_FORCE, i] += ax[CREEP_FORCE, i]
            sums[SUM_CREEP, i] += (v - ax[OMEGA, i] * ax[RADIUS, i]) / v_ref
            sums[SUM_OMEGA, i] += ax[OMEGA, i]


@kernel
def close_window(
    sens: np.ndarray,
    sums: np.ndarray,
    pitch: float,
    standstill_timeout: float,
    t: float,
    steps: int,
    normal_force: float,
    status_codes: np.ndarray,
    speed_rows: np.ndarray,
    speed_cols: np.ndarray,
    truth_rows: np.ndarray,
    truth_cols: np.ndarray,
) -> None:
    """The end of a sensor window of ``steps`` steps at ``t``: each axle's measured speed
    and its status code (``status_codes``: OK, NO_PULSE) into its row of ``speed_rows``
    (columns ``speed_cols``: Omega, SensorStatus), the window's mean adhesion, creep and
    wheel speed into ``truth_rows`` (columns ``truth_cols``: Mu, Creep, Omega); the sums
    start again. The rows are the messages' rows in their signal order (the encoder's)."""
    for i in range(sens.shape[0]):
        omega, ok = sensor.sample(sens[i], pitch, standstill_timeout, t)
        speed_rows[i, speed_cols[0]] = omega
        speed_rows[i, speed_cols[1]] = status_codes[0] if ok else status_codes[1]
        truth_rows[i, truth_cols[0]] = sums[SUM_FORCE, i] / (steps * normal_force)
        truth_rows[i, truth_cols[1]] = sums[SUM_CREEP, i] / steps
        truth_rows[i, truth_cols[2]] = sums[SUM_OMEGA, i] / steps
    sums[:, :] = 0.0
