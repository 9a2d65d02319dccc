"""The message catalogue: what the DBC says, in the shape the bench needs it.

Everything about a message's layout, period, E2E data ID and who sends it comes from
``dbc/bench.dbc`` through cantools; nothing here restates it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cantools
import cantools.database

from bench.codec.layout import Layout, LayoutError
from bench.errors import BenchError
from bench.paths import default_dbc_path

#: Names of the two bus segments, and the value for nodes on both.
SEGMENTS = ("plant", "vehicle")
BOTH = "both"

#: The E2E fields every bench message carries (see bench.codec.e2e).
CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"
#: A secured message's truncated MAC (bench.codec.secoc): 24 bits, byte aligned.
AUTH_SIGNAL = "Authenticator"


class CatalogueError(BenchError, ValueError):
    """The DBC file is missing, unreadable or breaks a bench convention."""


class NotInCatalogueError(CatalogueError, KeyError):
    """A message or node the bench needs is not in the DBC (a KeyError too, for lookups)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """One application signal (not CRC or counter) with its physical range."""

    name: str
    minimum: float
    maximum: float
    scale: float
    offset: float
    is_float: bool
    unit: str

    def clamp(self, value: float) -> float:
        """Saturate ``value`` to the signal's physical range."""
        if value < self.minimum:
            return self.minimum
        if value > self.maximum:
            return self.maximum
        return value


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """One DBC message and the bench facts derived from it."""

    name: str
    frame_id: int
    length: int
    cycle_time: float  # s
    data_id: int
    sender: str
    receivers: tuple[str, ...]
    signals: tuple[SignalSpec, ...]
    origin: str  # segment the sender sits on ("both" for the gateway's own messages)
    forwarded_to: str | None  # segment the gateway carries it to, if any
    dbc: cantools.database.can.Message
    layout: Layout  # the bit fields of ``dbc``, for the hot path (bench.codec.layout)
    auth_byte: int | None = None  # first byte of the SecOC MAC, if the message is secured

    def signal(self, name: str) -> SignalSpec:
        for spec in self.signals:
            if spec.name == name:
                return spec
        raise KeyError(f"message {self.name} has no signal {name!r}")

    @property
    def segments(self) -> tuple[str, ...]:
        """Segments on which this message appears (origin first)."""
        if self.origin == BOTH:
            return SEGMENTS
        return (self.origin,) if self.forwarded_to is None else (self.origin, self.forwarded_to)


class Catalogue:
    """The bench's DBC, loaded in cantools strict mode, indexed by name and identifier."""

    def __init__(self, db: cantools.database.can.Database) -> None:
        self.db = db
        self.node_segments = _node_segments(db)
        specs = [_message_spec(m, self.node_segments) for m in db.messages]
        self.messages: dict[str, MessageSpec] = {m.name: m for m in specs}
        self.by_id: dict[int, MessageSpec] = {m.frame_id: m for m in specs}
        #: (frame id, payload) -> stateless verdict, shared by the receivers (see Receiver)
        self.decode_cache: dict[tuple[int, bytes], tuple] = {}

    @classmethod
    def load(cls, path: str | Path | None = None) -> Catalogue:
        """Load and check the DBC (default: the repository's ``dbc/bench.dbc``)."""
        path = Path(path) if path is not None else default_dbc_path()
        if not path.is_file():
            raise CatalogueError(f"DBC file not found: {path}")
        try:
            db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except Exception as exc:  # cantools raises a variety of parse errors
            raise CatalogueError(f"cannot load DBC {path}: {exc}") from exc
        return cls(db)

    def __getitem__(self, name: str) -> MessageSpec:
        try:
            return self.messages[name]
        except KeyError:
            raise NotInCatalogueError(f"no message {name!r} in the catalogue") from None

    def __iter__(self):
        return iter(self.messages.values())

    def sent_by(self, node: str) -> list[MessageSpec]:
        """Messages whose DBC sender is ``node``."""
        return [m for m in self.messages.values() if m.sender == node]

    def received_by(self, node: str) -> list[MessageSpec]:
        """Messages that list ``node`` as a receiver."""
        return [m for m in self.messages.values() if node in m.receivers]

    def on_segment(self, segment: str) -> list[MessageSpec]:
        """Messages that appear on ``segment`` (sent there or forwarded there)."""
        return [m for m in self.messages.values() if segment in m.segments]

    def status_message(self, node: str) -> MessageSpec | None:
        """The heartbeat message of ``node`` (named ``<Node>Status`` by convention)."""
        spec = self.messages.get(f"{node}Status")
        return spec if spec is not None and spec.sender == node else None

    def names(self, patterns: Iterable[str]) -> list[str]:
        """Expand message families: ``AxleSpeed`` -> ``AxleSpeed1..4``; exact names pass."""
        out: list[str] = []
        for pattern in patterns:
            if pattern in self.messages:
                out.append(pattern)
                continue
            family = [n for n in self.messages if n.rstrip("0123456789") == pattern]
            if not family:
                raise NotInCatalogueError(
                    f"no message or message family {pattern!r} in the catalogue"
                )
            out.extend(family)
        return out


