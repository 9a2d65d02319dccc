"""Impairment flags, shared by ``python -m bench.gateway`` and ``bench run``.

They override the scenario's ``[gateway]`` table for both directions and every forwarded
message (per-direction, per-message rules live in the scenario's ``[[gateway.rule]]``).
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from dataclasses import replace

from bench.config import Rule, rule_of
from bench.gateway.setup import NOISE_SIGMA, GatewaySetup

_DURATION = re.compile(r"^\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+|nan|inf))\s*(ms|s)\s*$")


def duration(text: str) -> float:
    """``100ms`` or ``0.1s`` -> seconds (a unit is required: a bare number is ambiguous)."""
    match = _DURATION.match(text)
    if not match:
        raise argparse.ArgumentTypeError(
            f"expected a duration with a unit such as 100ms or 0.1s, got {text!r}"
        )
    value = float(match.group(1))
    return value / 1e3 if match.group(2) == "ms" else value


def number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _check(rule: Rule, value: float, text: str, name: str) -> None:
    """``value`` (in the field's unit) within ``rule``, which bounds it in file units."""
    problem = rule.problem(value * rule.file_scale)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{problem} ({rule.key or name} from {text!r})")


def knob(name: str, parse: Callable[[str], float] = number) -> Callable[[str], float]:
    """The argparse type of the flag for ``GatewaySetup.name``: read by ``parse``, checked
    against the range the scenario's ``[gateway]`` table has for it."""
    rule = rule_of(GatewaySetup, name)

    def convert(text: str) -> float:
        value = parse(text)
        _check(rule, value, text, name)
        return value

    return convert


def burst(text: str) -> tuple[float, int]:
    """``P:LEN``: a burst of LEN frames starts with probability P per frame."""
    p, sep, length = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected PROBABILITY:LENGTH, got {text!r}")
    try:
        frames = int(length)
    except ValueError:
        raise argparse.ArgumentTypeError(f"burst length must be an integer: {text!r}") from None
    _check(rule_of(GatewaySetup, "burst_length"), frames, text, "burst_length")
    return knob("burst_probability")(p), frames


def noise(text: str) -> tuple[str, float]:
    """``MESSAGE[.SIGNAL]=SIGMA`` in the signal's physical unit."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected MESSAGE.SIGNAL=SIGMA, got {text!r}")
    try:
        sigma = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"noise sigma must be a number: {text!r}") from None
    _check(NOISE_SIGMA, sigma, text, "noise sigma")
    return key, sigma


def add_impairment_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("impairment (override the scenario's [gateway])")
    group.add_argument(
        "--latency", type=knob("latency_s", duration), help="one-way latency, e.g. 100ms"
    )
    group.add_argument(
        "--jitter",
        type=knob("jitter_s", duration),
        help="Gaussian jitter sigma (truncated at 3 sigma), e.g. 5ms",
    )
    group.add_argument("--drop", type=knob("drop"), help="loss probability per frame")
    group.add_argument(
        "--burst",
        type=burst,
        metavar="P:LEN",
        help="burst loss: a burst of LEN frames starts with probability P",
    )
    group.add_argument("--duplicate", type=knob("duplicate"), help="duplication probability")
    group.add_argument("--reorder", type=knob("reorder"), help="probability a frame is overtaken")
    group.add_argument(
        "--corrupt", type=knob("corrupt"), help="probability of one flipped bit (fails the CRC)"
    )
    group.add_argument(
        "--noise",
        type=noise,
        action="append",
        metavar="MSG.SIG=SIGMA",
        help="Gaussian noise on a signal, physical units (repeatable; replaces "
        "the scenario's noise table), e.g. AxleSpeed.Omega=0.05",
    )
    group.add_argument("--noise-scale", type=knob("noise_scale"), help="multiply every noise sigma")


def apply_impairment_arguments(setup: GatewaySetup, args: argparse.Namespace) -> GatewaySetup:
    changes: dict[str, object] = {}
    if args.latency is not None:
        changes["latency_s"] = args.latency
    if args.jitter is not None:
        changes["jitter_s"] = args.jitter
    for name in ("drop", "duplicate", "reorder", "corrupt"):
        value = getattr(args, name)
        if value is not None:
            changes[name] = value
    if args.burst is not None:
        changes["burst_probability"], changes["burst_length"] = args.burst
    if args.noise:
        changes["noise"] = tuple(args.noise)
    if args.noise_scale is not None:
        changes["noise_scale"] = args.noise_scale
    return replace(setup, **changes)
