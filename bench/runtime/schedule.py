"""A periodic check on absolute deadlines: no drift after a late one."""

from __future__ import annotations

import math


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