class _NodeSegments(dict[str, str]):
    def __missing__(self, node: str) -> str:
        raise NotInCatalogueError(f"no node {node!r} in the catalogue")


def _node_segments(db: cantools.database.can.Database) -> dict[str, str]:
    segments: dict[str, str] = _NodeSegments()
    for node in db.nodes:
        attribute = node.dbc.attributes.get("BenchSegment") if node.dbc else None
        if attribute is None:
            raise CatalogueError(f"node {node.name} has no BenchSegment attribute")
        choices = attribute.definition.choices
        value = attribute.value
        segments[node.name] = choices[value] if isinstance(value, int) else str(value)
    return segments


def _message_spec(msg: cantools.database.can.Message, node_segments: dict[str, str]) -> MessageSpec:
    names = [s.name for s in msg.signals]
    if names[:2] != [CRC_SIGNAL, COUNTER_SIGNAL]:
        raise CatalogueError(f"{msg.name}: the first signals must be CRC and Counter, got {names}")
    crc, counter = msg.signals[0], msg.signals[1]
    if (crc.start, crc.length, counter.start, counter.length) != (0, 8, 8, 4):
        raise CatalogueError(f"{msg.name}: CRC must be bits 0-7 and Counter bits 8-11")
    if not msg.cycle_time:
        raise CatalogueError(f"{msg.name}: no GenMsgCycleTime")
    if len(msg.senders) != 1:
        raise CatalogueError(f"{msg.name}: exactly one sender expected, got {msg.senders}")
    data_id_attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc else None
    if data_id_attr is None:
        raise CatalogueError(f"{msg.name}: no E2EDataID attribute")
    sender = msg.senders[0]
    receivers = tuple(sorted({r for s in msg.signals for r in s.receivers}))
    origin = node_segments[sender]
    forwarded = None
    if origin != BOTH:
        other = "vehicle" if origin == "plant" else "plant"
        if any(node_segments.get(r) == other for r in receivers):
            forwarded = other
    auth_byte = None
    application = []
    for s in msg.signals[2:]:
        if s.name == AUTH_SIGNAL:
            if (s.start % 8, s.length, s.byte_order) != (0, 24, "little_endian"):
                raise CatalogueError(
                    f"{msg.name}.{AUTH_SIGNAL}: must be 24 little-endian bits on a byte boundary"
                )
            auth_byte = s.start // 8
            continue
        application.append(s)
        if s.minimum is None or s.maximum is None:
            raise CatalogueError(f"{msg.name}.{s.name}: no [min|max] range")
    signals = tuple(
        SignalSpec(
            name=s.name,
            minimum=float(s.minimum),
            maximum=float(s.maximum),
            scale=float(s.scale),
            offset=float(s.offset),
            is_float=bool(s.is_float),
            unit=s.unit or "",
        )
        for s in application
    )
    return MessageSpec(
        name=msg.name,
        frame_id=msg.frame_id,
        length=msg.length,
        cycle_time=msg.cycle_time / 1000.0,
        data_id=int(data_id_attr.value),
        sender=sender,
        receivers=receivers,
        signals=signals,
        origin=origin,
        forwarded_to=forwarded,
        dbc=msg,
        layout=_layout(msg),
        auth_byte=auth_byte,
    )


def _layout(msg: cantools.database.can.Message) -> Layout:
    try:
        return Layout(msg)
    except LayoutError as exc:
        raise CatalogueError(str(exc)) from None
