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


class SensorStatus(enum.Enum):
    """What a window's speed is worth (on the bus: the SensorStatus VAL_ entry of its name)."""

    OK = enum.auto()
    NO_PULSE = enum.auto()  # no edge in the window: the speed is an upper bound


class ToothedWheelSensor:
    """One axle's sensor. Feed it the wheel angle each step; sample it once per window."""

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
        self._index: int | None = None  # index of the last tooth edge passed
        self._t_ref: float | None = None  # last edge before the current window
        self._t_first: float | None = None
        self._t_last: float | None = None
        self._count = 0
        self._omega = 0.0

    def advance(self, t0: float, theta0: float, t1: float, theta1: float) -> None:
        """The wheel turned from ``theta0`` at ``t0`` to ``theta1`` at ``t1`` (rad, s)."""
        pitch = self.pitch
        index1 = math.floor(theta1 / pitch)
        if self._index is None:
            self._index = math.floor(theta0 / pitch)
        edges = index1 - self._index
        if edges <= 0:
            return
        span = theta1 - theta0
        res = self.resolution
        # first and last edge of this step, interpolated in the step, time-stamped by the clock
        first_angle = (self._index + 1) * pitch
        last_angle = index1 * pitch
        t_first = t0 + (t1 - t0) * (first_angle - theta0) / span
        t_last = t0 + (t1 - t0) * (last_angle - theta0) / span
        if self._count == 0:
            self._t_first = math.floor(t_first / res) * res
        self._t_last = math.floor(t_last / res) * res
        self._count += edges
        self._index = index1

    def sample(self, t: float) -> tuple[float, SensorStatus]:
        """Close the window at ``t``: (omega in rad/s, status)."""
        count = self._count
        if count and self._t_ref is not None and self._t_last > self._t_ref:
            omega, status = count * self.pitch / (self._t_last - self._t_ref), SensorStatus.OK
        elif count >= 2 and self._t_last > self._t_first:
            omega, status = (
                (count - 1) * self.pitch / (self._t_last - self._t_first),
                SensorStatus.OK,
            )
        else:
            status = SensorStatus.NO_PULSE
            omega = self._omega
            last = self._t_last if self._t_last is not None else self._t_ref
            if last is None or t - last > self.standstill_timeout:
                omega = 0.0 if last is not None else self._omega
            elif t > last:
                omega = min(omega, self.pitch / (t - last))
        if count:
            self._t_ref = self._t_last
        self._count = 0
        self._omega = omega
        if self.noise_sigma > 0.0 and omega > 0.0:
            omega = max(0.0, omega + self._rng.gauss(0.0, self.noise_sigma))
        return omega, status

    def prime(self, omega: float) -> None:
        """Start from a known speed (the wheel was already turning when the bench started)."""
        self._omega = omega
