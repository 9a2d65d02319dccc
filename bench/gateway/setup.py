"""What the gateway is told: the schema of a scenario's ``[gateway]`` table.

:class:`ImpairmentKnobs` states each knob's default and range once; the global knobs of
:class:`GatewaySetup`, the overrides of an :class:`ImpairmentRule`, the resolved
:class:`Impairment` of one stream and the impairment flags all take them from there.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from bench.config import Rule, Table, rule_of, setting

DIRECTIONS = ("plant->vehicle", "vehicle->plant", "both")
PROBABILITY = Rule(minimum=0.0, maximum=1.0)
#: A noise sigma, in the signal's physical unit.
NOISE_SIGMA = Rule(minimum=0.0)


@dataclass(frozen=True)
class ImpairmentKnobs:
    """What happens to the frames of one direction and message (see ``impairment``)."""

    latency_s: float = setting(0.100, key="latency_ms", file_scale=1e3, minimum=0.0, maximum=5000.0)
    #: sigma of the Gaussian jitter, truncated at 3 sigma
    jitter_s: float = setting(0.0, key="jitter_ms", file_scale=1e3, minimum=0.0, maximum=1000.0)
    drop: float = setting(0.0, rule=PROBABILITY)
    #: a burst of ``burst_length`` lost frames starts with this probability per frame
    burst_probability: float = setting(0.0, rule=PROBABILITY)
    burst_length: int = setting(10, minimum=1, maximum=10000)
    duplicate: float = setting(0.0, rule=PROBABILITY)
    reorder: float = setting(0.0, rule=PROBABILITY)
    #: one flipped bit, which the receiver's CRC check rejects
    corrupt: float = setting(0.0, rule=PROBABILITY)


KNOBS = tuple(f.name for f in dataclasses.fields(ImpairmentKnobs))


def knobs_of(source: object) -> dict[str, Any]:
    """The knobs of a setup, an impairment or a rule, by name."""
    return {name: getattr(source, name) for name in KNOBS}


@dataclass(frozen=True)
class Impairment(ImpairmentKnobs):
    """The resolved knobs for one direction and one message."""

    noise: tuple[tuple[str, float], ...] = ()  # (signal, sigma)


def _override(knob: str) -> Any:
    """A rule's field for ``knob``: None keeps what the rules before set; read like the knob."""
    return setting(None, rule=rule_of(ImpairmentKnobs, knob))


@dataclass(frozen=True)
class ImpairmentRule:
    """How the gateway treats the frames of one direction and message family.

    ``direction``: ``plant->vehicle``, ``vehicle->plant`` or ``both``; ``messages``: families
    or names (``AxleSpeed``, ``BrakeCylinderPressure3``); empty: every forwarded message.
    Knobs left None keep the value of the rules before (the ``[gateway]`` table first).
    """

    direction: str = setting("both", choices=DIRECTIONS)
    messages: tuple[str, ...] = setting(())
    latency_s: float | None = _override("latency_s")
    jitter_s: float | None = _override("jitter_s")
    drop: float | None = _override("drop")
    burst_probability: float | None = _override("burst_probability")
    burst_length: int | None = _override("burst_length")
    duplicate: float | None = _override("duplicate")
    reorder: float | None = _override("reorder")
    corrupt: float | None = _override("corrupt")

    def changes(self) -> dict[str, Any]:
        """The knobs this rule sets."""
        return {name: value for name, value in knobs_of(self).items() if value is not None}


def _read_noise(t: Table, key: str, default: Any) -> tuple[tuple[str, float], ...]:
    """``[gateway.noise]``: ``"MESSAGE.SIGNAL" = sigma``; given, it replaces the default."""
    if key not in t:
        t.raw(key)
        return default
    table = t.table(key)
    noise = tuple((name, table.number(name, NOISE_SIGMA)) for name in table.data)
    table.finish()
    return noise


@dataclass(frozen=True)
class GatewaySetup(ImpairmentKnobs):
    """The ``[gateway]`` table: the global knobs, the noise and the rules after them."""

    #: Gaussian noise sigma per signal, physical units: {"AxleSpeed.Omega": 0.05, ...}
    noise: tuple[tuple[str, float], ...] = setting(
        (("AxleSpeed.Omega", 0.05), ("BrakeCylinderPressure.Pressure", 3.0)), parse=_read_noise
    )
    #: every noise sigma is multiplied by this
    noise_scale: float = setting(1.0, minimum=0.0, maximum=100.0)
    rules: tuple[ImpairmentRule, ...] = setting((), key="rule")
