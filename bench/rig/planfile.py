"""The rig plan on disk, for the node processes of one run.

The supervisor writes the plan into the run directory before it starts anything; every
node process of the run (started by the supervisor, or by a compose agent that found the
run's invitation) reads it back and builds its host with :func:`bench.rig.hosts.build_host`,
the function the lock-step uses. So a process runs exactly the node of the plan, whatever
made the plan (a scenario file, flags over it, a sweep point, another vehicle), and no
setting travels as a command-line flag.

The file is a pickle: the run's own processes, from the same installation, read what
their supervisor wrote. Do not load a plan file from anywhere else.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

from bench.errors import ConfigError
from bench.rig.plan import RigPlan

PLAN_FILE = "plan.pickle"
#: bumped when RigPlan changes shape: a node refuses a plan of another format
FORMAT = "rig plan 1"


def write_plan(plan: RigPlan, run_dir: Path) -> Path:
    """Write ``plan`` into ``run_dir`` atomically (no process reads half a plan); its path."""
    path = run_dir / PLAN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(pickle.dumps({"format": FORMAT, "plan": plan}, pickle.HIGHEST_PROTOCOL))
    os.replace(tmp, path)
    return path


def load_plan(path: Path) -> RigPlan:
    """The plan written by :func:`write_plan` (a ConfigError naming the file if it cannot be)."""
    label = f"rig plan {path}"
    try:
        data = pickle.loads(path.read_bytes())
    except FileNotFoundError:
        raise ConfigError("not found: a node process reads its run's plan", label) from None
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
        raise ConfigError(f"unreadable ({type(exc).__name__}: {exc})", label) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ConfigError(f"is {found!r}, this bench reads {FORMAT!r}", label)
    plan = data.get("plan")
    if not isinstance(plan, RigPlan):
        raise ConfigError(f"holds a {type(plan).__name__}, not a rig plan", label)
    return plan
