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
# method: every other frame of these runs is unchanged (checked bit for bit when the pins
# were updated; the EstimatorStatus frames change only through the estimator's frames)
PINS = {
    # (scenario, latency ms or None for the scenario's own, noise scale, WSP): digest
    ("smoke", None, 1.0, "adaptive"): (
        "cc21347e45065e3b3ee900138dad64c4fe4f1301ad99790c2c2d739a814fac56"
    ),
    ("C1", None, 1.0, "adaptive"): (
        "3e36046cd1700c5803eef9dec753b2456a38fdd040c724fb2b98ec77406037f3"
    ),
    ("C4", 50.0, 2.0, "adaptive"): (
        "8f3de51120ba0e3401921f680ec7cc7a2baf0a527ef11905dde2834ee68b0a8b"
    ),
    # the classic WSP: the frames it gave before the adaptive one came, bit for bit, plus the
    # plant's GroundTruthAvailable (checked against the earlier code when the pin was made)
    ("C1", None, 1.0, "classic"): (
        "ff920a93700ceb31755927e39cf83dc8de580f859892c74dddef735c28fed7a6"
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
