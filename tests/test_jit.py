"""``BENCH_JIT=off``: the kernels run as Python, numba is never imported, and the rig puts
the very frames on the buses that the compiled kernels put there (the smoke run's pinned
digest, in a process of its own, since the switch is read at import). And compiled: every
kernel a run calls was loaded before its first tick."""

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


#: every rig variant's smoke run, counting each kernel's compiled versions (one per argument
#: types) after the hosts were built (their nodes' ``warm()``) and after the run
NEW_VERSIONS = """
import sys
from dataclasses import replace
from numba.core.registry import CPUDispatcher
from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep
from bench.rig.plan import make_plan
from bench.scenario import load_scenario

def versions():
    out = {}
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] in ("bench", "plant", "brake_unit_emulator", "estimator_node"):
            for obj in vars(module).values():
                if isinstance(obj, CPUDispatcher):
                    out[obj.py_func.__module__ + "." + obj.py_func.__name__] = len(obj.signatures)
    return out

catalogue = Catalogue.load()
base = load_scenario("smoke")
for wsp, method, secoc in (
    ("adaptive", "paper", False), ("classic", "kalman", False), ("off", "fixed-lag", True)
):
    scenario = replace(base, estimator=replace(base.estimator, method=method))
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue, wsp=wsp, secoc=secoc)
    sim = Lockstep(plan, catalogue, secoc_key=bytes(16) if secoc else None)
    before = versions()
    assert before, "no compiled kernel found"
    sim.run()
    new = sorted(k for k, n in versions().items() if n != before.get(k, 0))
    print(wsp, method, "secoc" if secoc else "plain", ",".join(new) or "-")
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


def test_every_kernel_a_run_calls_was_loaded_before_its_first_tick() -> None:
    """A kernel first called in a run with other argument types than its node's ``warm()``
    gave it (a decoded integer, say) is compiled then: seconds on a fresh install, in the
    middle of a real-time run (seen: the brake unit silent past its heartbeat timeout).
    Each WSP, each estimator method, and SecOC once."""
    done = _python(NEW_VERSIONS, "on")
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert len(lines) == 3, done.stdout
    for line in lines:
        assert line.endswith(" -"), f"compiled during the run: {line}"


def test_a_bad_switch_is_one_clear_error() -> None:
    done = _python("import plant.node", "fast")
    assert done.returncode != 0
    assert "BENCH_JIT must be 'on' or 'off', got 'fast'" in done.stderr
