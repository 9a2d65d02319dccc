"""Which adhesion condition holds where and when.

A profile is a base condition plus zones. Positions and times count from the brake
application (the first time a cylinder pressure exceeds the application threshold), so a
scenario says "a wet patch 800 m into the stop" or "adhesion drops 10 s after braking"
independently of how long the bench took to start. The last zone that matches wins.
"""

from __future__ import annotations

from dataclasses import dataclass

from bench.scenario import ZoneBounds
from plant.polach import PolachParams


@dataclass(frozen=True)
class AdhesionZone:
    """A scenario's zone with its condition resolved: the bounds are the scenario's own."""

    params: PolachParams
    bounds: ZoneBounds


@dataclass(frozen=True)
class AdhesionProfile:
    base: PolachParams
    zones: tuple[AdhesionZone, ...] = ()

    def at(self, distance: float, elapsed: float) -> PolachParams:
        """Condition at ``distance`` m and ``elapsed`` s after the brake application.

        Before the brake application both are -inf; zones with finite bounds do not apply.
        """
        for zone in reversed(self.zones):
            if zone.bounds.contains(distance, elapsed):
                return zone.params
        return self.base
