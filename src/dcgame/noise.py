"""Common random numbers, generated exactly as DESIGN §2 fixes.

For seed s: ``g = numpy.random.default_rng(s)``; ``w = g.multivariate_normal(0, Σ_w, size=T)``;
then ``v = g.multivariate_normal(0, Σ_v, size=T)``. One seed gives the same (w, v) to every
scenario, r_s, β and schedule, so comparisons across them are paired.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["noise_for_seed", "noise_for_seeds"]


def noise_for_seed(seed: int, W: np.ndarray, V: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(w, v) of shapes (T, n) and (T, p) for one seed."""
    generator = np.random.default_rng(seed)
    w = generator.multivariate_normal(np.zeros(W.shape[0]), W, size=horizon)
    v = generator.multivariate_normal(np.zeros(V.shape[0]), V, size=horizon)
    return w, v


def noise_for_seeds(
    seeds: Sequence[int] | np.ndarray, W: np.ndarray, V: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Stacked (w, v) of shapes (S, T, n) and (S, T, p), one row per seed."""
    pairs = [noise_for_seed(int(s), W, V, horizon) for s in seeds]
    return np.stack([w for w, _ in pairs]), np.stack([v for _, v in pairs])
