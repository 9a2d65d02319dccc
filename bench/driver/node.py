"""The driver's brake controller: plays the scenario's brake command sequence.

A pure node (DBC node ``Driver``): it releases for the scenario's lead-in, then commands each
``[[brake]]`` step from its ``at_s`` (counted from the end of the lead-in), with the car
mass of the scenario's load for load weighing. ``python -m bench.driver`` runs it as a
process; the supervisor starts it once every other node is up, so its first step is the
scenario's time zero.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench.runtime import Health, Inputs, Node
from bench.scenario import MODES, Scenario

if TYPE_CHECKING:
    from bench.codec import Catalogue


class DriverNode(Node):
    name = "Driver"
    tick_period = 0.005
    subscribe = ()
    #: its step depends on nothing but the time it is given, so, like the plant's
    #: integration, it need only be stepped where it sends (see ``NodeHost.integrates``)
    integrates = True

    def __init__(self, scenario: Scenario, mass_kg: float) -> None:
        self.scenario = scenario
        self.mass_kg = mass_kg
        self._t0: float | None = None
        self.finished = False
        self.mode = "release"
        self._mode_code: dict[str, int] = {}  # from the DBC (bind)

    def bind(self, catalogue: Catalogue) -> None:
        """The BrakeCommand Mode code of every scenario mode, by name."""
        self._mode_code = {m: catalogue.code("BrakeCommand", "Mode", m.upper()) for m in MODES}

    def command_at(self, tau: float) -> tuple[str, float]:
        """(mode, demand %) at ``tau`` seconds after the lead-in (negative: before)."""
        mode, demand = "release", 0.0
        for step in self.scenario.brake:
            if step.at_s <= tau:
                mode, demand = step.mode, step.demand
        if mode != "service":  # the demand only means something for service braking
            demand = 100.0 if mode == "emergency" else 0.0
        return mode, demand

    def step(self, now: float, inputs: Inputs) -> dict[str, dict[str, float]]:
        if self._t0 is None:
            self._t0 = now
        tau = now - self._t0 - self.scenario.lead_in_s
        mode, demand = self.command_at(tau)
        self.mode = mode
        if tau > self.scenario.max_duration_s:
            self.finished = True
        return {
            "BrakeCommand": {
                "Mode": self._mode_code[mode],
                "Demand": demand,
                "CarMass": self.mass_kg,
            }
        }

    def health(self) -> Health:
        return Health(flags=self._mode_code[self.mode])  # DriverStatus.Flags: the Mode code

    def stats(self) -> dict[str, object]:
        return {"mode": self.mode, "mass_kg": self.mass_kg}
