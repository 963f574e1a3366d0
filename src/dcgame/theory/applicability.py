"""Where Theorem 1's hypotheses hold on a given plant: the belief region, computed, and a verdict.

Theorem 1 (``lem:res_det_bound``) needs m_0 > 0 *and* m_1 > 0 at the fixed belief π (with (A1)
Σ_0 = Σ_1 and (A3) K̄ ≥ ‖K(π)‖, which hold by construction when K̄ = ‖K(π)‖). With Lemma 1's
sufficient margins (eq. resilience_margin) or with the true Lyapunov margins
−λ_max(A_cl^iᵀP(π)A_cl^i − P(π)) (which the proof also accepts), the set of beliefs π_0 ∈ [0, 1]
where this holds is a union of intervals. :func:`applicability_region` finds it on a grid and
refines every boundary by Brent's method on the continuous function min_i m_i(π_0) (and on m_i for
the per-mode regions), so the figures do not depend on the grid's resolution: a region that is a
sliver at one end of [0, 1] is reported with its width instead of as "[0, 0]".
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import scipy.optimize

from ..errors import DcgameError
from ..model import SwitchedLinearModel
from .resilience import belief_grid, lemma1_terms

__all__ = [
    "positive_intervals",
    "applicability_region",
    "applicability_verdict",
    "format_intervals",
    "region_phrase",
]


def positive_intervals(f, grid: np.ndarray, *, xtol: float = 1e-9) -> list[tuple[float, float]]:
    """Maximal intervals of ``grid``'s range where the continuous f > 0, boundaries refined.

    ``f`` maps an array of points to an array of values. Each sign change between neighbouring
    grid points is refined by ``scipy.optimize.brentq`` to ``xtol``; a single grid point with
    f > 0 between two with f ≤ 0 gives an interval around it. Regions narrower than the grid
    spacing that contain no grid point are not seen.
    """
    grid = np.asarray(grid, dtype=float)
    values = np.asarray(f(grid), dtype=float)
    pos = values > 0
    out = []

    def root(a: float, b: float) -> float:
        return float(scipy.optimize.brentq(lambda p: float(f(np.array([p]))[0]), a, b, xtol=xtol))

    k = 0
    while k < len(grid):
        if not pos[k]:
            k += 1
            continue
        start = k
        while k + 1 < len(grid) and pos[k + 1]:
            k += 1
        lo = grid[0] if start == 0 else root(grid[start - 1], grid[start])
        hi = grid[-1] if k == len(grid) - 1 else root(grid[k], grid[k + 1])
        out.append((lo, hi))
        k += 1
    return out


def format_intervals(intervals: list[tuple[float, float]], digits: int = 3) -> str:
    """'[0, 0.0861]' or '[0, 0.001] ∪ [0.9, 1]' or 'empty'."""
    if not intervals:
        return "empty"

    def one(lo: float, hi: float) -> str:
        d = digits
        while d < 10 and hi > lo and f"{lo:.{d}g}" == f"{hi:.{d}g}":
            d += 1  # a sliver: enough digits that its two ends differ
        return f"[{lo:.{d}g}, {hi:.{d}g}]"

    return " ∪ ".join(one(lo, hi) for lo, hi in intervals)


def _margins(model: SwitchedLinearModel, r_s: float, margin: str):
    def m(pis: np.ndarray) -> np.ndarray:
        terms = lemma1_terms(model, belief_grid(pis), np.full(len(pis), r_s))
        return terms.margin if margin == "lemma1" else terms.true_margin

    return m


def applicability_region(
    model: SwitchedLinearModel, r_s, *, margin: str = "lemma1", pi_points: int = 201
) -> pd.DataFrame:
    """Per r_s: the π_0 region where Theorem 1 applies (m_0 > 0 and m_1 > 0), and each mode's.

    Parameters
    ----------
    model : SwitchedLinearModel
        Two modes (Theorem 1); for M > 2 pass :func:`~dcgame.theory.resilience.two_mode_subplant`.
    r_s : iterable of float
    margin : {"lemma1", "true"}
    pi_points : int
        Points of the search grid on [0, 1] (the boundaries are refined beyond it).

    Returns
    -------
    DataFrame
        margin, r_s, applies (text of the intervals), pi0_low, pi0_high (hull of the region; NaN
        if empty), width (total length), m0_region, m1_region (text), A1 (Σ_0 = Σ_1).
    """
    if model.n_modes != 2:
        raise DcgameError(f"Theorem 1: stated for two modes; the model has {model.n_modes}")
    if margin not in ("lemma1", "true"):
        raise DcgameError(f"margin: expected 'lemma1' or 'true', got {margin!r}")
    if int(pi_points) != pi_points or pi_points < 2:
        raise DcgameError(f"pi_points: expected an integer >= 2, got {pi_points}")
    sigma = model.likelihood_cov
    a1 = bool(np.allclose(sigma[0], sigma[1], rtol=0.0, atol=1e-14 * max(1.0, float(np.abs(sigma).max()))))
    grid = np.linspace(0.0, 1.0, int(pi_points))
    rows = []
    for r in r_s:
        m = _margins(model, float(r), margin)
        both = positive_intervals(lambda p, m=m: np.min(m(p), axis=1), grid) if a1 else []
        modes = [positive_intervals(lambda p, m=m, i=i: m(p)[:, i], grid) for i in range(2)]
        rows.append(
            {
                "margin": margin,
                "r_s": float(r),
                "applies": format_intervals(both),
                "pi0_low": both[0][0] if both else np.nan,
                "pi0_high": both[-1][1] if both else np.nan,
                "width": float(sum(hi - lo for lo, hi in both)),
                "m0_region": format_intervals(modes[0]),
                "m1_region": format_intervals(modes[1]),
                "m0_low": modes[0][0][0] if modes[0] else np.nan,
                "m0_high": modes[0][-1][1] if modes[0] else np.nan,
                "m1_low": modes[1][0][0] if modes[1] else np.nan,
                "m1_high": modes[1][-1][1] if modes[1] else np.nan,
                "A1": a1,
            }
        )
    return pd.DataFrame(rows)


def _range(values: np.ndarray, digits: int = 3) -> str:
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    return f"{lo:.{digits}g}" if np.isclose(lo, hi, rtol=1e-3) else f"{lo:.{digits}g}–{hi:.{digits}g}"


def region_phrase(low: np.ndarray, high: np.ndarray, digits: int = 3) -> str:
    """Words for a region [low, high] per r_s: 'nowhere', 'for every pi_0', 'pi_0 <= a–b', 'pi_0 >= a–b'.

    Regions that touch neither end are given as the range of their hull, 'pi_0 in [a–b, c–d]'.
    """
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    if np.all(np.isnan(low)):
        return "nowhere"
    ok = ~np.isnan(low)
    low, high = low[ok], high[ok]
    some = "" if ok.all() else " (not for every r_s)"
    if np.all(low <= 1e-12) and np.all(high >= 1 - 1e-12):
        return "for every pi_0" + some
    if np.all(low <= 1e-12):
        return f"pi_0 <= {_range(high, digits)}" + some
    if np.all(high >= 1 - 1e-12):
        return f"pi_0 >= {_range(low, digits)}" + some
    return f"pi_0 in [{_range(low, digits)}, {_range(high, digits)}]" + some


def applicability_verdict(table: pd.DataFrame, plant: str = "this plant") -> str:
    """One line for one margin's rows of :func:`applicability_region`, in words that follow them."""
    margin = table["margin"].iloc[0]
    which = "Lemma 1's margins" if margin == "lemma1" else "the true Lyapunov margins"
    if not table["A1"].all():
        return f"Theorem 1 does not apply anywhere on {plant}: (A1) fails (Sigma_0 != Sigma_1)"
    empty = table["width"] <= 0
    pieces = []
    for i in (0, 1):
        phrase = region_phrase(table[f"m{i}_low"].to_numpy(), table[f"m{i}_high"].to_numpy())
        pieces.append(
            f"m_{i} > 0 " + (phrase if phrase in ("nowhere", "for every pi_0") else f"needs {phrase}")
        )
    why = "; ".join(pieces)
    if empty.all():
        return f"Theorem 1 does not apply anywhere on {plant} with {which} ({why}; never both)"
    rs_ok = table.loc[~empty, "r_s"]
    lows, highs = table.loc[~empty, "pi0_low"].to_numpy(), table.loc[~empty, "pi0_high"].to_numpy()
    if np.all(lows <= 1e-12) and np.all(highs >= 1 - 1e-12):
        over = "every r_s" if (~empty).all() else "r_s in {" + ", ".join(f"{r:g}" for r in rs_ok) + "} only"
        return f"Theorem 1's hypotheses hold on {plant} with {which} at every pi_0 (over {over}; {why})"
    if np.all(lows <= 1e-12):
        where = f"pi_0 <= {_range(highs)}"
    elif np.all(highs >= 1 - 1e-12):
        where = f"pi_0 >= {_range(lows)}"
    else:
        where = f"pi_0 in {', '.join(sorted(set(table.loc[~empty, 'applies'])))}"
    over = "every r_s" if (~empty).all() else "r_s in {" + ", ".join(f"{r:g}" for r in rs_ok) + "} only"
    return f"Theorem 1 applies on {plant} with {which} only for {where} (over {over}; {why})"
