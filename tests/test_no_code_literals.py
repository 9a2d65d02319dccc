"""No Python module writes the integer code of a DBC-enumerated signal: codes come from the
catalogue (VAL_ tables), by name.

The check reads every module of the repository (syntax only, nothing is imported) and flags
the shapes a re-declared code takes: an integer given to an enumerated signal (``{"Mode":
2}``, ``ValveState=0``) or compared with one (``s["ValveState"] == 2``), a constant named
after a VAL_ entry holding its code (``VENT = 2``, ``SENSOR_FAULT = 2``, enum members), and
a table between entry names and their codes (``{"release": 0, "service": 1}``).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from bench.codec import Catalogue
from bench.codec.catalogue import member_name

from .conftest import REPO

SOURCES = ("bench", "plant", "brake_unit_emulator", "estimator_node", "benchmarks", "tests")
#: Modules whose owners wire the catalogue in themselves (remove an entry once it is clean).
PENDING: dict[str, str] = {}


def _modules() -> Iterator[Path]:
    for top in SOURCES:
        yield from sorted((REPO / top).rglob("*.py"))


class _Codes:
    """What the catalogue enumerates: the signal names, and per VAL_ entry name its codes,
    each with the words that may prefix a constant of it (``SENSOR`` for ``SENSOR_FAULT``:
    the words of the message family and the signal)."""

    def __init__(self, catalogue: Catalogue) -> None:
        self.signals = {signal for _, signal in catalogue.enumerations}
        self.entries: dict[str, list[tuple[int, set[str]]]] = {}
        for (family, signal), bus in catalogue.enumerations.items():
            words = set(member_name(family).split("_")) | set(member_name(signal).split("_"))
            words |= {member_name(family), member_name(signal)}
            for member in bus:
                self.entries.setdefault(member.name, []).append((int(member), words))

    def named_code(self, name: str, value: int) -> bool:
        """``name`` is an entry, or ``<WORD>_<entry>``, whose code is ``value``."""
        for entry, codes in self.entries.items():
            if name == entry:
                return any(code == value for code, _ in codes)
            prefix = name.removesuffix(f"_{entry}")
            if prefix != name and any(code == value and prefix in w for code, w in codes):
                return True
        return False


def _int(node: ast.AST | None) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    return None


def _str(node: ast.AST | None) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    return None


def _signal_of(node: ast.AST) -> str | None:
    """The signal name of ``x["Name"]`` or ``int(x["Name"])``."""
    if isinstance(node, ast.Call) and len(node.args) == 1 and not node.keywords:
        node = node.args[0]
    return _str(node.slice) if isinstance(node, ast.Subscript) else None


def _assigned(node: ast.AST) -> Iterator[tuple[str, ast.AST]]:
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    for target in targets:
        if isinstance(target, ast.Name):
            yield target.id, node.value
        elif isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
            for name, value in zip(target.elts, node.value.elts, strict=False):
                if isinstance(name, ast.Name):
                    yield name.id, value


def re_declared(tree: ast.AST, codes: _Codes) -> Iterator[tuple[int, str]]:
    """(line, what) for each integer code written in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            named = 0
            for key, value in zip(node.keys, node.values, strict=True):
                if _str(key) in codes.signals and _int(value) is not None:
                    yield node.lineno, f"{_str(key)}: {_int(value)}"
                for name, code in ((_str(key), _int(value)), (_str(value), _int(key))):
                    if (
                        name is not None
                        and code is not None
                        and codes.named_code(name.upper(), code)
                    ):
                        named += 1
            if named >= 2:
                yield node.lineno, "a table of entry names and their codes"
        elif isinstance(node, ast.Call):
            for keyword in node.keywords:
                if keyword.arg in codes.signals and _int(keyword.value) is not None:
                    yield node.lineno, f"{keyword.arg}={_int(keyword.value)}"
        elif isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            signals = [s for s in map(_signal_of, sides) if s in codes.signals]
            if signals and any(_int(side) is not None for side in sides):
                yield node.lineno, f"{signals[0]} compared with an integer"
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            for name, value in _assigned(node):
                code = _int(value)
                if name.isupper() and code is not None and codes.named_code(name, code):
                    yield node.lineno, f"{name} = {code}"


@pytest.fixture(scope="module")
def findings(catalogue: Catalogue) -> dict[str, list[tuple[int, str]]]:
    codes = _Codes(catalogue)
    out = {}
    for path in _modules():
        found = sorted(re_declared(ast.parse(path.read_text(), str(path)), codes))
        if found:
            out[path.relative_to(REPO).as_posix()] = found
    return out


def test_no_module_re_declares_a_bus_code(findings) -> None:
    clean = {path: found for path, found in findings.items() if path not in PENDING}
    assert not clean, "integer codes of enumerated signals (use the catalogue):\n" + "\n".join(
        f"  {path}:{line}: {what}" for path, found in clean.items() for line, what in found
    )


def test_pending_modules_are_still_pending(findings) -> None:
    done = [path for path in PENDING if path not in findings]
    assert not done, f"no codes left in {done}: remove them from PENDING"


@pytest.mark.parametrize(
    "source",
    [
        'x = {"Mode": 2, "Demand": 0.0}',
        "f(ValveState=0)",
        'ok = int(s["SensorStatus"]) != 2',
        'v = s["ValveState"] == 2',
        "VENT = 2",
        "SENSOR_FAULT = 2",
        "FILL, HOLD, VENT = 0, 1, 2",
        "class Mode(IntEnum):\n    RELEASE = 0\n    SERVICE = 1",
        'MODE_CODE = {"release": 0, "service": 1, "emergency": 2}',
        'names = {0: "release", 1: "service"}',
    ],
)
def test_the_check_catches_the_usual_shapes(catalogue: Catalogue, source: str) -> None:
    assert list(re_declared(ast.parse(source), _Codes(catalogue)))


@pytest.mark.parametrize(
    "source",
    [
        'x = {"WspActive": 0, "Valid": 1}',
        "HOLDING = 1",
        'code = catalogue.code("AxleSpeed", "SensorStatus", "FAULT")',
        "VENT = Valve.VENT",
        "retries = {'ok': 0}",
        "EXIT_OK = 0",
    ],
)
def test_the_check_leaves_other_integers_alone(catalogue: Catalogue, source: str) -> None:
    assert not list(re_declared(ast.parse(source), _Codes(catalogue)))
