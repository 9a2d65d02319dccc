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

# AdhesionEstimate grew to 8 bytes (Observable, Lag, a 2-bit Method) for the fixed-lag
# method, and the estimator sends AdhesionAvailableEstimate: every other frame of these runs
# is unchanged (checked bit for bit against the earlier code when the pins were updated)
PINS = {
    # (scenario, latency ms or None for the scenario's own, noise scale, WSP): digest
    ("smoke", None, 1.0, "adaptive"): (
        "9cfdcc2338f1c73cc2c4100623db87242716bc75a20a9c4416120e7625ac421c"
    ),
    ("C1", None, 1.0, "adaptive"): (
        "f1cbec6ccac9d7655e1a6f28e59c6bea89e4c0aff3f1380368882e45798e5b08"
    ),
    ("C4", 50.0, 2.0, "adaptive"): (
        "ad9782547c48f1436dc3f5c57634545d45bfc05a717299584de1144f0d4f29dc"
    ),
    # the classic WSP: the frames it gave before the adaptive one came, bit for bit, plus the
    # plant's GroundTruthAvailable (checked against the earlier code when the pin was made)
    ("C1", None, 1.0, "classic"): (
        "017ac5f0951f409c6e18158f0191697ec84e1abddbcbeae413853a5c888dab3f"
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


def _pins() -> list:
    """The smoke run's pin in the default run; the whole stops' in the acceptance lane."""
    return [
        pytest.param(*key, marks=() if key[0] == "smoke" else pytest.mark.acceptance)
        for key in PINS
    ]


@pytest.mark.parametrize(("name", "latency_ms", "noise_scale", "wsp"), _pins())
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
