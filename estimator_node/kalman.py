"""The baseline: a linear Kalman filter on x = [omega, F_mu] with F_mu a random walk.

Same information as the paper's method (measured speed, brake force from the pressure, the
same R, I and Q): between samples h apart,

    omega+ = omega + h (R / I) (F_mu - F_b)      F_mu+ = F_mu + eta,  Var(eta) = q_F h

and the measurement is omega with variance sigma^2 (the injected speed noise plus the
sensor's quantisation). The process noise ``q_F`` sets the bandwidth, like lambda and beta0
do for the paper's method; both were tuned on the same training run to minimise the 95th
percentile of the percentage error (see the README). A small ``q_omega`` covers the model's
own error (the brake force it assumes is not exactly the one that acted).

Written out for the 2x2 case: a few dozen float operations per sample, no matrix library,
as one compiled kernel (:func:`kalman_update`, ``bench.jit``) over flat state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.jit import kernel
from estimator_node.causal import S_STARTED, S_T, CausalEstimator

# the kernel's state (NaN time: not started; P00, P01, P11 the covariance), after the
# time and start every causal estimator has first (estimator_node.causal)
S_OMEGA, S_FB, S_FORCE, S_P00, S_P01, S_P11 = range(2, 8)
S_SIZE = 8
# its parameters, in this order
# (the variances squared in Python, as the filter always has)
P_FORCE_NOISE, P_SPEED_NOISE, P_MEASUREMENT_VAR, P_INITIAL_VAR, P_MAX_GAP, P_R_OVER_I = range(6)


@dataclass(frozen=True)
class KalmanConfig:
    force_noise: float = 4.0e6  # q_F, N^2/s (random-walk intensity of F_mu)

    speed_noise: float = 1.0e-3  # q_omega, (rad/s)^2/s
    measurement_sigma: float = 0.05  # rad/s
    initial_force_sigma: float = 2.0e4  # N
    max_gap_s: float = 0.25
    settle_time_s: float = 0.3


@kernel
def kalman_reset(s: np.ndarray, p: np.ndarray, t: float, omega: float, brake_force: float) -> None:
    """(Re)start at a sample: the speed as measured, the force as it was, uncertain."""
    s[S_T] = t
    s[S_STARTED] = t
    s[S_OMEGA] = omega
    s[S_FB] = brake_force
    s[S_P00] = p[P_MEASUREMENT_VAR]
    s[S_P01] = 0.0
    s[S_P11] = p[P_INITIAL_VAR]


@kernel
def kalman_update(
    s: np.ndarray, p: np.ndarray, t: float, omega: float, brake_force: float
) -> float:
    """One sample into state ``s`` with parameters ``p``; returns F_hat (N)."""
    if math.isnan(s[S_T]):
        kalman_reset(s, p, t, omega, brake_force)
        return s[S_FORCE]
    h = t - s[S_T]
    if h <= 0.0:
        return s[S_FORCE]
    if h > p[P_MAX_GAP]:
        kalman_reset(s, p, t, omega, brake_force)
        return s[S_FORCE]
    k = h * p[P_R_OVER_I]
    # predict with the mean brake force of the interval (the paper's filter holds the
    # input linear between samples: same information)
    f_pred = s[S_FORCE]
    w_pred = s[S_OMEGA] + k * (f_pred - 0.5 * (s[S_FB] + brake_force))
    p00 = s[S_P00] + 2.0 * k * s[S_P01] + k * k * s[S_P11] + p[P_SPEED_NOISE] * h
    p01 = s[S_P01] + k * s[S_P11]
    p11 = s[S_P11] + p[P_FORCE_NOISE] * h
    # update with the measured speed
    innovation_var = p00 + p[P_MEASUREMENT_VAR]
    k0 = p00 / innovation_var
    k1 = p01 / innovation_var
    innovation = omega - w_pred
    s[S_OMEGA] = w_pred + k0 * innovation
    force = f_pred + k1 * innovation
    s[S_FORCE] = force
    s[S_P00] = (1.0 - k0) * p00
    s[S_P01] = (1.0 - k0) * p01
    s[S_P11] = p11 - k1 * p01
    s[S_T] = t
    s[S_FB] = brake_force
    return force


@kernel
def kalman_replay(s, p, settle_s, t, omega, brake_force, observable, q, mu, converged):
    """:func:`kalman_update` over a recorded sequence of one axle's inputs (a NaN ``q``
    marks a hold: nothing is updated): mu (F_hat / q) and converged per entry."""
    for k in range(t.shape[0]):
        if math.isnan(q[k]):
            continue
        force = kalman_update(s, p, t[k], omega[k], brake_force[k])
        mu[k] = force / q[k]
        converged[k] = not math.isnan(s[S_T]) and t[k] - s[S_STARTED] >= settle_s
    return t.shape[0]


class KalmanEstimator(CausalEstimator):
    """One axle. Pure: feed samples (time, measured speed, brake force), read ``force``."""

    method = "kalman"
    _update = staticmethod(kalman_update)
    _replay = staticmethod(kalman_replay)
    _force_slot = S_FORCE

    def __init__(self, config: KalmanConfig, wheel_radius: float, inertia: float) -> None:
        self.config = config
        self.r_over_i = wheel_radius / inertia
        self._p = np.array(
            [
                config.force_noise,
                config.speed_noise,
                config.measurement_sigma**2,
                config.initial_force_sigma**2,
                config.max_gap_s,
                self.r_over_i,
            ]
        )
        self._s = np.zeros(S_SIZE)
        self._s[S_T] = math.nan
        self.observable = False

    def reset(self, t: float, omega: float, brake_force: float) -> None:
        kalman_reset(self._s, self._p, t, omega, brake_force)
