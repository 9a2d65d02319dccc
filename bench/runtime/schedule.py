"""Periodic transmission on absolute deadlines: no drift, no catch-up bursts."""

from __future__ import annotations

import math
from collections.abc import Mapping


class TxSchedule:
    """Which messages are due at a given time, each on its own period grid.

    ``tolerance``: a deadline up to this far in the future counts as due now. Callers that
    step on a tick grid pass half a tick, so a message goes out on the tick nearest to its
    deadline however early or late that tick woke up.
    """

    def __init__(
        self, periods: Mapping[str, float], start: float | None = None, tolerance: float = 1e-9
    ) -> None:
        for name, period in periods.items():
            if not period > 0:
                raise ValueError(f"{name}: period must be positive, got {period}")
        self.periods = dict(periods)
        self.tolerance = tolerance
        self._earliest = -math.inf

        self._next: dict[str, float] = {}
        if start is not None:
            self.reset(start)

    def reset(self, start: float) -> None:
        """First transmission of every message at ``start``."""
        self._next = {name: start for name in self.periods}
        self._earliest = start

    def any_due(self, now: float) -> bool:
        """Would :meth:`due` return anything at ``now`` (without scheduling anything)?"""
        return not self._next or now + self.tolerance >= self._earliest

    def due(self, now: float) -> list[str]:
        """Messages due at ``now``; each is then scheduled one period later on its grid.

        A message that missed several periods (the process was stalled) is sent once and
        its grid moves on: late frames are not sent in a burst.
        """
        if not self._next:
            self.reset(now)
        horizon = now + self.tolerance
        if horizon < self._earliest:
            return []  # the common case on a fast tick: nothing due
        out = []
        for name, deadline in self._next.items():
            if deadline <= horizon:
                out.append(name)
                period = self.periods[name]
                missed = math.floor((horizon - deadline) / period)
                self._next[name] = deadline + (missed + 1) * period
        self._earliest = min(self._next.values())
        return out


class CheckGrid:
    """A check due every ``period`` on a grid from the first one made, so that a check a
    stall made late does not move the ones after it (a process woken for them keeps waking
    on the same ticks). A tick on the grid counts as reached whatever the rounding of its
    time."""

    def __init__(self, period: float) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.period = period
        #: when the next check is due
        self.next = -math.inf
        self._from: float | None = None

    def due(self, now: float) -> bool:
        """Is a check due at ``now``? If so, the next is scheduled on the grid."""
        if now < self.next:
            return False
        if self._from is None:
            self._from = now
        n = math.floor((now - self._from) / self.period + 1e-6) + 1
        self.next = self._from + n * self.period - 1e-6
        return True
