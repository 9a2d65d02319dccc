"""Configuration schemas: a dataclass whose fields say how they are read from TOML.

Each configuration (vehicle, scenario, gateway) is a frozen dataclass, and each field that
comes from the file is declared with :func:`setting`: its default and its allowed values
(range, choices, where in the file) live there and nowhere else. :func:`read` fills the
dataclass from a :class:`Table`, so a typo, a wrong type or a value out of range gives one
line such as ``scenario C1.toml: train.initial_speed_kmh: expected a number, got 'fast'``,
and a key no field reads is reported as unknown. The stdlib dataclass is enough for flat
TOML tables of numbers and words and adds no dependency to the node processes.

Field types understood: ``bool``, ``int``, ``float``, ``str``, ``X | None``, ``str | float``
(a word from ``choices`` or a number), ``tuple[X, ...]`` (one value or an array), a nested
schema (a table), ``tuple[Schema, ...]`` (an array of tables); anything else takes a
``parse`` function.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import types
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from bench.errors import ConfigError

__all__ = ["ConfigError", "Rule", "Table", "load_toml", "read", "setting"]

T = TypeVar("T")
_RULE = "bench.config"
MISSING: Any = dataclasses.MISSING


@dataclasses.dataclass(frozen=True)
class Rule:
    """How one field is read: where in the file, and which values are allowed.

    Bounds apply to the value as written in the file; ``file_scale`` is how many file units
    make one field unit (``latency_ms`` for ``latency_s``: 1000), the field holding the file
    value divided by it. ``number_means`` says what a number is where ``choices`` also
    allows words (``"a mass in kg"``); a field typed ``str`` keeps such a number as text.
    ``parse(table, key, default)`` reads a field of a shape of its own.
    """

    key: str = ""  # dotted path in the table; empty: the field's name
    minimum: float | None = None
    maximum: float | None = None
    below: float | None = None  # an exclusive maximum
    positive: bool = False
    choices: tuple[str, ...] = ()
    number_means: str = ""
    file_scale: float = 1.0
    parse: Callable[[Table, str, Any], Any] | None = None

    def problem(self, value: float) -> str | None:
        """What is wrong with a number in file units, or None."""
        if not math.isfinite(value):
            return f"must be finite, got {value}"
        if self.positive and value <= 0:
            return f"must be positive, got {value:g}"
        if self.minimum is not None and value < self.minimum:
            return f"must be >= {self.minimum:g}, got {value:g}"
        if self.maximum is not None and value > self.maximum:
            return f"must be <= {self.maximum:g}, got {value:g}"
        if self.below is not None and not value < self.below:
            return f"must be below {self.below:g}, got {value:g}"
        return None


def setting(
    default: Any = MISSING,
    *,
    default_factory: Callable[[], Any] | Any = MISSING,
    rule: Rule | None = None,
    kw_only: bool | Any = MISSING,
    **bounds: Any,
) -> Any:
    """A dataclass field read from the file: its default and its :class:`Rule`.

    ``rule`` starts from a rule shared by several fields (the wheel radius range);
    ``bounds`` are the rule's own fields (``minimum=0.0, key="driver.lead_in_s"``)."""
    spec = dataclasses.replace(rule or Rule(), **bounds)
    return dataclasses.field(
        default=default,
        default_factory=default_factory,
        kw_only=kw_only,
        metadata={_RULE: spec},
    )


def rule_of(schema: type, name: str) -> Rule:
    """The rule of field ``name`` of ``schema`` (flags check their values with it)."""
    return _fields(schema)[name][0]


def load_toml(path: str | Path, what: str) -> Table:
    """Parse ``path`` as TOML; ``what`` names the kind of file in error messages."""
    path = Path(path)
    label = f"{what} {path.name}"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{what} file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} file {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", label) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", label) from None
    return Table(data, label, "")


def read(schema: type[T], table: Table, **defaults: Any) -> T:
    """An instance of the dataclass ``schema`` from ``table``, every key of it read.

    ``defaults`` replace field defaults that depend on the file (a scenario's name is its
    file's stem) and give the fields not read from the file. A schema may check its fields
    against each other in ``conflict()``, returning ``(field, problem)`` or None.
    """
    values: dict[str, Any] = {}
    subtables: dict[str, Table] = {}
    for name, (rule, hint, default) in _fields(schema).items():
        default = defaults.get(name, default)
        if rule is None:
            if default is not MISSING:
                values[name] = default
            continue
        *path, key = (rule.key or name).split(".")
        where = table
        for part in path:
            dotted = where.prefix + part
            if dotted not in subtables:
                subtables[dotted] = where.table(part)
            where = subtables[dotted]
        values[name] = _value(where, key, hint, rule, default)
    for sub in subtables.values():
        sub.finish()
    table.finish()
    instance = schema(**values)
    conflict = getattr(instance, "conflict", None)
    if conflict is not None and (found := conflict()) is not None:
        raise table.error(*found)
    return instance


