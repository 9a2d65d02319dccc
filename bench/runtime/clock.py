"""Absolute-deadline waiting on the monotonic clock, and the scheduling policy of a node.

``time.sleep`` with a 1 us timer slack wakes up some 50-100 us late. Spinning the last
``spin`` seconds would turn that into a few microseconds, but six processes of a rig share
two cores: a 0.2 ms spin per 1 ms tick was half of the rig's CPU and made the nodes late
for each other (benchmarks/realtime.py). So the default is not to spin; SCHED_FIFO, where
the machine allows it, is what keeps a node on time beside other work. Under SCHED_FIFO we
never spin: a spinning real-time task can starve the whole machine.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import struct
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


#: SCHED_FIFO priorities of ``--rt-priority auto``: low (above every normal task, below the
#: kernel's own real-time threads), ranked rate-monotonic by :func:`auto_priority`
AUTO_PRIORITY = 10


def auto_priority(
    tick_period: float, timed_events: bool = False, keeps_deadlines: bool = True
) -> int | None:
    """Rate-monotonic: the shorter a node's period, the higher its priority. A host with
    timed events of its own (the gateway, which releases each frame at its deadline) is
    above them all: its period is the frames'. Nodes of one rig at one priority would wait
    for each other (SCHED_FIFO does not preempt within a priority). None for a process
    that keeps no deadlines (the recorder): the normal scheduler."""
    if not keeps_deadlines:
        return None
    if timed_events:
        return AUTO_PRIORITY + 3
    if tick_period <= 0.001:
        return AUTO_PRIORITY + 2
    if tick_period <= 0.002:
        return AUTO_PRIORITY + 1
    return AUTO_PRIORITY


def enable_fifo(priority: int) -> None:
    """Switch this process to SCHED_FIFO at ``priority``; raises OSError if not permitted."""
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


#: the default of every ``--rt-priority`` when it is not given (like python-can's
#: CAN_INTERFACE): e.g. ``off`` for a test lane whose harness must not be preempted
RT_PRIORITY_ENV = "BENCH_RT_PRIORITY"


def parse_rt_priority(text: str | None) -> int | str:
    """``--rt-priority``: ``auto``, ``off`` or a SCHED_FIFO priority 1-99 (ValueError).

    None (the option not given) reads ``$BENCH_RT_PRIORITY``, else ``auto``."""
    if text is None:
        env = os.environ.get(RT_PRIORITY_ENV)
        if env is None:
            return "auto"
        try:
            return parse_rt_priority(env)
        except ValueError as exc:
            raise ValueError(f"${RT_PRIORITY_ENV}={env!r}: {exc}") from None
    word = str(text).strip().lower()
    if word in ("auto", "off"):
        return word
    try:
        priority = int(word)
    except ValueError:
        raise ValueError(f"expected auto, off or a priority 1-99, got {text!r}") from None
    if not 1 <= priority <= 99:
        raise ValueError(f"a SCHED_FIFO priority is 1-99, got {priority}")
    return priority


def apply_rt_priority(request: int | str, auto: int | None = AUTO_PRIORITY) -> tuple[bool, str]:
    """Apply a parsed ``--rt-priority``: (SCHED_FIFO on, what the report says).

    ``auto`` takes SCHED_FIFO at priority ``auto`` where permitted (root, CAP_SYS_NICE or
    an RLIMIT_RTPRIO) and otherwise stays on the normal scheduler, saying why (``auto``
    None: a process that keeps no deadlines, which stays on the normal scheduler); a
    number must succeed (OSError otherwise); ``off`` keeps the normal scheduler."""
    if request == "off":
        return False, "SCHED_OTHER (--rt-priority off)"
    if request == "auto" and auto is None:
        return False, "SCHED_OTHER (auto: keeps no deadlines)"
    priority = auto if request == "auto" else int(request)
    try:
        enable_fifo(priority)
    except (OSError, AttributeError) as exc:  # AttributeError: no sched_setscheduler here
        if request != "auto":
            raise OSError(f"cannot enable SCHED_FIFO: {exc}") from None
        return False, f"SCHED_OTHER (SCHED_FIFO not permitted: {exc})"
    return True, f"SCHED_FIFO {priority}"


#: the kernel's PM QoS request for the CPUs' wake-up latency (held while the file is open)
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


def hold_cpu_wakeup_latency(max_us: int = 0) -> tuple[int | None, str]:
    """Keep every CPU out of idle states slower than ``max_us`` to leave, for as long as
    the returned descriptor stays open (PM QoS; root only): (descriptor or None, what the
    report says). An idle core in a deep state (a halted virtual CPU, above all) woke a
    node 0.25-0.45 ms late at p99 where it otherwise wakes in 0.07 ms; the price is idle
    cores that poll instead of sleeping while the rig runs."""
    try:
        fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
    except OSError as exc:
        return None, f"not held ({CPU_LATENCY_DEVICE}: {exc.strerror})"
    try:
        os.write(fd, struct.pack("i", max_us))
    except OSError as exc:
        os.close(fd)
        return None, f"not held ({CPU_LATENCY_DEVICE}: {exc.strerror})"
    return fd, f"held at {max_us} us ({CPU_LATENCY_DEVICE})"


class DeadlineClock:
    """Monotonic time and a hybrid sleep-then-spin wait for absolute deadlines.

    ``scale`` < 1 runs the bench slower than the wall clock (node time = monotonic x scale,
    the same in every process): a slow machine then keeps up, at the price of real time.
    """

    def __init__(self, spin: float = 0.0, fifo: bool = False, scale: float = 1.0) -> None:
        if spin < 0:
            raise ValueError("spin must be >= 0")
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"time scale must be in (0, 1], got {scale}")
        self.spin = 0.0 if fifo else spin
        self.fifo = fifo
        self.scale = scale
        #: how many times :meth:`sleep_until` slept (a wake-up each; a deadline already
        #: passed costs none)
        self.sleeps = 0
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
            self.sleeps += 1
            time.sleep(remaining)
            now = time.monotonic()
        while now < target and not self.fifo:
            now = time.monotonic()
        return now * scale
