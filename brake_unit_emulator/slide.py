"""What both wheel-slide protections share: the train's reference speed, the bridge over a
short outage of an axle's speed, the safety watchdog, and the read-outs the brake unit and
the tests take from a WSP (:class:`SlideProtection`).

The classic WSP (``brake_unit_emulator.wsp``, Python) and the adaptive one
(``brake_unit_emulator.wsp_adaptive``, compiled) differ in how they decide to act on a
slide; these pieces are the same rules in both, so they are written once, as compiled
functions on plain numbers (NaN for "none") that the adaptive kernel calls and the classic
WSP calls from Python.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

from bench.jit import kernel


class SlideProtection(Protocol):
    """A WSP as the brake unit drives it: one sample of every axle in, a valve per axle out;
    the read-outs for its frames, statistics and the tests."""

    v_ref: float | None  # the reference speed (m/s), None before the first valid speed
    train_decel: float  # the train's deceleration as the WSP estimates it (m/s^2)
    safety_trips: int
    invalid_events: int  # axle speeds that went invalid

    def update(
        self,
        now: float,
        speeds: list[float | None],
        braking: bool,
        pressures: list[float],
        mass_kg: float,
    ) -> Sequence[int]: ...

    def active(self, axle: int) -> bool: ...

    @property
    def standstill(self) -> bool: ...

    @property
    def cycles(self) -> list[int]: ...


@kernel
def reference_speed(
    v_ref: float,
    fastest: float,
    train_decel: float,
    max_decel: float,
    decel_margin: float,
    dt: float,
) -> float:
    """The train's speed as the WSP believes it after a sample: the fastest valid axle, or,
    when every axle is slower, the last reference falling at the train's deceleration plus
    ``decel_margin`` (at most ``max_decel``). ``v_ref`` NaN: none yet; ``fastest`` -inf:
    no valid axle this sample (the reference is kept: nothing to learn from)."""
    if fastest == -math.inf:
        return v_ref
    if math.isnan(v_ref):
        return fastest
    rate = min(max_decel, train_decel + decel_margin)
    return max(fastest, v_ref - rate * dt)


@kernel
def speed_outage(
    was_valid: bool, invalid_since: float, now: float, acting: bool, bridge_s: float
) -> tuple[bool, float, bool]:
    """An axle sample with no valid speed: (the outage began now, when it began, hold the
    pressure). An axle the WSP acts on holds for the first ``bridge_s`` of an outage and
    never vents blind; after that, or for an axle it is not acting on, it fills."""
    since = now if was_valid else invalid_since
    return was_valid, since, acting and now - since <= bridge_s


@kernel
def safety_timer(
    safety_time_s: float, out_of_fill_since: float, now: float, filling: bool, at_reference: bool
) -> tuple[float, bool]:
    """:func:`watchdog` on plain numbers (NaN for None), for the compiled adaptive WSP."""
    if filling or at_reference:
        return math.nan, False
    if math.isnan(out_of_fill_since):
        return now, False
    if now - out_of_fill_since > safety_time_s:
        return math.nan, True
    return out_of_fill_since, False


def watchdog(
    safety_time_s: float,
    out_of_fill_since: float | None,
    now: float,
    filling: bool,
    at_reference: bool,
) -> tuple[float | None, bool]:
    """The safety timer of one axle (both WSPs): (when its current time out of FILL below the
    reference began, None if it is not; tripped). Trips after ``safety_time_s``, and
    restarts."""
    since = math.nan if out_of_fill_since is None else out_of_fill_since
    since, tripped = safety_timer(safety_time_s, since, now, filling, at_reference)
    return (None if math.isnan(since) else since), tripped
