"""Subsets of a frame list that cover all of it: what validation, ``evaluate`` and the galleries score.

Two rules, both pure functions of their arguments:

* :func:`spread_subset` (seeded): one index drawn from each of ``k`` equal stretches, so every part of a split
  sorted by scene is represented and another seed gives another sample (pose validation, ``evaluate --frames``).
* :func:`evenly_spaced`: ``k`` indices evenly spaced from the first to the last (the depth and segmenter
  training's frame subsets and their validation frames).
"""

from __future__ import annotations

import numpy as np


def spread_subset(n: int, k: int | None, seed: int) -> list[int]:
    """``k`` of ``range(n)``, one drawn (seeded) from each of ``k`` equal stretches, in order; all if
    ``k`` is None or at least ``n``. Spread over the whole list (every scene of a split sorted by
    scene is represented), unlike its first ``k``."""
    if k is None or k >= n:
        return list(range(n))
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
    edges = np.linspace(0, n, k + 1)
    lo, hi = np.ceil(edges[:-1]).astype(int), np.ceil(edges[1:]).astype(int)
    return [int(rng.integers(a, max(b, a + 1))) for a, b in zip(lo, hi, strict=True)]


def evenly_spaced(n: int, k: int | None) -> list[int]:
    """``k`` indices of ``range(n)`` spread evenly from the first to the last, in order (all when ``k`` is None or
    at least ``n``; fewer than ``k`` only where rounding makes two equal)."""
    if k is None or k >= n:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, k).round()})
