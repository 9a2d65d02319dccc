"""Absolute-deadline waiting on the monotonic clock: sleep most of the way, spin the rest.

``time.sleep`` wakes up late by the timer slack plus scheduling noise (50-100 us by default);
spinning the last ``spin`` seconds turns that into a few microseconds at a bounded CPU cost.
Under SCHED_FIFO we never spin: a spinning real-time task can starve the whole machine.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import time

log = logging.getLogger(__name__)

PR_SET_TIMERSLACK = 29


def set_timer_slack(nanoseconds: int = 1000) -> bool:
    """Ask Linux for a tighter timer slack for this thread (default 50 us); best effort."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, nanoseconds, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def enable_fifo(priority: int) -> None:
    """Switch this process to SCHED_FIFO at ``priority``; raises OSError if not permitted."""
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


class DeadlineClock:
    """Monotonic time and a hybrid sleep-then-spin wait for absolute deadlines."""

    def __init__(self, spin: float = 0.0002, fifo: bool = False) -> None:
        if spin < 0:
            raise ValueError("spin must be >= 0")
        self.spin = 0.0 if fifo else spin
        self.fifo = fifo
        set_timer_slack()

    now = staticmethod(time.monotonic)

    def sleep_until(self, deadline: float) -> float:
        """Return when ``deadline`` has passed; the result is the wake-up time."""
        now = time.monotonic()
        remaining = deadline - now - self.spin
        if remaining > 0:
            time.sleep(remaining)
            now = time.monotonic()
        while now < deadline and not self.fifo:
            now = time.monotonic()
        return now
