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

"""

from __future__ import annotations

import math
from dataclasses import dataclass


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


class ParameterEstimator:
    """One axle. Pure: feed samples (time, measured speed, brake force), read ``force``."""

    method = "paper"
    lag_s = 0.0  # causal: each estimate is of its own sample time
    #: how much older than its time the estimate is (its filter; measured on the bench:
    #: the metric finds 40 ms beyond the rig's): pairs it with the creep of that instant
    pairing_lag_s = 0.04

    def __init__(self, config: PaperConfig, wheel_radius: float, inertia: float) -> None:
        self.config = config
        self.r_over_i = wheel_radius / inertia
        lam = config.filter_bandwidth
        self.w_inf = self.r_over_i / lam  # the regressor's final value W(inf), eq. 22
        self.force = 0.0  # F_hat, N
        self.gain = config.gain_bound  # P, normalised
        # noise variance of y_n: white speed noise through s/(s + lambda), over W_inf
        self._noise_var = (config.speed_sigma / self.w_inf) ** 2
        self._error_var = self._noise_var
        self._t: float | None = None
        self._started = 0.0
        self.observable = False

    @property
    def started(self) -> bool:
        return self._t is not None

    def converged(self, t: float) -> bool:
        return self._t is not None and t - self._started >= self.config.settle_time_s

    def reset(self, t: float, omega: float, brake_force: float) -> None:
        """(Re)start the filters at a sample; the estimate is kept as the starting guess."""
        self._t = t
        self._started = t
        self._omega = omega
        self._u = self.r_over_i * brake_force
        self._omega_f = 0.0
        self._u_f = 0.0
        self._e0 = omega  # omega(0) e^(-lambda t)
        self._w = 0.0  # normalised regressor 1 - e^(-lambda t)
        self.gain = self.config.gain_bound

    def update(self, t: float, omega: float, brake_force: float, observable: bool = True) -> float:
        """One sample; returns F_hat (N)."""
        c = self.config
        self.observable = observable  # causal: the estimate rests on this sample
        if self._t is None:
            self.reset(t, omega, brake_force)
            return self.force
        h = t - self._t
        if h <= 0.0:
            return self.force  # repeated or out-of-order time stamp: nothing new
        if h > c.max_gap_s:
            self.reset(t, omega, brake_force)
            return self.force
        lam = c.filter_bandwidth
        a = math.exp(-lam * h)
        g0 = (1.0 - a) / lam
        g1 = (h / lam - g0 / lam) / h
        u = self.r_over_i * brake_force
        self._omega_f = a * self._omega_f + g0 * self._omega + g1 * (omega - self._omega)
        self._u_f = a * self._u_f + g0 * self._u + g1 * (u - self._u)
        self._e0 *= a
        w = a * self._w + (1.0 - a)
        self._w = w
        self._omega, self._u, self._t = omega, u, t
        y = (omega - lam * self._omega_f - self._e0 + self._u_f) / self.w_inf
        # least squares with a time-varying forgetting factor: fast while the prediction
        # error is well above the noise, slow while it is not; bounded gain on top
        error = y - w * self.force
        p = self.gain
        beta = c.forgetting
        if c.slow_forgetting is not None:
            s = c.error_smoothing
            self._error_var = (1.0 - s) * self._error_var + s * error * error
            excess = (self._error_var / self._noise_var - 1.0) / (c.error_ratio - 1.0)
            share = min(1.0, max(0.0, excess))
            beta = c.slow_forgetting + (c.forgetting - c.slow_forgetting) * share
        beta *= max(0.0, 1.0 - p / c.gain_bound)
        rho = h / c.nominal_interval_s
        p_inv = math.exp(-beta * h) / p + rho * w * w
        p = 1.0 / p_inv
        self.gain = p
        self.force += p * rho * w * error
        return self.force
