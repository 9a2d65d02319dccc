"""Where the bench finds its data files (the DBC lives at the top of the repository)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

#: Top of the source tree: the packages are installed editable from here.
REPO_ROOT = Path(__file__).resolve().parent.parent


def default_dbc_path() -> Path:
    """The message catalogue: ``$BENCH_DBC`` if set, else ``dbc/bench.dbc`` of this tree."""
    override = os.environ.get("BENCH_DBC")
    return Path(override) if override else REPO_ROOT / "dbc" / "bench.dbc"


def give_to_owner_of_parent(path: Path) -> None:
    """Files made as root under a directory a user owns go to that user (a bench run in a
    container writes into the user's ./runs as root). Anything else is left as it is."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0 or not path.exists():
        return
    owner = path.resolve().parent.stat()
    if owner.st_uid == 0:
        return
    for item in [path, *path.rglob("*")]:
        with contextlib.suppress(OSError):
            os.chown(item, owner.st_uid, owner.st_gid, follow_symlinks=False)
