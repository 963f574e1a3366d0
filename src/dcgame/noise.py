"""Common random numbers, generated exactly as docs/protocol.md fixes.

For seed s: ``g = numpy.random.default_rng(s)``; ``w = g.multivariate_normal(0, Σ_w, size=T)``;
then ``v = g.multivariate_normal(0, Σ_v, size=T)``. One seed gives the same (w, v) to every
scenario, r_s, β and schedule, so comparisons across them are paired.

The draws are numpy's own, with the covariance factor computed once per covariance instead of
once per seed and block: ``multivariate_normal`` (method ``"svd"``) draws a (size, n) standard
normal array x and returns ``mean + x @ (U·√s)ᵀ`` with ``U, s`` the SVD of Σ, after checking that
Σ is positive semidefinite. :func:`gaussian_factor` does the SVD and the check once and
:func:`draw_gaussian` the rest, bit for bit (tested against ``multivariate_normal`` on random and
singular covariances); a covariance that fails numpy's check is left to ``multivariate_normal``
itself, which warns as it always did.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["noise_for_seed", "noise_for_seeds", "NoiseStream", "gaussian_factor", "draw_gaussian"]


def gaussian_factor(cov: np.ndarray) -> np.ndarray | None:
    """The factor F = U·√s (n, n) of Σ = U diag(s) Vᵀ that ``multivariate_normal`` multiplies its
    standard normals by, or ``None`` when Σ fails numpy's positive-semidefinite check (numpy's
    tolerance: ``allclose(Vᵀ s V, Σ, rtol=1e-8, atol=1e-8)``)."""
    cov = np.asarray(cov, dtype=np.double)
    u, s, vh = np.linalg.svd(cov)
    if not np.allclose(np.dot(vh.T * s, vh), cov, rtol=1e-8, atol=1e-8):
        return None
    return u * np.sqrt(s)


def draw_gaussian(
    generator: np.random.Generator, cov: np.ndarray, factor: np.ndarray | None, size: int
) -> np.ndarray:
    """``generator.multivariate_normal(0, cov, size=size)`` (size, n), bit for bit, with the factor
    of :func:`gaussian_factor` computed once by the caller."""
    n = cov.shape[0]
    if factor is None:
        return generator.multivariate_normal(np.zeros(n), cov, size=size)
    return np.zeros(n) + generator.standard_normal((size, n)) @ factor.T


def noise_for_seed(seed: int, W: np.ndarray, V: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(w, v) of shapes (T, n) and (T, p) for one seed."""
    w, v = noise_for_seeds([seed], W, V, horizon)
    return w[0], v[0]


def noise_for_seeds(
    seeds: Sequence[int] | np.ndarray, W: np.ndarray, V: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Stacked (w, v) of shapes (S, T, n) and (S, T, p), one row per seed."""
    W, V = np.asarray(W, dtype=np.double), np.asarray(V, dtype=np.double)
    fw, fv = gaussian_factor(W), gaussian_factor(V)
    w = np.empty((len(seeds), int(horizon), W.shape[0]))
    v = np.empty((len(seeds), int(horizon), V.shape[0]))
    for row, seed in enumerate(seeds):
        generator = np.random.default_rng(int(seed))
        w[row] = draw_gaussian(generator, W, fw, horizon)
        v[row] = draw_gaussian(generator, V, fv, horizon)
    return w, v


class NoiseStream:
    """The same (w, v) as :func:`noise_for_seeds`, delivered block by block in time order.

    For long horizons the whole (T, n) noise of a seed need not be held: the process noise is
    drawn from one generator in consecutive blocks (a multivariate normal draw consumes the
    standard-normal stream row by row, so blocks concatenate to the single draw's standard
    normals; their product by the factor is numpy's for each block, equal to the single draw's
    bit for bit for a diagonal Σ and to rounding, 1e-15 relative, otherwise, where BLAS rounds a
    block of another size another way), and the measurement noise from a second generator of the
    same seed that first skips the T·n standard normals that ``w`` consumes. Memory is
    O(block), not O(T). When the first block is the whole horizon (T ≤ ``block_steps``, the
    usual case), nothing is skipped and nothing differs: ``v`` is drawn from the generator that
    has just drawn ``w``, exactly as :func:`noise_for_seeds` draws it.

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
        self.W, self.V, self.horizon = (
            np.asarray(W, dtype=np.double),
            np.asarray(V, dtype=np.double),
            int(horizon),
        )
        self._factors = gaussian_factor(self.W), gaussian_factor(self.V)
        self._w_gens = [np.random.default_rng(s) for s in self.seeds]
        self._v_gens: list[np.random.Generator] | None = None  # made at the first block
        self._skip_chunk = int(skip_chunk)
        self._next = 0

    def _skipped_generators(self) -> list[np.random.Generator]:
        """A second generator per seed, advanced past the T·n standard normals of ``w``."""
        generators = []
        for s in self.seeds:
            generator = np.random.default_rng(s)
            remaining = self.horizon * self.W.shape[0]
            while remaining:
                take = min(remaining, self._skip_chunk)
                generator.standard_normal(take)
                remaining -= take
            generators.append(generator)
        return generators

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
        fw, fv = self._factors
        w = np.empty((len(self.seeds), size, self.W.shape[0]))
        for row, generator in enumerate(self._w_gens):
            w[row] = draw_gaussian(generator, self.W, fw, size)
        if self._v_gens is None:
            # The whole horizon at once: each w generator now stands where v's stream starts.
            whole = start == 0 and stop == self.horizon
            self._v_gens = self._w_gens if whole else self._skipped_generators()
        v = np.empty((len(self.seeds), size, self.V.shape[0]))
        for row, generator in enumerate(self._v_gens):
            v[row] = draw_gaussian(generator, self.V, fv, size)
        self._next = stop
        return w, v
