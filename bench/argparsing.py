"""The command-line parser of every bench entry point: argparse, with one-line errors.

A bad option is reported like a bad configuration field, as one line on stderr starting
with ``error:`` and exit status 2, instead of argparse's usage block followed by
``PROG: error: ...``. Subparsers (``bench run``, ``bench sweep``, ...) inherit it.
"""

from __future__ import annotations

import argparse
from typing import NoReturn

from bench.errors import EXIT_USAGE


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        if message.endswith("expected one argument"):  # e.g. --latency -5ms
            message += " (write a value starting with '-' as --option=VALUE)"
        self.exit(EXIT_USAGE, f"error: {self.prog}: {message} (see {self.prog} --help)\n")
