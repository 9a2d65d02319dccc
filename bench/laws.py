"""The vehicle's force laws as compiled functions of plain numbers.

One implementation of each law, called by the plant's compiled step and, through the
vehicle's dataclasses (``bench.vehicle``), by the brake unit, the estimator and the
analysis. Plain float arguments so that a compiled kernel can call them without a Python
object in sight; ``cache=True`` keeps the machine code between processes.
"""

from __future__ import annotations

from bench.jit import kernel


@kernel
def pad_friction(
    v: float, v0: float, phi_a: float, v_a_kmh: float, k_a: float, c0_per_kmh: float, v_r_kmh: float
) -> float:
    """phi_K(v, v0) = phi_a (v + v_a) / (k_a v + v_a) + c0 (v_r - v0), speeds given in m/s."""
    vk = 3.6 * v
    return phi_a * (vk + v_a_kmh) / (k_a * vk + v_a_kmh) + c0_per_kmh * (v_r_kmh - 3.6 * v0)


@kernel
def tread_force(
    pressure_kpa: float,
    v: float,
    v0: float,
    newton_per_kpa: float,
    phi_a: float,
    v_a_kmh: float,
    k_a: float,
    c0_per_kmh: float,
    v_r_kmh: float,
) -> float:
    """Braking force at the wheel tread, N (seed eq. 2), for a gauge pressure in kPa."""
    if pressure_kpa <= 0.0:
        return 0.0
    return (
        pressure_kpa
        * newton_per_kpa
        * pad_friction(v, v0, phi_a, v_a_kmh, k_a, c0_per_kmh, v_r_kmh)
    )


@kernel
def davis_force(weight_kn: float, a: float, b: float, c: float, v: float) -> float:
    """Davis running resistance (N) of a car of ``weight_kn`` at ``v`` m/s: a + b v + c v^2
    newtons per kN of weight, v in km/h; none at standstill."""
    if v <= 0.0:
        return 0.0
    vk = 3.6 * v
    return weight_kn * (a + b * vk + c * vk * vk)
