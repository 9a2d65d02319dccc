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
    # (scenario, latency ms or None for the scenario's own, noise scale, WSP): digest
    ("smoke", None, 1.0, "adaptive"): (
        "1b9e8ff7cccc2e259b6d6d61fbcdf6822a08e010e5f50d7f9e76530e731ca55d"
    ),
    ("C1", None, 1.0, "adaptive"): (
        "8845cf8cd1899fa351dfa371e32c88e07b760e7fa5b719aef9167a9659bd66f1"
    ),
    ("C4", 50.0, 2.0, "adaptive"): (
        "8147c33653671619a1f2724d69ab51723f3c78d5082aaad882d8a05d21edcb4a"
    ),
    # the classic WSP: the frames it gave before the adaptive one came, bit for bit, plus the
    # plant's GroundTruthAvailable (checked against the earlier code when the pin was made)
    ("C1", None, 1.0, "classic"): (
        "0a5b90b237156da31e855890edf34294c5dae53a1b0fdc34cf45de63794c9243"
    ),
}


def frames_digest(frames: dict[str, list[tuple[float, int, bytes]]]) -> str:
    h = hashlib.sha256()
    for segment in ("plant", "vehicle"):
        for ts, fid, data in frames[segment]:
            h.update(repr(ts).encode())
            h.update(fid.to_bytes(4, "little"))
            h.update(data)
    return h.hexdigest()


@pytest.mark.parametrize(("name", "latency_ms", "noise_scale", "wsp"), list(PINS))
def test_lockstep_frames_are_pinned(
    catalogue: Catalogue, name: str, latency_ms: float | None, noise_scale: float, wsp: str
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
    plan = make_plan(scenario, name, setup, catalogue, wsp=wsp)
    result = Lockstep(plan, catalogue).run()
    assert frames_digest(result.frames) == PINS[(name, latency_ms, noise_scale, wsp)]
