"""The unit's ticks, compiled: the brake control unit's state machine and ramp, the EP
electronics, then the pneumatics up to the tick, as one kernel call (``bench.jit``).

A tick where nothing reaches the unit and no set of axle speeds completes sees the same
command and the same standstill as the tick before it, so every such tick since the last
step runs in one call of :func:`unit_ticks`: the same arithmetic in the same order as
running them one by one (the node's lock-step and real-time runs are the same frames,
tested).
"""

from __future__ import annotations

import math

import numpy as np

from bench.jit import kernel
from brake_unit_emulator.bcu import bcu_update
from brake_unit_emulator.pneumatics import ep_command, pneumatics_advance


@kernel
def unit_actuate(
    pcfg: np.ndarray,
    st: np.ndarray,
    cyl: np.ndarray,
    asv: np.ndarray,
    ctl: np.ndarray,
    epq: np.ndarray,
    epb: np.ndarray,
    asvq: np.ndarray,
    asvb: np.ndarray,
    substep: float,
    clock: np.ndarray,
    now: float,
    target_kpa: float,
) -> None:
    """The EP electronics towards ``target_kpa``, then the pneumatics up to ``now``
    (``clock[0]``: the time they were last brought up to, NaN before the first tick)."""
    ep_command(pcfg, st, ctl, epq, epb, target_kpa)
    if math.isnan(clock[0]):
        clock[0] = now
    dt = now - clock[0]
    if dt > 0.0:
        pneumatics_advance(pcfg, st, cyl, asv, ctl, epq, epb, asvq, asvb, substep, dt)
        clock[0] = now


@kernel
def unit_ticks(
    bcfg: np.ndarray,
    b: np.ndarray,
    trans: np.ndarray,
    pcfg: np.ndarray,
    st: np.ndarray,
    cyl: np.ndarray,
    asv: np.ndarray,
    ctl: np.ndarray,
    epq: np.ndarray,
    epb: np.ndarray,
    asvq: np.ndarray,
    asvb: np.ndarray,
    substep: float,
    clock: np.ndarray,
    origin: float,
    tick: float,
    first: int,
    count: int,
    mode: int,
    demand_percent: float,
    command_mass_kg: float,
    standstill: bool,
) -> None:
    """Ticks ``first`` .. ``first + count - 1`` (tick k at ``origin + k * tick``) with the
    same command (``mode``: a Mode value or ``bcu.NO_COMMAND``) and standstill."""
    for k in range(first, first + count):
        now = origin + k * tick
        target = bcu_update(bcfg, b, trans, now, mode, demand_percent, command_mass_kg, standstill)
        unit_actuate(pcfg, st, cyl, asv, ctl, epq, epb, asvq, asvb, substep, clock, now, target)
