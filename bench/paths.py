"""Where the bench finds its data files (the DBC lives at the top of the repository)."""

from __future__ import annotations

import os
from pathlib import Path

#: Top of the source tree: the packages are installed editable from here.
REPO_ROOT = Path(__file__).resolve().parent.parent


def default_dbc_path() -> Path:
    """The message catalogue: ``$BENCH_DBC`` if set, else ``dbc/bench.dbc`` of this tree."""
    override = os.environ.get("BENCH_DBC")
    return Path(override) if override else REPO_ROOT / "dbc" / "bench.dbc"
