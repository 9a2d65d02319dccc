"""The gateway's compiled draws are ``random.Random``'s own: the same numbers in the same
order, interleaved as the impairment interleaves them, across block refills."""

from __future__ import annotations

import random

from bench.gateway.draws import WordStream, draw_below, draw_gauss, draw_random


def test_draws_from_the_word_stream_are_the_generators() -> None:
    ours, theirs = WordStream(random.Random(7)), random.Random(7)
    plan = random.Random(1)  # which draw comes next
    for _ in range(20000):
        ours.reserve()
        kind = plan.randrange(4)
        if kind == 0:
            got, want = draw_random(ours.words, ours.cursor), theirs.random()
        elif kind == 1:
            n = plan.choice((1, 2, 3, 32, 64, 100, 512))
            got, want = draw_below(ours.words, ours.cursor, n), theirs.randrange(n)
        else:
            mu, sigma = plan.uniform(-1, 1), plan.uniform(0, 3)
            got = draw_gauss(ours.words, ours.cursor, ours.spare, mu, sigma)
            want = theirs.gauss(mu, sigma)
        assert got == want, (kind, got, want)
