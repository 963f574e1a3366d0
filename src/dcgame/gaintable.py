"""Optional gain table for two-mode plants: K(π) and P(π) interpolated on π ∈ [0, 1].

For M = 2 the belief is one number π = π_{k,0}, and the DARE solution P(π) of eq. (riccati_eq)
on (Ā(π), B̄(π), Q̄(π), R) is analytic in π wherever the averaged pair is stabilisable. The
table splits [0, 1] into equal intervals and stores, per interval, the Chebyshev coefficients
of every entry of K(π) and P(π) interpolated at Chebyshev points of the first kind. Evaluating
a gain is then a Clenshaw sum of low degree instead of a Riccati solve.

This is an approximation, allowed only behind an explicit option (``simulate(...,
gain_table=...)``); :meth:`GainTable.max_gain_error` measures its error against the exact DARE
on points that are not interpolation nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller import belief_gain
from .errors import DcgameError
from .model import SwitchedLinearModel

__all__ = ["GainTable", "build_gain_table"]


@dataclass(frozen=True)
class GainTable:
    """Piecewise-Chebyshev interpolants of K(π) and P(π), one set per distinct R.

    Attributes
    ----------
    R : array (U, m, m)
        The distinct control weights tabulated.
    K_coeffs : array (U, J, d + 1, m, n)
        Chebyshev coefficients of K on each of the J intervals of [0, 1], degree d.
    P_coeffs : array (U, J, d + 1, n, n)
        The same for P.
    """

    R: np.ndarray
    K_coeffs: np.ndarray
    P_coeffs: np.ndarray

    @property
    def intervals(self) -> int:
        """J, the number of equal sub-intervals of [0, 1]."""
        return self.K_coeffs.shape[1]

    @property
    def degree(self) -> int:
        """d, the Chebyshev degree per interval."""
        return self.K_coeffs.shape[2] - 1

    def index_of(self, R: np.ndarray) -> np.ndarray:
        """Row of the table for each weight in R (N, m, m); raises if one is not tabulated."""
        flat = self.R.reshape(len(self.R), -1)
        index = np.empty(len(R), dtype=np.int64)
        for i, weight in enumerate(R.reshape(len(R), -1)):
            hit = np.flatnonzero(np.all(flat == weight, axis=1))
            if hit.size == 0:
                raise DcgameError("gain_table: a trajectory's R is not in the table; build it with every R")
            index[i] = hit[0]
        return index

    def evaluate(self, pi0: np.ndarray, row: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """K(π) (len, m, n) and P(π) (len, n, n) at beliefs π_{0} ∈ [0, 1] from table row ``row``."""
        pi0 = np.clip(np.asarray(pi0, dtype=float), 0.0, 1.0)
        J = self.intervals
        j = np.minimum((pi0 * J).astype(np.int64), J - 1)
        t = 2.0 * (pi0 * J - j) - 1.0  # local coordinate in [-1, 1]
        K = _chebyshev_sum(self.K_coeffs[row][j], t)
        P = _chebyshev_sum(self.P_coeffs[row][j], t)
        return K, P

    def max_gain_error(self, model: SwitchedLinearModel, n_points: int = 2001) -> tuple[float, float]:
        """Largest error of the tabulated K against the exact DARE on a grid off the nodes.

        Returns
        -------
        absolute, relative : float
            max ‖K_table(π) − K(π)‖_max over the grid and all tabulated R, and the same divided
            by max ‖K(π)‖_max.
        """
        grid = (np.arange(n_points) + 0.5) / n_points  # midpoints: never an interpolation node
        grid = np.concatenate([[0.0, 1e-12, 1.0 - 1e-12, 1.0], grid])
        belief = np.stack([grid, 1.0 - grid], axis=1)
        worst_abs, worst_rel = 0.0, 0.0
        for row, R in enumerate(self.R):
            K_exact, _ = belief_gain(belief, model, np.broadcast_to(R, (len(grid), *R.shape)))
            K_table, _ = self.evaluate(grid, row)
            err = float(np.max(np.abs(K_table - K_exact)))
            worst_abs = max(worst_abs, err)
            worst_rel = max(worst_rel, err / float(np.max(np.abs(K_exact))))
        return worst_abs, worst_rel


def _chebyshev_sum(coeffs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Σ_j c_j T_j(t) by Clenshaw, for coeffs (len, d+1, ...) and t (len,)."""
    t = t.reshape(-1, *([1] * (coeffs.ndim - 2)))
    b1 = np.zeros_like(coeffs[:, 0])
    b2 = np.zeros_like(b1)
    for j in range(coeffs.shape[1] - 1, 0, -1):
        b1, b2 = 2.0 * t * b1 - b2 + coeffs[:, j], b1
    return t * b1 - b2 + coeffs[:, 0]


def build_gain_table(
    model: SwitchedLinearModel, R: np.ndarray, *, intervals: int = 16, degree: int = 8
) -> GainTable:
    """Tabulate K(π) and P(π) of a two-mode model for the distinct weights in R (N, m, m).

    Parameters
    ----------
    model : SwitchedLinearModel
        Must have M = 2.
    R : array (N, m, m)
        Control weights; duplicates are tabulated once.
    intervals : int
        J equal sub-intervals of [0, 1].
    degree : int
        Chebyshev degree d per interval (d + 1 nodes).
    """
    if model.n_modes != 2:
        raise DcgameError(f"gain_table: only for two-mode plants, this model has {model.n_modes} modes")
    if intervals < 1 or degree < 0:
        raise DcgameError("gain_table: intervals must be >= 1 and degree >= 0")
    R = np.asarray(R, dtype=float)
    unique_R = np.unique(R.reshape(len(R), -1), axis=0).reshape(-1, *R.shape[1:])
    d1 = degree + 1
    nodes = np.cos(np.pi * (np.arange(d1) + 0.5) / d1)  # Chebyshev points of the first kind
    left = np.arange(intervals) / intervals
    pi0 = (left[:, None] + (nodes[None, :] + 1.0) / (2.0 * intervals)).ravel()  # (J·(d+1),)
    belief = np.stack([pi0, 1.0 - pi0], axis=1)
    # Discrete Chebyshev transform: c_j = (2 − δ_j0)/(d+1) Σ_k f(t_k) T_j(t_k).
    T = np.cos(np.outer(np.arange(d1), np.pi * (np.arange(d1) + 0.5) / d1))  # (j, k)
    weights = np.where(np.arange(d1) == 0, 1.0, 2.0) / d1
    K_all, P_all = [], []
    for weight in unique_R:
        K, P = belief_gain(belief, model, np.broadcast_to(weight, (len(pi0), *weight.shape)))
        K = K.reshape(intervals, d1, *K.shape[1:])
        P = P.reshape(intervals, d1, *P.shape[1:])
        K_all.append(np.einsum("j,jk,ik...->ij...", weights, T, K))
        P_all.append(np.einsum("j,jk,ik...->ij...", weights, T, P))
    return GainTable(R=unique_R, K_coeffs=np.stack(K_all), P_coeffs=np.stack(P_all))
