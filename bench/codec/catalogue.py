"""The message catalogue: what the DBC says, in the shape the bench needs it.

Everything about a message's layout, period, E2E data ID, who sends it and what the codes
of its enumerated signals mean comes from ``dbc/bench.dbc`` through cantools; nothing here
restates it.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cantools
import cantools.database

from bench.codec.kernels import LayoutError, MessageCodec, message_codec
from bench.errors import BenchError
from bench.paths import default_dbc_path

#: The ``BenchSegment`` of a node on every segment (the gateway, the recorder); the other
#: values of that attribute's definition are the segments, in the DBC's order.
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
    #: segments on which it appears, origin first (every segment for the gateway's own)
    segments: tuple[str, ...]
    dbc: cantools.database.can.Message
    codec: MessageCodec  # its fields and ranges as tables for the codec's kernels
    auth_byte: int | None = None  # first byte of the SecOC MAC, if the message is secured

    def signal(self, name: str) -> SignalSpec:
        for spec in self.signals:
            if spec.name == name:
                return spec
        raise KeyError(f"message {self.name} has no signal {name!r}")


class Catalogue:
    """The bench's DBC, loaded in cantools strict mode, indexed by name and identifier."""

    def __init__(self, db: cantools.database.can.Database) -> None:
        self.db = db
        #: the bus segments, from the choices of the DBC's ``BenchSegment`` node attribute
        self.segments: tuple[str, ...] = _segments(db)
        self.node_segments = _node_segments(db)
        specs = [_message_spec(m, self.node_segments, self.segments) for m in db.messages]
        self.messages: dict[str, MessageSpec] = {m.name: m for m in specs}
        self.by_id: dict[int, MessageSpec] = {m.frame_id: m for m in specs}
        #: (message family, signal) -> the codes of its VAL_ table (see :meth:`choices`)
        self.enumerations: dict[tuple[str, str], type[enum.IntEnum]] = _enumerations(db)
        self._choices = dict(self.enumerations)
        for m in specs:
            for s in m.signals:
                bus = self.enumerations.get((family_of(m.name), s.name))
                if bus is not None:
                    self._choices[m.name, s.name] = bus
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

    def choices(self, message: str, signal: str) -> type[enum.IntEnum]:
        """The codes of an enumerated signal, as an IntEnum generated from its VAL_ table at
        load (labels in UPPER_SNAKE: ``NoPulse`` -> ``NO_PULSE``). ``message`` may name a
        family (``AxleSpeed``): its messages share one table."""
        try:
            return self._choices[message, signal]
        except KeyError:
            raise NotInCatalogueError(
                f"no enumerated signal {message}.{signal} (a signal with a VAL_ table) "
                "in the catalogue"
            ) from None

    def code(self, message: str, signal: str, name: str) -> int:
        """The bus code of VAL_ entry ``name`` (UPPER_SNAKE) of an enumerated signal."""
        bus = self.choices(message, signal)
        try:
            return int(bus[name])
        except KeyError:
            known = ", ".join(bus.__members__)
            raise NotInCatalogueError(
                f"{message}.{signal} has no VAL_ entry {name} (it has {known})"
            ) from None

    def encode_map(
        self,
        message: str,
        signal: str,
        core: type[enum.Enum],
        *,
        unpublished: Iterable[enum.Enum] = (),
    ) -> dict[enum.Enum, int]:
        """Member of a core's own enum -> bus code of ``message.signal``, matched by name
        (see :func:`encode_map`): built once when a node is bound, a dict lookup per frame."""
        return encode_map(self.choices(message, signal), core, unpublished=unpublished)

    def decode_map(self, message: str, signal: str, core: type[enum.Enum]) -> dict[int, enum.Enum]:
        """Bus code of ``message.signal`` -> member of a core's own enum (see
        :func:`decode_map`)."""
        return decode_map(self.choices(message, signal), core)

    def segments_of(self, node: str) -> tuple[str, ...]:
        """The segments ``node`` sits on: its own, or every one for a node on ``both``."""
        segment = self.node_segments[node]
        return self.segments if segment == BOTH else (segment,)

    def sent_by(self, node: str) -> list[MessageSpec]:
        """Messages whose DBC sender is ``node``."""
        return [m for m in self.messages.values() if m.sender == node]

    def received_by(self, node: str) -> list[MessageSpec]:
        """Messages that list ``node`` as a receiver."""
        return [m for m in self.messages.values() if node in m.receivers]

    def on_segment(self, segment: str) -> list[MessageSpec]:
        """Messages that appear on ``segment`` (sent there or forwarded there)."""
        return [m for m in self.messages.values() if segment in m.segments]

    def period(self, family: str) -> float:
        """The cycle time (s) the messages of ``family`` share (``AxleSpeed``: AxleSpeed1..n,
        or a message's own name): the sample period of the signals they carry."""
        cycles = {m.cycle_time for m in self.messages.values() if family_of(m.name) == family}
        if not cycles and family in self.messages:
            cycles = {self.messages[family].cycle_time}
        if len(cycles) != 1:
            problem = "no such message" if not cycles else f"cycle times differ: {sorted(cycles)}"
            raise CatalogueError(f"{family}: {problem}")
        return cycles.pop()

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
            family = [n for n in self.messages if family_of(n) == pattern]
            if not family:
                raise NotInCatalogueError(
                    f"no message or message family {pattern!r} in the catalogue"
                )
            out.extend(family)
        return out


