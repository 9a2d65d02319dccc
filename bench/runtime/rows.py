"""Where a node writes its values in its messages' rows (the catalogue's signal order, as
the host's transmitter packs them): found once, from the DBC, when the node is bound. Pure:
it loads no codec and no bus, as the nodes themselves."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from bench.config import ConfigError

if TYPE_CHECKING:
    from bench.codec import Catalogue


def alike_signals(catalogue: Catalogue, names: Sequence[str]) -> tuple[str, ...]:
    """The signals of messages that must be alike (one per axle), in the DBC's order; a
    ConfigError if they are not."""
    signals = {catalogue[name].codec.signal_names for name in names}
    if len(signals) != 1:
        raise ConfigError(f"{', '.join(names)}: the axles' messages must have the same signals")
    return signals.pop()


def signal_columns(signals: Sequence[str], wanted: Sequence[str], message: str) -> np.ndarray:
    """Where each of ``wanted`` is in a row of a message of ``signals`` (a node that writes
    rows writes each of its signals): a ConfigError names what the DBC lacks or adds."""
    missing = [name for name in wanted if name not in signals]
    if missing or len(signals) != len(wanted):
        raise ConfigError(
            f"{message}: signals {', '.join(wanted)} expected, the DBC has {', '.join(signals)}"
        )
    return np.array([signals.index(name) for name in wanted], np.int64)


def slot_columns(
    signals: Sequence[str], wanted: Sequence[str], message: str, axles: int
) -> np.ndarray:
    """Where each of ``wanted`` is in a row of a message with a slot per axle, of which a
    car of fewer axles fills the first (the others stay 0): a ConfigError names the slots
    the DBC lacks for a car of ``axles``."""
    missing = [name for name in wanted if name not in signals]
    if missing:
        raise ConfigError(
            f"{message}: no signal {', '.join(missing)} in the DBC for a car of {axles} axles "
            f"(it has {', '.join(signals)})"
        )
    return np.array([signals.index(name) for name in wanted], np.int64)


def published(
    families: Sequence[tuple[Sequence[str], np.ndarray]], others: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """A row-writing node's outputs: each family's messages (one per axle) to the rows of
    its 2-D block, in order, then the other messages' rows."""
    out = {name: block[i] for names, block in families for i, name in enumerate(names)}
    out.update(others)
    return out
