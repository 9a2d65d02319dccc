"""The bench's error tree: everything a user can fix is a :class:`BenchError`.

Each entry point is wrapped in :func:`entry_point`, the one place a ``BenchError`` is
caught: it prints ``error: <message>`` (one line, exit status 2), so every child's message
names what to fix: the file and field (:class:`ConfigError`), the flag
(:class:`UsageError`), the DBC, the bus, the run directory. Anything else escaping an
entry point is a bug and keeps its traceback.

The children raised for a bad value are also ``ValueError`` (and bus failures
``RuntimeError``), so code that validates numbers can catch them the way Python does.
Their ``args`` are their constructor's arguments, so they survive pickling (a sweep's
worker processes send them back).
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import ParamSpec

#: Exit status of a command given something it cannot use (a file, a flag, a bus).
EXIT_USAGE = 2

P = ParamSpec("P")


class BenchError(Exception):
    """Something the user can fix; the message says what and where, in one line."""


class ConfigError(BenchError, ValueError):
    """A configuration file is missing, unreadable or has a bad field.

    ``file`` names the file as messages do (``scenario C1.toml``), ``field`` the dotted
    path of the field in it (``gateway.rule[0].latency_ms``); either may be empty when the
    problem is the file itself or a name that found no file.
    """

    def __init__(self, problem: str, file: str = "", field: str = "") -> None:
        super().__init__(problem, file, field)
        self.problem = problem
        self.file = file
        self.field = field

    def __str__(self) -> str:
        return ": ".join(part for part in (self.file, self.field, self.problem) if part)


class UsageError(BenchError, ValueError):
    """A command-line flag has a bad value or does not go with the others.

    The message is ``flag`` followed by ``problem``: ``--time-scale must be in (0, 1]``.
    """

    def __init__(self, flag: str, problem: str) -> None:
        super().__init__(flag, problem)
        self.flag = flag
        self.problem = problem

    def __str__(self) -> str:
        return f"{self.flag} {self.problem}"


class OutputError(BenchError):
    """A file or directory the bench was told to write cannot be written."""


def fail(message: str, code: int = 1) -> int:
    """One clear line on stderr, no traceback; returns ``code`` for the caller to exit with."""
    print(f"error: {message}", file=sys.stderr)
    return code


def entry_point(main: Callable[P, int]) -> Callable[P, int]:
    """``main`` reporting a :class:`BenchError` as one ``error:`` line and exit status 2."""

    @functools.wraps(main)
    def run(*args: P.args, **kwargs: P.kwargs) -> int:
        try:
            return main(*args, **kwargs)
        except BenchError as exc:
            return fail(str(exc), EXIT_USAGE)

    return run
