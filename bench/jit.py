"""How the bench compiles its kernels: ``@kernel`` is numba's ``njit`` with the cache on.

Compiled once per source version and kept in ``__pycache__`` beside the source (or numba's
user cache where that is read-only), so a node process starts on machine code instead of
compiling it. The code is compiled for a generic x86-64 CPU unless ``NUMBA_CPU_NAME`` says
otherwise: a cache made on one machine (a Docker image's build, the host of a VM) then
serves any other, where code tuned to the building CPU would be compiled again. The
kernels are scalar loops, which gain nothing measurable from the host's vector units.

Every module with compiled code imports numba through here, so this setting is made
before numba reads its configuration.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_CPU_NAME", "generic")

from numba import njit

kernel = njit(cache=True)

__all__ = ["kernel"]
