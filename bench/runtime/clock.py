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
    """Monotonic time and a hybrid sleep-then-spin wait for absolute deadlines.

    ``scale`` < 1 runs the bench slower than the wall clock (node time = monotonic x scale,
    the same in every process): a slow machine then keeps up, at the price of real time.
    """

    def __init__(self, spin: float = 0.0002, fifo: bool = False, scale: float = 1.0) -> None:
        if spin < 0:
            raise ValueError("spin must be >= 0")
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"time scale must be in (0, 1], got {scale}")
        self.spin = 0.0 if fifo else spin
        self.fifo = fifo
        self.scale = scale
        set_timer_slack()

    def now(self) -> float:
        return time.monotonic() * self.scale

    def sleep_until(self, deadline: float) -> float:
        """Return when ``deadline`` (node time) has passed; the result is the wake-up time."""
        scale = self.scale
        target = deadline / scale
        now = time.monotonic()
        remaining = target - now - self.spin
        if remaining > 0:
            time.sleep(remaining)
            now = time.monotonic()
        while now < target and not self.fifo:
            now = time.monotonic()
        return now * scale
