"""What the two causal estimators (the paper's and the Kalman baseline) share around their
compiled kernels: one axle's flat state ``_s`` and parameters ``_p``, its time and start in
the first two slots of ``_s``, updated sample by sample or replayed over a recorded
sequence. Each method brings its kernels (``_update``, ``_replay``), the slot of its force
estimate and its configuration (with ``settle_time_s``).

The two replay loops stay one kernel per method: numba does not cache a kernel that takes
another one as an argument, and a replay compiled at every process start would cost more
than it saves.
"""

from __future__ import annotations

import math

import numpy as np

# the first slots of every causal estimator's state (NaN time: not started)
S_T, S_STARTED = 0, 1


class CausalEstimator:
    """One axle. Pure: feed samples (time, measured speed, brake force), read ``force``."""

    method = ""
    lag_s = 0.0  # causal: each estimate is of its own sample time
    #: how much older than its time the estimate is (its filter; measured on the bench:
    #: the metric finds 40 ms beyond the rig's): pairs it with the creep of that instant
    pairing_lag_s = 0.04
    #: the method's kernels: ``_update(s, p, t, omega, brake_force) -> force`` and
    #: ``_replay(s, p, settle_s, t, omega, brake_force, observable, q, mu, converged)``
    _update = None
    _replay = None
    _force_slot = -1  # where ``_s`` holds the force estimate

    config: object
    r_over_i: float
    _s: np.ndarray
    _p: np.ndarray
    observable: bool

    @property
    def force(self) -> float:
        """F_hat, N."""
        return float(self._s[self._force_slot])

    @property
    def started(self) -> bool:
        return not math.isnan(self._s[S_T])

    def converged(self, t: float) -> bool:
        return self.started and t - self._s[S_STARTED] >= self.config.settle_time_s

    def update(self, t: float, omega: float, brake_force: float, observable: bool = True) -> float:
        """One sample; returns F_hat (N)."""
        self.observable = observable  # causal: the estimate rests on this sample
        return self._update(self._s, self._p, t, omega, brake_force)

    def replay(self, t, omega, brake_force, observable, q):
        """The estimator over a recorded sequence of inputs (a NaN ``q`` marks a hold):
        arrays of mu, converged and observable per entry, as :meth:`update` gives them."""
        mu = np.full(t.shape[0], math.nan)
        converged = np.zeros(t.shape[0], np.bool_)
        self._replay(
            self._s, self._p, self.config.settle_time_s, t, omega, brake_force, observable, q,
            mu, converged,
        )  # fmt: skip
        if t.shape[0]:
            self.observable = bool(observable[-1])
        return mu, converged, observable.copy()

    def warm(self) -> None:
        """Load the compiled update (an estimator of the same configuration, thrown away)."""
        spare = type(self)(self.config, 1.0, 1.0 / self.r_over_i)
        for k in range(2):
            spare.update(0.01 * k, 1.0, 0.0)
