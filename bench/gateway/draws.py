"""``random.Random``'s draws inside compiled code, from the generator's own words.

The gateway's impairment runs as a kernel, but its draws must stay those of the seeded
``random.Random`` of the model (a run is reproducible, and the frames of a seed do not change
with the implementation). CPython's Mersenne Twister gives 32-bit words, and every draw the
gateway makes is a documented function of them:

* ``random()``: two words, ``((a >> 5) * 2**26 + (b >> 6)) / 2**53``;
* ``getrandbits(k)``, k <= 32: one word, its top k bits;
* ``randrange(n)``: ``getrandbits(n.bit_length())`` until it is below n;
* ``gauss(mu, sigma)``: Box-Muller on two ``random()``, the second value kept for the next
  call.

:class:`WordStream` takes the words from the generator in blocks (``getrandbits(32 * n)``
yields them in order, least significant first) and the kernels below draw from it: the same
numbers as the generator's methods, in the same order (tests/gateway/test_draws.py).
"""

from __future__ import annotations

import math
import random

import numpy as np

from bench.jit import kernel

TWOPI = 2.0 * math.pi
BLOCK_WORDS = 4096
#: words left before a frame: more than a frame can draw (a few dozen) by a wide margin
RESERVE_WORDS = 1024

# the state's slots: the next word to use, and gauss's spare value (NaN: none)
W_CURSOR = 0
G_NEXT = 0


class WordStream:
    """The words of ``rng`` for the kernels: ``words`` (uint32), ``cursor`` (int64 [1]) and
    ``spare`` (float64 [1], gauss's kept value)."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.words = np.zeros(0, np.uint32)
        self.cursor = np.zeros(1, np.int64)
        self.spare = np.full(1, math.nan)

    def reserve(self) -> None:
        """At least RESERVE_WORDS words ahead of the cursor."""
        left = len(self.words) - int(self.cursor[W_CURSOR])
        if left >= RESERVE_WORDS:
            return
        block = self.rng.getrandbits(32 * BLOCK_WORDS).to_bytes(4 * BLOCK_WORDS, "little")
        fresh = np.frombuffer(block, "<u4").astype(np.uint32)
        self.words = np.concatenate((self.words[len(self.words) - left :], fresh))
        self.cursor[W_CURSOR] = 0


@kernel
def draw_random(words, cursor) -> float:
    """``random.random()``."""
    p = cursor[W_CURSOR]
    cursor[W_CURSOR] = p + 2
    a = np.int64(words[p]) >> 5
    b = np.int64(words[p + 1]) >> 6
    return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0)


@kernel
def draw_below(words, cursor, n: int) -> int:
    """``random.randrange(n)``, n >= 1."""
    k = 0
    while (n >> k) != 0:
        k += 1  # n.bit_length()
    while True:
        p = cursor[W_CURSOR]
        cursor[W_CURSOR] = p + 1
        r = np.int64(words[p]) >> (32 - k)
        if r < n:
            return r


@kernel
def draw_gauss(words, cursor, spare, mu: float, sigma: float) -> float:
    """``random.gauss(mu, sigma)``."""
    z = spare[G_NEXT]
    spare[G_NEXT] = math.nan
    if math.isnan(z):
        x2pi = draw_random(words, cursor) * TWOPI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - draw_random(words, cursor)))
        z = math.cos(x2pi) * g2rad
        spare[G_NEXT] = math.sin(x2pi) * g2rad
    return mu + z * sigma