def family_of(message: str) -> str:
    """The family of a numbered message (``AxleSpeed3`` -> ``AxleSpeed``); others are their
    own family."""
    return message.rstrip("0123456789")


def member_name(label: str) -> str:
    """A VAL_ label as an enum member name: ``NoPulse`` -> ``NO_PULSE``."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", label).upper()


_MEMBER = re.compile(r"[A-Z][A-Z0-9_]*")


def _enumerations(
    db: cantools.database.can.Database,
) -> dict[tuple[str, str], type[enum.IntEnum]]:
    """One IntEnum per (family, signal) with a VAL_ table; the messages of a family must
    agree on it, and its codes must be exactly the signal's DBC range, so that the
    receiver's range check lets through only codes with a name."""
    tables: dict[tuple[str, str], tuple[str, dict[int, str] | None]] = {}
    for msg in db.messages:
        for sig in msg.signals:
            choices = sig.choices or {}
            table = {int(code): str(label) for code, label in choices.items()} or None
            key = (family_of(msg.name), sig.name)
            first = tables.setdefault(key, (msg.name, table))
            if first[1] != table:
                raise CatalogueError(
                    f"{msg.name}.{sig.name}: VAL_ table differs from that of {first[0]}"
                )
            if table is not None:
                _check_enumerated(msg.name, sig, table)
    return {
        key: _bus_enum(f"{key[0]}.{key[1]}", table)
        for key, (_, table) in tables.items()
        if table is not None
    }


def _check_enumerated(
    message: str, sig: cantools.database.can.Signal, table: dict[int, str]
) -> None:
    where = f"{message}.{sig.name}"
    if sig.is_float or sig.scale != 1 or sig.offset != 0:
        raise CatalogueError(f"{where}: an enumerated signal must be an integer of scale 1")
    if sig.minimum is None or sig.maximum is None:
        raise CatalogueError(f"{where}: no [min|max] range")
    span = set(range(int(sig.minimum), int(sig.maximum) + 1))
    if set(table) != span:
        raise CatalogueError(
            f"{where}: VAL_ codes {sorted(table)} are not its range "
            f"[{sig.minimum:g}|{sig.maximum:g}]"
        )


def _bus_enum(name: str, table: dict[int, str]) -> type[enum.IntEnum]:
    members = {}
    for code, label in sorted(table.items()):
        member = member_name(label)
        if not _MEMBER.fullmatch(member) or member in members:
            raise CatalogueError(f"{name}: VAL_ label {label!r} is not a distinct identifier")
        members[member] = code
    return enum.IntEnum(name, members)


class _NodeSegments(dict[str, str]):
    def __missing__(self, node: str) -> str:
        raise NotInCatalogueError(f"no node {node!r} in the catalogue")


def _segments(db: cantools.database.can.Database) -> tuple[str, ...]:
    definition = (db.dbc.attribute_definitions if db.dbc else {}).get("BenchSegment")
    choices = tuple(definition.choices or ()) if definition is not None else ()
    segments = tuple(c for c in choices if c != BOTH)
    if not segments:
        raise CatalogueError(
            "no segments: the DBC needs a node attribute BenchSegment, an ENUM of the segment "
            f'names and "{BOTH}"'
        )
    return segments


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


def _message_spec(
    msg: cantools.database.can.Message,
    node_segments: dict[str, str],
    all_segments: tuple[str, ...],
) -> MessageSpec:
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
        others = sorted(
            {node_segments.get(r) for r in receivers} - {origin, BOTH, None},
            key=all_segments.index,
        )
        if len(others) > 1:
            raise CatalogueError(
                f"{msg.name}: receivers on {' and '.join(others)}: the gateway carries a "
                "message from its sender's segment to one other segment"
            )
        forwarded = others[0] if others else None
    on = all_segments if origin == BOTH else (origin,) if forwarded is None else (origin, forwarded)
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
    data_id = int(data_id_attr.value)
    try:
        codec = message_codec(
            msg, signals, data_id, crc=CRC_SIGNAL, counter=COUNTER_SIGNAL, auth=AUTH_SIGNAL
        )
    except LayoutError as exc:
        raise CatalogueError(str(exc)) from None
    return MessageSpec(
        name=msg.name,
        frame_id=msg.frame_id,
        length=msg.length,
        cycle_time=msg.cycle_time / 1000.0,
        data_id=data_id,
        sender=sender,
        receivers=receivers,
        signals=signals,
        origin=origin,
        forwarded_to=forwarded,
        segments=on,
        dbc=msg,
        codec=codec,
        auth_byte=auth_byte,
    )


# -- a core's own enums against the VAL_ tables ---------------------------------------------
#
# The pure cores (plant, brake unit, estimator) name their concepts, a valve position or an
# FSM state, with enums whose values mean nothing on the bus; the codes are the DBC's. A node
# adapter builds these maps once, when its host binds it, so a core member the VAL_ table
# lacks is an error at start-up, not at the first frame. Member names match the catalogue's
# (VAL_ labels in UPPER_SNAKE, see Catalogue.choices).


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
