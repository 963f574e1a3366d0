"""Classical approximations for CUSUM on i.i.d. Gaussian log-likelihood-ratio increments.

For increments ℓ_k i.i.d. N(μ, σ²) and Page's CUSUM g_k = max(0, g_{k−1} + ℓ_k) with alarm at
g_k ≥ h (from g = 0):

- **Siegmund's approximation** (corrected diffusion; Siegmund 1985, see Basseville & Nikiforov
  1993 §5.2) of the average run length, with b = μ/σ and h' = h/σ + 2ρ,
  ρ = −ζ(1/2)/√(2π) ≈ 0.5826:  L(μ) ≈ (exp(−2bh') − 1 + 2bh') / (2b²)  (h'² at μ = 0).
  With μ < 0 (the pre-change drift) it is ARL₀; with μ > 0 the mean delay from g = 0.
- **Wald's identity**: E[S_τ] = μ E[τ] for the random walk S_k = Σ ℓ_t. At the alarm
  S_τ = g_τ + min_{t≤τ} S_t∧0 = h + R + min S, so the mean delay is (h + E R − E[−min S])/μ.
  The limiting overshoot of a Gaussian walk is E R = E[ℓ²]/(2μ) − Σ_{n≥1} E[S_n⁻]/n (Lorden
  1970; Woodroofe 1982, Cor. 2.7) and E[−min_n S_n] = Σ_{n≥1} E[S_n⁻]/n (Spitzer), with
  E[S_n⁻] = σ√n φ(μ√n/σ) − nμ Φ(−μ√n/σ). Without the last (reflection) term, (h + E R)/μ is
  the SPRT form of the approximation; the CUSUM's restarts at 0 make it an overestimate by
  E[−min S]/μ steps, so :func:`wald_delay` includes the term unless ``reflection=False``.

These hold for i.i.d. increments. Closed-loop LLR increments of the paper plant are correlated
and (as quadratic forms of Gaussian innovations) not Gaussian, so fed with the pre-check's drift
and standard deviation they are only indicative (docs/detectors.md compares them).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.special

from ..errors import DcgameError

__all__ = [
    "SIEGMUND_RHO",
    "siegmund_arl",
    "gaussian_overshoot",
    "reflection_term",
    "wald_delay",
    "first_alarm_times",
]

# ρ = −ζ(1/2)/√(2π): the expected overshoot of a Gaussian random walk in the small-drift limit.
SIEGMUND_RHO = float(-scipy.special.zeta(0.5) / np.sqrt(2.0 * np.pi))


def _check(h: float, sd: float) -> None:
    if not h > 0:
        raise DcgameError(f"h: expected a positive number, got {h}")
    if not sd > 0:
        raise DcgameError(f"sd: expected a positive number, got {sd}")


def siegmund_arl(h: float, mean: float, sd: float) -> float:
    """Siegmund's approximation of the CUSUM average run length for N(mean, sd²) increments."""
    _check(h, sd)
    b = mean / sd
    hp = h / sd + 2.0 * SIEGMUND_RHO
    if b == 0:
        return hp * hp
    return float((np.expm1(-2.0 * b * hp) + 2.0 * b * hp) / (2.0 * b * b))


def _negative_part_series(mean: float, sd: float, terms: int) -> float:
    """Σ_{n≥1} E[S_n⁻]/n for a N(mean, sd²) random walk (mean > 0; the terms decay exponentially)."""
    import scipy.stats  # here: scipy.stats alone costs ~0.4 s at CLI start-up

    n = np.arange(1, terms + 1, dtype=float)
    m, s = n * mean, sd * np.sqrt(n)
    negative = s * scipy.stats.norm.pdf(m / s) - m * scipy.stats.norm.cdf(-m / s)
    return float(np.sum(negative / n))


def gaussian_overshoot(mean: float, sd: float, terms: int = 100_000) -> float:
    """E R, the limiting expected overshoot of a N(mean, sd²) random walk over a high level (mean > 0)."""
    if not mean > 0:
        raise DcgameError(f"mean: the overshoot needs a positive drift, got {mean}")
    return (mean * mean + sd * sd) / (2.0 * mean) - _negative_part_series(mean, sd, terms)


def reflection_term(mean: float, sd: float, terms: int = 100_000) -> float:
    """E[−min_{n≥0} S_n] = Σ E[S_n⁻]/n (Spitzer) for a N(mean, sd²) walk with mean > 0."""
    if not mean > 0:
        raise DcgameError(f"mean: the reflection term needs a positive drift, got {mean}")
    return _negative_part_series(mean, sd, terms)


def wald_delay(h: float, mean: float, sd: float, *, reflection: bool = True) -> float:
    """Wald's approximation of the CUSUM mean delay, (h + E R − E[−min S]) / mean (see module)."""
    _check(h, sd)
    if not mean > 0:
        return np.inf
    correction = reflection_term(mean, sd) if reflection else 0.0
    return (h + gaussian_overshoot(mean, sd) - correction) / mean


def first_alarm_times(
    step: Callable[..., tuple[Any, np.ndarray]],
    state: Any,
    draw: Callable[[int], np.ndarray],
    horizon: int,
    **params: Any,
) -> np.ndarray:
    """Step a rule on generated log-likelihoods until every row alarmed or ``horizon`` steps.

    Parameters
    ----------
    step, state : a rule's step function and its initial state (see :mod:`.statistics`).
    draw : callable
        ``draw(k)`` gives the log-likelihoods (N, M) of step k.
    horizon : int

    Returns
    -------
    array (N,) of int
        The step of each row's first alarm, −1 if none within the horizon (censored).
    """
    N = state.decision.shape[0]
    first = np.full(N, -1, dtype=np.int64)
    for k in range(int(horizon)):
        state, alarm = step(state, draw(k), **params)
        first[(first < 0) & alarm] = k
        if np.all(first >= 0):
            break
    return first
