"""Bus codes of a core's own enum, matched by name with an enumerated signal's VAL_ table.

The pure cores (plant, brake unit, estimator) name their concepts, a valve position or an
FSM state, with enums whose values mean nothing on the bus; the codes are the DBC's. A node
adapter builds these maps once, when its host binds it, so a core member the VAL_ table
lacks is an error at start-up, not at the first frame, and a frame costs one dict lookup.
Member names match the catalogue's (VAL_ labels in UPPER_SNAKE, see Catalogue.choices).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable

from bench.codec.catalogue import CatalogueError


def encode_map(
    bus: type[enum.IntEnum], core: type[enum.Enum], *, unpublished: Iterable[enum.Enum] = ()
) -> dict[enum.Enum, int]:
    """Core member -> bus code, for every member the core puts on the bus (all but
    ``unpublished``); each needs the VAL_ entry of its name."""
    skip = set(unpublished)
    missing = [m.name for m in core if m not in skip and m.name not in bus.__members__]
    if missing:
        raise CatalogueError(
            f"{bus.__name__} has no VAL_ entry for {core.__qualname__} "
            f"{', '.join(missing)} (it has {', '.join(bus.__members__)})"
        )
    return {m: int(bus[m.name]) for m in core if m not in skip}


def decode_map(bus: type[enum.IntEnum], core: type[enum.Enum]) -> dict[int, enum.Enum]:
    """Bus code -> core member, for every VAL_ entry (a received code always translates);
    the table and the core enum must have the same names."""
    encode_map(bus, core)
    extra = [name for name in bus.__members__ if name not in core.__members__]
    if extra:
        raise CatalogueError(
            f"{core.__qualname__} has no member for VAL_ entry {', '.join(extra)} of {bus.__name__}"
        )
    return {int(code): core[code.name] for code in bus}
