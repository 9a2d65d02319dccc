"""The accuracy metric of design.md section 5, made exact. Pure numpy.

1. Truth and estimate, each stamped on one clock, are put on a common 10 ms grid (linear
   interpolation).
2. The lag between estimate and truth is the shift (0 to ``max_lag_s``, 0.5 s) that
   maximises their correlation over the braking phase, all axles pooled; the estimate is
   shifted back by it. When the truth barely changes (no slide) the correlation has no
   peak and the maximum lands on the edge of the search: then the configured latency is
   used instead, and the result says so.
3. Percentage error ``|mu_true - mu_hat| / mu_true * 100`` over the braking phase: from
   ``settle_s`` (2 s) after the brake application until the train is below 5 km/h, samples
   with ``mu_true >= 0.01``.
4. Median, p95 and max per axle and pooled, and the RMSE of mu, without and with the lag
   removed.

Every sample a method produced counts (the headline): those it flagged as not valid (the
force not observable, e.g. a wheel held at zero) too. Given the flags, the same statistics
over the valid samples alone follow, with the coverage: the share of the scored samples
(window, mu_true >= 0.01) that had a valid estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

#: the accuracy's time grid (s): every measure of the report resamples on it
GRID_S = 0.010
#: samples whose true adhesion is below this are not scored (relative error of ~0)
MIN_MU = 0.01


@dataclass(frozen=True)
class ErrorStats:
    median: float
    p95: float
    max: float
    rmse: float  # of mu itself, not a percentage
    samples: int

    @classmethod
    def of(cls, truth: np.ndarray, estimate: np.ndarray) -> ErrorStats:
        if truth.size == 0:
            nan = float("nan")
            return cls(nan, nan, nan, nan, 0)
        pct = np.abs(truth - estimate) / truth * 100.0
        return cls(
            median=float(np.median(pct)),
            p95=float(np.percentile(pct, 95)),
            max=float(np.max(pct)),
            rmse=float(np.sqrt(np.mean((truth - estimate) ** 2))),
            samples=int(truth.size),
        )


@dataclass(frozen=True)
class Accuracy:
    lag_s: float
    lag_source: str  # "cross-correlation", "configured" or "given"
    window_s: tuple[float, float]
    raw: ErrorStats  # lag not removed, all axles
    shifted: ErrorStats  # lag removed, all axles
    per_axle: tuple[ErrorStats, ...]  # lag removed
    valid_only: ErrorStats | None = None  # lag removed, the valid samples only
    coverage: float | None = None  # share of the scored samples with a valid estimate

    def as_dict(self) -> dict:
        return {
            "lag_s": self.lag_s,
            "lag_source": self.lag_source,
            "window_s": list(self.window_s),
            "raw": asdict(self.raw),
            "lag_removed": asdict(self.shifted),
            "per_axle": [asdict(a) for a in self.per_axle],
            "valid_only": asdict(self.valid_only) if self.valid_only is not None else None,
            "coverage": self.coverage,
        }


def braking_window(
    t_speed: np.ndarray,
    train_speed: np.ndarray,
    t_apply: float,
    settle_s: float = 2.0,
    stop_kmh: float = 5.0,
) -> tuple[float, float]:
    """From ``settle_s`` after the application until the train is first below ``stop_kmh``."""
    start = t_apply + settle_s
    below = np.nonzero((t_speed > start) & (train_speed < stop_kmh / 3.6))[0]
    end = float(t_speed[below[0]]) if below.size else float(t_speed[-1])
    return start, end


def _on_grid(t: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.interp(grid, t, y, left=np.nan, right=np.nan)


def estimate_lag(
    grid: np.ndarray,
    truth: Sequence[np.ndarray],
    estimate: Sequence[np.ndarray],
    max_lag_s: float = 1.0,
) -> float:
    """Shift (s) at which the estimate best correlates with the truth, axles pooled."""
    steps = round(max_lag_s / GRID_S)
    best_lag, best = 0, -np.inf
    for lag in range(steps + 1):
        num = den_t = den_e = 0.0
        for true, est in zip(truth, estimate, strict=True):
            a = true[: len(true) - lag] if lag else true
            b = est[lag:]
            ok = np.isfinite(a) & np.isfinite(b)
            if ok.sum() < 10:
                continue
            x, y = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
            num += float(np.dot(x, y))
            den_t += float(np.dot(x, x))
            den_e += float(np.dot(y, y))
        if den_t > 0 and den_e > 0:
            corr = num / np.sqrt(den_t * den_e)
            if corr > best:
                best, best_lag = corr, lag
    return best_lag * GRID_S


def accuracy(
    t_truth: np.ndarray,
    mu_truth: Sequence[np.ndarray],
    t_estimate: Sequence[np.ndarray],
    mu_estimate: Sequence[np.ndarray],
    window: tuple[float, float],
    lag_s: float | None = None,
    min_mu: float = MIN_MU,
    max_lag_s: float = 0.5,
    configured_lag_s: float | None = None,
    valid: Sequence[np.ndarray] | None = None,
) -> Accuracy:
    """The section 5 metric for one run. ``lag_s`` None: estimated by cross-correlation
    (``configured_lag_s`` when that finds no peak). ``valid``: per axle, the estimate's
    valid flag at each of its time stamps (adds the valid-only statistics and coverage)."""
    start, end = window
    grid = np.arange(start, end, GRID_S)
    truth = [_on_grid(t_truth, mu, grid) for mu in mu_truth]
    # estimates on a longer grid so that they can be shifted back by up to max_lag_s
    long_grid = np.arange(start, end + max_lag_s + GRID_S / 2, GRID_S)
    est_long = [_on_grid(t, mu, long_grid) for t, mu in zip(t_estimate, mu_estimate, strict=True)]
    source = "given"
    if lag_s is None:
        padded = [np.concatenate([tr, np.full(len(long_grid) - len(grid), np.nan)]) for tr in truth]
        lag_s = estimate_lag(long_grid, padded, est_long, max_lag_s)
        source = "cross-correlation"
        if lag_s >= max_lag_s - GRID_S / 2 and configured_lag_s is not None:
            lag_s, source = configured_lag_s, "configured"
    shift = round(lag_s / GRID_S)
    raw_t, raw_e, sh_t, sh_e, per_axle = [], [], [], [], []
    valid_t, valid_e, scored, covered = [], [], 0, 0
    for i, (true, est) in enumerate(zip(truth, est_long, strict=True)):
        unshifted = est[: len(grid)]
        shifted = est[shift : shift + len(grid)]
        keep = np.isfinite(true) & (true >= min_mu)
        ok_raw = keep & np.isfinite(unshifted)
        ok_sh = keep & np.isfinite(shifted)
        raw_t.append(true[ok_raw])
        raw_e.append(unshifted[ok_raw])
        sh_t.append(true[ok_sh])
        sh_e.append(shifted[ok_sh])
        per_axle.append(ErrorStats.of(true[ok_sh], shifted[ok_sh]))
        if valid is not None:
            flag = _on_grid(t_estimate[i], np.asarray(valid[i], dtype=float), long_grid)
            ok_valid = ok_sh & (flag[shift : shift + len(grid)] >= 1.0)  # valid on both sides
            valid_t.append(true[ok_valid])
            valid_e.append(shifted[ok_valid])
            scored += int(keep.sum())
            covered += int(ok_valid.sum())
    valid_only = coverage = None
    if valid is not None:
        valid_only = ErrorStats.of(_joined(valid_t), _joined(valid_e))
        coverage = covered / scored if scored else float("nan")
    return Accuracy(
        lag_s=lag_s,
        lag_source=source,
        window_s=(start, end),
        raw=ErrorStats.of(np.concatenate(raw_t), np.concatenate(raw_e)),
        shifted=ErrorStats.of(np.concatenate(sh_t), np.concatenate(sh_e)),
        per_axle=tuple(per_axle),
        valid_only=valid_only,
        coverage=coverage,
    )


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.array([])
