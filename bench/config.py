"""Reading TOML configuration with errors that name the file and the field.

Every configuration file of the bench (vehicle, scenario) is read through :class:`Table`, so
a typo, a wrong type or a value out of range gives one line such as
``scenario C1.toml: train.initial_speed_kmh: expected a number, got 'fast'``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from bench.errors import ConfigError

__all__ = ["ConfigError", "Table", "load_toml"]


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
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{label}: not valid TOML: {exc}") from None
    return Table(data, label, "")


class Table:
    """A TOML table that remembers where it came from and which keys were read."""

    def __init__(self, data: dict[str, Any], label: str, prefix: str) -> None:
        self.data = data
        self.label = label
        self.prefix = prefix
        self._read: set[str] = set()

    def _where(self, key: str) -> str:
        return f"{self.label}: {self.prefix}{key}"

    def error(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self._where(key)}: {message}")

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        self._read.add(key)
        return self.data.get(key, default)

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        positive: bool = False,
    ) -> float:
        self._read.add(key)
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return float(default)
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if positive and value <= 0:
            raise self.error(key, f"must be positive, got {value:g}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum:g}, got {value:g}")
        if maximum is not None and value > maximum:
            raise self.error(key, f"must be <= {maximum:g}, got {value:g}")
        return value

    def optional_number(self, key: str, **bounds: Any) -> float | None:
        if key not in self.data:
            self._read.add(key)
            return None
        return self.number(key, **bounds)

    def integer(
        self,
        key: str,
        default: int | None = None,
        *,
        minimum: int | None = None,
        maximum: int | None = None,
    ) -> int:
        self._read.add(key)
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.error(key, f"must be <= {maximum}, got {value}")
        return value

    def string(self, key: str, default: str | None = None, *, choices: Iterable[str] = ()) -> str:
        self._read.add(key)
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        options = tuple(choices)
        if options and value not in options:
            raise self.error(key, f"must be one of {', '.join(options)}; got {value!r}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        self._read.add(key)
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def table(self, key: str, *, required: bool = False) -> Table:
        self._read.add(key)
        value = self.data.get(key)
        if value is None:
            if required:
                raise self.error(key, "missing table")
            value = {}
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {value!r}")
        return Table(value, self.label, f"{self.prefix}{key}.")

    def tables(self, key: str) -> list[Table]:
        """An array of tables (``[[key]]``); missing means empty."""
        self._read.add(key)
        value = self.data.get(key, [])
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
