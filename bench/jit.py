"""How the bench compiles its kernels: ``@kernel`` is numba's ``njit`` with the cache on.

Compiled once per source version and kept in ``__pycache__`` beside the source (or numba's
user cache where that is read-only), so a node process starts on machine code instead of
compiling it. The code is compiled for a generic x86-64 CPU unless ``NUMBA_CPU_NAME`` says
otherwise: a cache made on one machine (a Docker image's build, the host of a VM) then
serves any other, where code tuned to the building CPU would be compiled again. The
kernels are scalar loops, which gain nothing measurable from the host's vector units.

``BENCH_JIT=off`` runs the same kernels as plain Python and never imports numba: about
the speed of the bench before it was compiled, but a process starts without numba's
import and cache load (0.5-1 s of CPU here, 15-20 s on an emulated CPU such as the
SocketCAN lane's VM), and a debugger steps through the kernels.

Every module with compiled code imports numba through here, so this setting is made
before numba reads its configuration.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable)

_MODE = os.environ.get("BENCH_JIT", "on").strip().lower()
if _MODE not in ("on", "off"):
    raise ImportError(f"BENCH_JIT must be 'on' or 'off', got {os.environ['BENCH_JIT']!r}")

#: the kernels are compiled (True) or run as Python (``BENCH_JIT=off``)
COMPILED = _MODE == "on"

if COMPILED:
    os.environ.setdefault("NUMBA_CPU_NAME", "generic")
    from numba import njit

    kernel = njit(cache=True)
else:

    def kernel(function: F) -> F:
        """``BENCH_JIT=off``: the kernel as written."""
        return function


__all__ = ["COMPILED", "kernel"]
