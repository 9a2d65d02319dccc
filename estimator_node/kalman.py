"""The baseline: a linear Kalman filter on x = [omega, F_mu] with F_mu a random walk.

Same information as the paper's method (measured speed, brake force from the pressure, the
same R, I and Q): between samples h apart,

    omega+ = omega + h (R / I) (F_mu - F_b)      F_mu+ = F_mu + eta,  Var(eta) = q_F h

and the measurement is omega with variance sigma^2 (the injected speed noise plus the
sensor's quantisation). The process noise ``q_F`` sets the bandwidth, like lambda and beta0
do for the paper's method; both were tuned on the same training run to minimise the 95th
percentile of the percentage error (see the README). A small ``q_omega`` covers the model's
own error (the brake force it assumes is not exactly the one that acted).

Written out for the 2x2 case: a few dozen float operations per sample, no matrix library.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KalmanConfig:
    force_noise: float = 4.0e6  # q_F, N^2/s (random-walk intensity of F_mu)

    speed_noise: float = 1.0e-3  # q_omega, (rad/s)^2/s
    measurement_sigma: float = 0.05  # rad/s
    initial_force_sigma: float = 2.0e4  # N
    max_gap_s: float = 0.25
    settle_time_s: float = 0.3


class KalmanEstimator:
    """One axle. Pure: feed samples (time, measured speed, brake force), read ``force``."""

    method = "kalman"
    lag_s = 0.0  # causal: each estimate is of its own sample time
    #: how much older than its time the estimate is (its filter; measured on the bench:
    #: the metric finds 40 ms beyond the rig's): pairs it with the creep of that instant
    pairing_lag_s = 0.04

    def __init__(self, config: KalmanConfig, wheel_radius: float, inertia: float) -> None:
        self.config = config
        self.r_over_i = wheel_radius / inertia
        self.force = 0.0
        self._t: float | None = None
        self._started = 0.0
        self.observable = False

    @property
    def started(self) -> bool:
        return self._t is not None

    def converged(self, t: float) -> bool:
        return self._t is not None and t - self._started >= self.config.settle_time_s

    def reset(self, t: float, omega: float, brake_force: float) -> None:
        c = self.config
        self._t = t
        self._started = t
        self._omega = omega
        self._fb = brake_force
        r = c.measurement_sigma**2
        self._p = [r, 0.0, c.initial_force_sigma**2]  # P00, P01, P11

    def update(self, t: float, omega: float, brake_force: float, observable: bool = True) -> float:
        c = self.config
        self.observable = observable  # causal: the estimate rests on this sample
        if self._t is None:
            self.reset(t, omega, brake_force)
            return self.force
        h = t - self._t
        if h <= 0.0:
            return self.force
        if h > c.max_gap_s:
            self.reset(t, omega, brake_force)
            return self.force
        k = h * self.r_over_i
        # predict with the mean brake force of the interval (the paper's filter holds the
        # input linear between samples: same information)
        w_pred = self._omega + k * (self.force - 0.5 * (self._fb + brake_force))
        f_pred = self.force
        p00, p01, p11 = self._p
        p00, p01, p11 = (
            p00 + 2.0 * k * p01 + k * k * p11 + c.speed_noise * h,
            p01 + k * p11,
            p11 + c.force_noise * h,
        )
        # update with the measured speed
        s = p00 + c.measurement_sigma**2
        k0, k1 = p00 / s, p01 / s
        innovation = omega - w_pred
        self._omega = w_pred + k0 * innovation
        self.force = f_pred + k1 * innovation
        self._p = [(1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01]
        self._t = t
        self._fb = brake_force
        return self.force
