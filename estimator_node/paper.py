"""The seed paper's estimator (section 3): online parameter estimation of F_mu for one axle.

Wheelset equation (eq. 3), with u = (R / I) F_b known and the unknown F_mu treated as a
slowly varying parameter::

    d omega / dt = (R / I) F_mu - u

Filtering both sides with 1 / (s + lambda) (eqs. 19-20) removes the derivative of the
measured speed::

    y(t) = omega - lambda omega_f - omega(0) e^(-lambda t) + u_f  =  W(t) F_mu
    W(t) = (R / I) (1 - e^(-lambda t)) / lambda                     (eq. 22)

where ``omega_f`` and ``u_f`` are the filtered speed and brake input. F_mu is estimated by
least squares with a time-varying forgetting factor (eqs. 7-12, 24-25): minimise the
exponentially forgotten integral of the prediction error W F_hat - y (eq. 23).

Implementation choices (all documented defaults in :class:`PaperConfig`):

* **Exact discretisation** of the filter states over each sample interval h, with the input
  linear between samples (first-order hold): ``x+ = a x + g0 u0 + g1 (u1 - u0) / h`` with
  ``a = e^(-lambda h)``. Irregular intervals come from the frame time stamps; a gap longer
  than ``max_gap_s`` restarts the filters.
* **Normalisation.** W is of order R / (I lambda) ~ 1e-4 and the least-squares gain P of
  order 1e8 in SI units. We estimate in units where the regressor is w = W / W_inf =
  1 - e^(-lambda t) (dimensionless, -> 1) and y_n = y / W_inf is in newtons; P is then of
  order 0.1 and the arithmetic is well conditioned.
* **Forgetting law** (the time-varying factor of eqs. 7 and 24), two parts:

  - *error-driven*: the rate moves between ``beta_min`` and ``beta0`` with the smoothed
    squared prediction error e^2 (EWMA, weight 0.2) relative to the variance the speed
    noise alone would cause: ``beta = beta_min + (beta0 - beta_min) * clip((e^2 / s^2 - 1) /
    (ratio - 1), 0, 1)``. While the model predicts the wheel to within its noise (steady
    braking) the estimate averages over ~1/beta_min; when a slide makes the prediction fail
    it forgets within ~1/beta0 and follows (Fortescue-style variable forgetting);
  - *bounded gain* (Slotine & Li, Applied Nonlinear Control, section 8.7): the rate is
    further scaled by ``(1 - P / k0)``, so it falls as P grows and P never exceeds k0.

  The cost is an integral, so each sample is weighted by its interval (missing samples do
  not distort the weights). Discretely, for one sample::

      P^-1 <- e^(-beta h) P^-1 + rho w^2 ;  F_hat <- F_hat + P rho w (y_n - w F_hat)

  with rho = h / h_nominal.
* **Defaults**: lambda = 50 1/s, beta0 = 120 1/s, beta_min = 15 1/s, ratio 6, k0 = 1
  (normalised; the steady gain is ~0.1-0.6). Chosen by grid search (lambda 50-80, beta0
  60-120, beta_min none/5/15, ratio 3/6) on training runs of C1 and C2 with the bench's
  nominal impairment and a seed the tests do not use: the lowest C1 p95 that keeps the C2
  median well under 1 %. The Kalman baseline was tuned on the same runs (its q_F). Speed
  noise of 0.05 rad/s, differentiated, sets the floor for the bandwidth; the WSP's fast slide
  transients set its ceiling: the error-driven forgetting is what lets one setting serve both.

The update is one compiled kernel (:func:`paper_update`, ``bench.jit``) over flat state, which
the node and every replay call.

"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.jit import kernel
from estimator_node.causal import S_STARTED, S_T, CausalEstimator

# the kernel's state (NaN time: not started), after the time and start every causal
# estimator has first (estimator_node.causal)
S_OMEGA, S_U, S_OMEGA_F, S_U_F, S_E0, S_W, S_FORCE, S_GAIN, S_ERROR_VAR = range(2, 11)
S_SIZE = 11
# its parameters, in this order (slow forgetting NaN: always the fastest)
(
    P_LAMBDA,
    P_FORGETTING,
    P_SLOW,
    P_NOISE_VAR,
    P_RATIO,
    P_SMOOTHING,
    P_BOUND,
    P_NOMINAL,
    P_MAX_GAP,
    P_R_OVER_I,
    P_W_INF,
) = range(11)


@dataclass(frozen=True)
class PaperConfig:
    filter_bandwidth: float = 50.0  # lambda, 1/s
    forgetting: float = 120.0  # beta0, 1/s: the fastest forgetting
    slow_forgetting: float | None = 15.0  # beta_min, 1/s (None: always beta0)
    speed_sigma: float = 0.05  # rad/s, measurement noise: sets what a "large" error is
    error_ratio: float = 6.0  # smoothed squared error / noise variance for full beta0
    error_smoothing: float = 0.2  # EWMA weight of the squared prediction error
    gain_bound: float = 1.0  # k0, normalised
    nominal_interval_s: float = 0.010
    max_gap_s: float = 0.25
    settle_time_s: float = 0.3  # after a (re)start the estimate is not yet converged


@kernel
def paper_reset(s: np.ndarray, p: np.ndarray, t: float, omega: float, brake_force: float) -> None:
    """(Re)start the filters at a sample; the estimate is kept as the starting guess."""
    s[S_T] = t
    s[S_STARTED] = t
    s[S_OMEGA] = omega
    s[S_U] = p[P_R_OVER_I] * brake_force
    s[S_OMEGA_F] = 0.0
    s[S_U_F] = 0.0
    s[S_E0] = omega  # omega(0) e^(-lambda t)
    s[S_W] = 0.0  # normalised regressor 1 - e^(-lambda t)
    s[S_GAIN] = p[P_BOUND]


@kernel
def paper_update(s: np.ndarray, p: np.ndarray, t: float, omega: float, brake_force: float) -> float:
    """One sample into state ``s`` with parameters ``p``; returns F_hat (N)."""
    if math.isnan(s[S_T]):
        paper_reset(s, p, t, omega, brake_force)
        return s[S_FORCE]
    h = t - s[S_T]
    if h <= 0.0:
        return s[S_FORCE]  # repeated or out-of-order time stamp: nothing new
    if h > p[P_MAX_GAP]:
        paper_reset(s, p, t, omega, brake_force)
        return s[S_FORCE]
    lam = p[P_LAMBDA]
    a = math.exp(-lam * h)
    g0 = (1.0 - a) / lam
    g1 = (h / lam - g0 / lam) / h
    u = p[P_R_OVER_I] * brake_force
    omega_prev = s[S_OMEGA]
    u_prev = s[S_U]
    omega_f = a * s[S_OMEGA_F] + g0 * omega_prev + g1 * (omega - omega_prev)
    u_f = a * s[S_U_F] + g0 * u_prev + g1 * (u - u_prev)
    e0 = s[S_E0] * a
    w = a * s[S_W] + (1.0 - a)
    s[S_OMEGA_F] = omega_f
    s[S_U_F] = u_f
    s[S_E0] = e0
    s[S_W] = w
    s[S_OMEGA] = omega
    s[S_U] = u
    s[S_T] = t
    y = (omega - lam * omega_f - e0 + u_f) / p[P_W_INF]
    # least squares with a time-varying forgetting factor: fast while the prediction
    # error is well above the noise, slow while it is not; bounded gain on top
    force = s[S_FORCE]
    error = y - w * force
    gain = s[S_GAIN]
    beta = p[P_FORGETTING]
    if not math.isnan(p[P_SLOW]):
        k = p[P_SMOOTHING]
        error_var = (1.0 - k) * s[S_ERROR_VAR] + k * error * error
        s[S_ERROR_VAR] = error_var
        excess = (error_var / p[P_NOISE_VAR] - 1.0) / (p[P_RATIO] - 1.0)
        share = min(1.0, max(0.0, excess))
        beta = p[P_SLOW] + (p[P_FORGETTING] - p[P_SLOW]) * share
    beta *= max(0.0, 1.0 - gain / p[P_BOUND])
    rho = h / p[P_NOMINAL]
    p_inv = math.exp(-beta * h) / gain + rho * w * w
    gain = 1.0 / p_inv
    s[S_GAIN] = gain
    force += gain * rho * w * error
    s[S_FORCE] = force
    return force


@kernel
def paper_replay(s, p, settle_s, t, omega, brake_force, observable, q, mu, converged):
    """:func:`paper_update` over a recorded sequence of one axle's inputs (a NaN ``q`` marks
    a hold: the input went stale, nothing is updated): mu (F_hat / q) and converged per
    entry, as the estimator gives them sample by sample."""
    for k in range(t.shape[0]):
        if math.isnan(q[k]):
            continue
        force = paper_update(s, p, t[k], omega[k], brake_force[k])
        mu[k] = force / q[k]
        converged[k] = not math.isnan(s[S_T]) and t[k] - s[S_STARTED] >= settle_s
    return t.shape[0]


class ParameterEstimator(CausalEstimator):
    """One axle. Pure: feed samples (time, measured speed, brake force), read ``force``."""

    method = "paper"
    _update = staticmethod(paper_update)
    _replay = staticmethod(paper_replay)
    _force_slot = S_FORCE

    def __init__(self, config: PaperConfig, wheel_radius: float, inertia: float) -> None:
        self.config = config
        self.r_over_i = wheel_radius / inertia
        lam = config.filter_bandwidth
        self.w_inf = self.r_over_i / lam  # the regressor's final value W(inf), eq. 22
        # noise variance of y_n: white speed noise through s/(s + lambda), over W_inf
        noise_var = (config.speed_sigma / self.w_inf) ** 2
        slow = config.slow_forgetting
        self._p = np.array(
            [
                lam,
                config.forgetting,
                math.nan if slow is None else slow,
                noise_var,
                config.error_ratio,
                config.error_smoothing,
                config.gain_bound,
                config.nominal_interval_s,
                config.max_gap_s,
                self.r_over_i,
                self.w_inf,
            ]
        )
        self._s = np.zeros(S_SIZE)
        self._s[S_T] = math.nan
        self._s[S_GAIN] = config.gain_bound  # P, normalised
        self._s[S_ERROR_VAR] = noise_var
        self.observable = False

    @property
    def gain(self) -> float:
        """P, normalised."""
        return float(self._s[S_GAIN])

    def reset(self, t: float, omega: float, brake_force: float) -> None:
        """(Re)start the filters at a sample; the estimate is kept as the starting guess."""
        paper_reset(self._s, self._p, t, omega, brake_force)
