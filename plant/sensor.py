"""Toothed-wheel axle speed sensor: speed from the timing of whole teeth.

A wheel with N teeth gives an edge every 2 pi / N rad. The electronics time-stamp edges with
a clock of finite resolution and, every window, report

    omega = k (2 pi / N) / (t_last - t_ref)

where k edges arrived in the window, t_last is the last of them and t_ref the last edge
before the window. This is how real axle-speed units avoid the coarse quantisation of plain
pulse counting (at 165 rad/s, 10 ms and 100 teeth, counting alone would quantise by 6 rad/s;
timing quantises by about 1e-4 relative). When no edge arrives in a window the speed is
bounded by one tooth over the time since the last edge (status ``NO_PULSE``), and after a
standstill timeout it is zero.
"""

from __future__ import annotations

import enum
import math
import random

import numpy as np

from bench.jit import kernel


class SensorStatus(enum.Enum):
    """What a window's speed is worth (on the bus: the SensorStatus VAL_ entry of its name)."""

    OK = enum.auto()
    NO_PULSE = enum.auto()  # no edge in the window: the speed is an upper bound


#: a sensor's state, one float64 row: the last tooth edge passed (NaN: none yet), the last
#: edge before the window, the first and last edge in it (NaN: none), edges in the window,
#: and the last speed reported
INDEX, T_REF, T_FIRST, T_LAST, COUNT, HELD = range(6)
STATE_SIZE = 6


def initial_state(omega: float = 0.0) -> np.ndarray:
    """A sensor that has seen no edge, reporting ``omega`` until it does."""
    state = np.full(STATE_SIZE, math.nan)
    state[COUNT] = 0.0
    state[HELD] = omega
    return state


@kernel
def advance(
    s: np.ndarray, pitch: float, res: float, t0: float, theta0: float, t1: float, theta1: float
) -> None:
    """The wheel turned from ``theta0`` at ``t0`` to ``theta1`` at ``t1`` (rad, s)."""
    index1 = math.floor(theta1 / pitch)
    if math.isnan(s[INDEX]):
        s[INDEX] = math.floor(theta0 / pitch)
    index0 = s[INDEX]
    edges = index1 - index0
    if edges <= 0:
        return
    span = theta1 - theta0
    # first and last edge of this step, interpolated in the step, time-stamped by the clock
    first_angle = (index0 + 1) * pitch
    last_angle = index1 * pitch
    t_first = t0 + (t1 - t0) * (first_angle - theta0) / span
    t_last = t0 + (t1 - t0) * (last_angle - theta0) / span
    if s[COUNT] == 0.0:
        s[T_FIRST] = math.floor(t_first / res) * res
    s[T_LAST] = math.floor(t_last / res) * res
    s[COUNT] += edges
    s[INDEX] = index1


@kernel
def sample(s: np.ndarray, pitch: float, standstill_timeout: float, t: float) -> tuple[float, bool]:
    """Close the window at ``t``: (omega in rad/s, whether an edge timed it: status OK)."""
    count = s[COUNT]
    t_ref, t_first, t_last = s[T_REF], s[T_FIRST], s[T_LAST]
    # comparisons with NaN (no such edge) are false
    if count > 0.0 and t_last > t_ref:
        omega, ok = count * pitch / (t_last - t_ref), True
    elif count >= 2.0 and t_last > t_first:
        omega, ok = (count - 1.0) * pitch / (t_last - t_first), True
    else:
        ok = False
        omega = s[HELD]
        last = t_last if not math.isnan(t_last) else t_ref
        if math.isnan(last):
            pass
        elif t - last > standstill_timeout:
            omega = 0.0
        elif t > last:
            omega = min(omega, pitch / (t - last))
    if count > 0.0:
        s[T_REF] = t_last
    s[COUNT] = 0.0
    s[HELD] = omega
    return omega, ok


class ToothedWheelSensor:
    """One axle's sensor. Feed it the wheel angle each step; sample it once per window.

    The state is one row of plain numbers (:data:`STATE_SIZE`) and the work is done by the
    compiled :func:`advance` and :func:`sample`, which the plant's kernel calls on a row per
    axle; this class is the same sensor for a single wheel, with its measurement noise."""

    def __init__(
        self,
        teeth: int,
        timer_resolution: float,
        standstill_timeout: float = 0.5,
        noise_sigma: float = 0.0,
        seed: int = 0,
    ) -> None:
        if teeth < 1:
            raise ValueError("teeth must be >= 1")
        self.pitch = 2.0 * math.pi / teeth
        self.resolution = timer_resolution
        self.standstill_timeout = standstill_timeout
        self.noise_sigma = noise_sigma
        self._rng = random.Random(seed)
        self.state = initial_state()

    def advance(self, t0: float, theta0: float, t1: float, theta1: float) -> None:
        """The wheel turned from ``theta0`` at ``t0`` to ``theta1`` at ``t1`` (rad, s)."""
        advance(self.state, self.pitch, self.resolution, t0, theta0, t1, theta1)

    def sample(self, t: float) -> tuple[float, SensorStatus]:
        """Close the window at ``t``: (omega in rad/s, status)."""
        omega, ok = sample(self.state, self.pitch, self.standstill_timeout, t)
        return self.noisy(omega), SensorStatus.OK if ok else SensorStatus.NO_PULSE

    def noisy(self, omega: float) -> float:
        """A reported speed with the sensor's noise (none on a wheel at rest)."""
        if self.noise_sigma > 0.0 and omega > 0.0:
            omega = max(0.0, omega + self._rng.gauss(0.0, self.noise_sigma))
        return omega

    def prime(self, omega: float) -> None:
        """Start from a known speed (the wheel was already turning when the bench started)."""
        self.state[HELD] = omega
