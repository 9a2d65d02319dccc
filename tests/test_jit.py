"""``BENCH_JIT=off``: the kernels run as Python, numba is never imported, and the rig puts
the very frames on the buses that the compiled kernels put there (the smoke run's pinned
digest, in a process of its own, since the switch is read at import)."""

from __future__ import annotations

import os
import subprocess
import sys

from .bench.test_lockstep_regression import PINS
from .conftest import REPO

SMOKE_RUN = """
import sys
from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep
from bench.rig.plan import make_plan
from bench.scenario import load_scenario
from tests.bench.test_lockstep_regression import frames_digest

catalogue = Catalogue.load()
scenario = load_scenario("smoke")
plan = make_plan(scenario, "smoke", scenario.gateway, catalogue, wsp="adaptive")
print(frames_digest(Lockstep(plan, catalogue).run().frames))
print("numba" in sys.modules)
"""


def _python(code: str, jit: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        env={**os.environ, "BENCH_JIT": jit},
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_kernels_as_python_give_the_compiled_frames_without_numba() -> None:
    done = _python(SMOKE_RUN, "off")
    assert done.returncode == 0, done.stderr[-2000:]
    digest, numba_loaded = done.stdout.split()
    assert digest == PINS[("smoke", None, 1.0, "adaptive")]
    assert numba_loaded == "False"


def test_a_bad_switch_is_one_clear_error() -> None:
    done = _python("import plant.node", "fast")
    assert done.returncode != 0
    assert "BENCH_JIT must be 'on' or 'off', got 'fast'" in done.stderr
