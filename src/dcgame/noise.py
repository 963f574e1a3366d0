"""Common random numbers, generated exactly as docs/protocol.md fixes.

For seed s: ``g = numpy.random.default_rng(s)``; ``w = g.multivariate_normal(0, Σ_w, size=T)``;
then ``v = g.multivariate_normal(0, Σ_v, size=T)``. One seed gives the same (w, v) to every
scenario, r_s, β and schedule, so comparisons across them are paired.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["noise_for_seed", "noise_for_seeds", "NoiseStream"]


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


class NoiseStream:
    """The same (w, v) as :func:`noise_for_seeds`, delivered block by block in time order.

    For long horizons the whole (T, n) noise of a seed need not be held: the process noise is
    drawn from one generator in consecutive blocks (a multivariate normal draw consumes the
    standard-normal stream row by row, so blocks concatenate to the single draw), and the
    measurement noise from a second generator of the same seed that first skips the T·n
    standard normals that ``w`` consumes. Memory is O(block), not O(T).

    Parameters
    ----------
    seeds : sequence of int
    W, V : arrays (n, n), (p, p)
    horizon : int
        T, needed to know where v's stream starts.
    skip_chunk : int
        Standard normals drawn at a time while skipping.
    """

    def __init__(
        self, seeds: Sequence[int] | np.ndarray, W: np.ndarray, V: np.ndarray, horizon: int,
        *, skip_chunk: int = 1 << 16,
    ) -> None:  # fmt: skip
        self.seeds = tuple(int(s) for s in seeds)
        self.W, self.V, self.horizon = np.asarray(W), np.asarray(V), int(horizon)
        self._w_gens = [np.random.default_rng(s) for s in self.seeds]
        self._v_gens = []
        n = self.W.shape[0]
        for s in self.seeds:
            generator = np.random.default_rng(s)
            remaining = self.horizon * n
            while remaining:
                take = min(remaining, skip_chunk)
                generator.standard_normal(take)
                remaining -= take
            self._v_gens.append(generator)
        self._next = 0

    @property
    def n_rows(self) -> int:
        """Z, the number of noise realisations (seeds)."""
        return len(self.seeds)

    def block(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """(w, v) for steps start..stop-1, shapes (Z, stop-start, n) and (Z, stop-start, p).

        Blocks must be requested in order, each starting where the previous one stopped.
        """
        if start != self._next or not start < stop <= self.horizon:
            raise ValueError(f"NoiseStream: expected a block starting at {self._next}, got [{start}, {stop})")
        size = stop - start
        zeros_n, zeros_p = np.zeros(self.W.shape[0]), np.zeros(self.V.shape[0])
        w = np.stack([g.multivariate_normal(zeros_n, self.W, size=size) for g in self._w_gens])
        v = np.stack([g.multivariate_normal(zeros_p, self.V, size=size) for g in self._v_gens])
        self._next = stop
        return w, v
