"""Regression pins: a refactor must not change what the lock-step puts on the buses.

Each digest is the SHA-256 of every frame of both segments (time stamp, identifier,
payload) of one seeded lock-step run. A change of behaviour that is meant (a new default
WSP, a new signal) updates the digest in the same commit and says why there; anything else
that changes it is a regression.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

import pytest

from bench.codec import Catalogue
from bench.lockstep import Lockstep
from bench.scenario import load_scenario
from bench.supervisor import loop_delay

PINS = {
    # (scenario, latency ms or None for the scenario's own, noise scale): digest
    ("smoke", None, 1.0): "7dd1e9ba4fb066b961c09e11d31b3fcdc8d9eb5835326f0f4a71fc7d4413590d",
    ("C1", None, 1.0): "3eacf336e2cb1e150683638e962324db520c6150fba2e60cf479e18a3e4c66d8",
    ("C4", 50.0, 2.0): "b1ff3bb64effe88e39521ffa4b2aaad479e2861049b194c8bda639798c469cd4",
}


def frames_digest(frames: dict[str, list[tuple[float, int, bytes]]]) -> str:
    h = hashlib.sha256()
    for segment in ("plant", "vehicle"):
        for ts, fid, data in frames[segment]:
            h.update(repr(ts).encode())
            h.update(fid.to_bytes(4, "little"))
            h.update(data)
    return h.hexdigest()


@pytest.mark.parametrize(("name", "latency_ms", "noise_scale"), list(PINS))
def test_lockstep_frames_are_pinned(
    catalogue: Catalogue, name: str, latency_ms: float | None, noise_scale: float
) -> None:
    scenario = load_scenario(name)
    setup = scenario.gateway
    if latency_ms is not None:  # a sweep point: bench.sweep.run_point's set-up
        setup = replace(
            setup,
            latency_s=latency_ms / 1e3,
            rules=(),
            noise_scale=setup.noise_scale * noise_scale,
        )
    result = Lockstep(scenario, setup, catalogue, loop_delay(catalogue, setup)).run()
    assert frames_digest(result.frames) == PINS[(name, latency_ms, noise_scale)]
