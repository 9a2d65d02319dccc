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
from bench.rig.lockstep import Lockstep
from bench.rig.plan import make_plan
from bench.scenario import load_scenario

PINS = {
    # (scenario, latency ms or None for the scenario's own, noise scale): digest
    ("smoke", None, 1.0): "6df49011c53b4c680d2f7f6e9ec740796b76dffc0ddc6fe641e6702d816ce916",
    ("C1", None, 1.0): "11830dd9e9bb47b3bb937209c05244cbb26073242181acdac22d8e3d699ea5b3",
    ("C4", 50.0, 2.0): "0164bb5da41f2035dd70a4bc9a91ab1f03641ce63bc35a8296109bd3c03e1779",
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
    if latency_ms is not None:  # a sweep point: bench.sweep.point_plan's set-up
        setup = replace(
            setup,
            latency_s=latency_ms / 1e3,
            rules=(),
            noise_scale=setup.noise_scale * noise_scale,
        )
    result = Lockstep(make_plan(scenario, name, setup, catalogue), catalogue).run()
    assert frames_digest(result.frames) == PINS[(name, latency_ms, noise_scale)]