@functools.cache
def _fields(schema: type) -> dict[str, tuple[Rule | None, Any, Any]]:
    """``{name: (rule, type, default)}`` of a schema's fields, in declaration order."""
    hints = typing.get_type_hints(schema)
    out = {}
    for f in dataclasses.fields(schema):
        default = f.default
        if default is MISSING and f.default_factory is not MISSING:
            default = f.default_factory()
        out[f.name] = (f.metadata.get(_RULE), hints[f.name], default)
    return out


def _value(t: Table, key: str, hint: Any, rule: Rule, default: Any) -> Any:
    if rule.parse is not None:
        return rule.parse(t, key, default)
    if key not in t:
        t.raw(key)
        if default is MISSING:
            raise t.error(key, "missing table" if _is_schema(hint) else "missing")
        return default
    args = typing.get_args(hint)
    if _is_union(hint) and type(None) in args:  # X | None: present, so an X
        (hint,) = (a for a in args if a is not type(None))
        args = typing.get_args(hint)
    if _is_schema(hint):
        return read(hint, t.table(key))
    if typing.get_origin(hint) is tuple:
        item = args[0]
        if _is_schema(item):
            return tuple(read(item, sub) for sub in t.tables(key)) or default
        return tuple(t.items(key, lambda k, v: _scalar(t, k, v, item, rule)))
    if _is_union(hint) or (hint is str and rule.number_means):
        value = t.word_or_number(key, rule)
        return str(value) if hint is str else value
    return _scalar(t, key, t.raw(key), hint, rule)


def _scalar(t: Table, key: str, value: Any, hint: Any, rule: Rule) -> Any:
    if hint is bool:
        return t.check_boolean(key, value)
    if hint is int:
        return t.check_integer(key, value, rule)
    if hint is float:
        return t.check_number(key, value, rule) / rule.file_scale
    if hint is str:
        return t.check_string(key, value, rule.choices)
    raise TypeError(f"no reader for a field of type {hint!r} (give it a parse function)")


def _is_schema(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


class Table:
    """A TOML table that remembers where it came from and which keys were read."""

    def __init__(self, data: dict[str, Any], label: str, prefix: str) -> None:
        self.data = data
        self.label = label
        self.prefix = prefix
        self._read: set[str] = set()

    def error(self, key: str, message: str) -> ConfigError:
        """A :class:`ConfigError` for ``key`` (empty: this table itself)."""
        return ConfigError(message, self.label, f"{self.prefix}{key}".rstrip("."))

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        self._read.add(key)
        return self.data.get(key, default)

    def number(self, key: str, rule: Rule) -> float:
        """The number at ``key`` (which must be there), checked against ``rule``."""
        return self.check_number(key, self.raw(key), rule)

    def check_number(self, key: str, value: Any, rule: Rule) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"expected a number, got {value!r}")
        value = float(value)
        problem = rule.problem(value)
        if problem is not None:
            raise self.error(key, problem)
        return value

    def check_integer(self, key: str, value: Any, rule: Rule) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        if rule.minimum is not None and value < rule.minimum:
            raise self.error(key, f"must be >= {rule.minimum:g}, got {value}")
        if rule.maximum is not None and value > rule.maximum:
            raise self.error(key, f"must be <= {rule.maximum:g}, got {value}")
        return value

    def check_string(self, key: str, value: Any, choices: Iterable[str] = ()) -> str:
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        options = tuple(choices)
        if options and value not in options:
            raise self.error(key, f"must be one of {', '.join(options)}; got {value!r}")
        return value

    def check_boolean(self, key: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def word_or_number(self, key: str, rule: Rule) -> str | float:
        """A word of ``rule.choices`` or a number within ``rule``'s bounds."""
        value = self.raw(key)
        if isinstance(value, str):
            if value not in rule.choices:
                words = ", ".join(repr(c) for c in rule.choices)
                raise self.error(key, f"must be {words} or {rule.number_means}; got {value!r}")
            return value
        return self.check_number(key, value, rule)

    def items(self, key: str, check: Callable[[str, Any], T]) -> list[T]:
        """One value or an array of them, each passed through ``check(key[i], value)``."""
        value = self.raw(key)
        if not isinstance(value, list):
            return [check(key, value)]
        return [check(f"{key}[{i}]", v) for i, v in enumerate(value)]

    def table(self, key: str) -> Table:
        """The table at ``key``; missing means empty."""
        value = self.raw(key)
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {value!r}")
        return Table(value, self.label, f"{self.prefix}{key}.")

    def tables(self, key: str) -> list[Table]:
        """An array of tables (``[[key]]``); missing means empty."""
        value = self.raw(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(key, "expected an array of tables ([[...]])")
        return [Table(v, self.label, f"{self.prefix}{key}[{i}].") for i, v in enumerate(value)]

    def finish(self) -> None:
        """Every key must have been read: an unknown key is a typo the user wants to hear of."""
        unknown = sorted(set(self.data) - self._read)
        if unknown:
            raise self.error(
                unknown[0],
                "unknown field"
                + (f" (also unknown: {', '.join(unknown[1:])})" if len(unknown) > 1 else ""),
            )
