"""The trust-region subproblem, solved exactly and batched: the optimiser of the active input design.

    minimise  q(δ) = ½ δᵀAδ + bᵀδ   subject to  ‖δ‖ ≤ Δ,      A symmetric, possibly indefinite.

A point δ* is a global minimiser if and only if there is μ ≥ 0 with (A + μI)δ* = −b,
A + μI ⪰ 0 and μ(Δ − ‖δ*‖) = 0 (Moré & Sorensen 1983; Conn, Gould & Toint, *Trust-Region
Methods*, 2000, ch. 7). With the eigendecomposition A = VΛVᵀ (λ_1 ≤ … ≤ λ_m) and β = Vᵀb,
δ(μ) = −Σ_i β_i/(λ_i + μ) v_i, and three cases remain:

- interior: λ_1 > 0 and ‖A⁻¹b‖ ≤ Δ, so μ = 0;
- boundary: μ > max(0, −λ_1) is the root of the secular equation ‖δ(μ)‖ = Δ, solved here by
  Newton's method on 1/‖δ(μ)‖ − 1/Δ (nearly linear in μ) safeguarded by bisection;
- hard case: β has no component in the eigenspace of λ_1 and the rest of δ is short,
  ‖δ_p‖ ≤ Δ with δ_p = −Σ_{λ_i > λ_1} β_i/(λ_i − λ_1) v_i; then μ = −λ_1 and
  δ* = δ_p + τ v_1, τ = √(Δ² − ‖δ_p‖²) when λ_1 < 0 (τ = 0 when λ_1 = 0: the least-norm
  minimiser, as probing energy costs something).

Ties (the hard case's ±τ, a flat direction) are broken deterministically: v_1 is signed so that
its largest-magnitude entry is positive and τ ≥ 0, or τ takes the sign that continues −β_1.
"""

from __future__ import annotations

import numpy as np

__all__ = ["solve_trust_region", "maximise_on_ball", "maximise_on_interval"]

# Relative size below which an eigenvalue gap or a component of b counts as zero.
_TINY = 64.0 * np.finfo(float).eps


def solve_trust_region(
    A: np.ndarray, b: np.ndarray, radius: np.ndarray | float, *, max_iter: int = 200
) -> np.ndarray:
    """Exact global minimiser of ½δᵀAδ + bᵀδ over ‖δ‖ ≤ Δ, for a batch of problems.

    Parameters
    ----------
    A : array (N, m, m)
        Symmetric (only the lower triangle is read by ``eigh``), possibly indefinite.
    b : array (N, m)
    radius : array (N,) or float
        Δ ≥ 0. Δ = 0 returns δ = 0 exactly (even for non-finite A, b); other rows with a
        non-finite A or b return NaN.
    max_iter : int
        Cap on the safeguarded Newton iterations of the secular equation (each at least halves
        the bracket, so 200 is far more than double precision needs).

    Returns
    -------
    delta : array (N, m)
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    N, m = b.shape
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (N,))
    delta = np.zeros((N, m))
    # A diverged trajectory (non-finite A or b) gets NaN and leaves the rest of the batch alone.
    finite = np.all(np.isfinite(A), axis=(-2, -1)) & np.all(np.isfinite(b), axis=-1)
    delta[~finite & (radius > 0)] = np.nan
    active = (radius > 0) & finite
    if not np.any(active):
        return delta
    lam, V = np.linalg.eigh(A[active])  # ascending eigenvalues
    # Deterministic eigenvector signs: the largest-magnitude entry of each column positive.
    lead = np.take_along_axis(V, np.argmax(np.abs(V), axis=-2)[..., None, :], axis=-2)
    V = V * np.where(lead < 0, -1.0, 1.0)
    beta = np.einsum("nij,ni->nj", V, b[active])
    Delta = radius[active]
    scale = np.maximum(np.max(np.abs(lam), axis=-1), np.finfo(float).tiny)
    b_norm = np.linalg.norm(beta, axis=-1)

    lam1 = lam[:, 0]
    mu_lo = np.maximum(0.0, -lam1)
    shifted = lam + mu_lo[:, None]  # λ_i + μ_lo ≥ 0, computed once so no cancellation later
    cluster = shifted <= _TINY * scale[:, None]  # the eigenspace of λ_1 when μ_lo = −λ_1
    beta_cluster = np.sqrt(np.sum(np.where(cluster, beta * beta, 0.0), axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        coeff_rest = np.where(cluster, 0.0, beta / np.where(cluster, 1.0, shifted))
    norm_rest = np.linalg.norm(coeff_rest, axis=-1)

    out = np.empty_like(beta)
    # Interior: μ = 0 is feasible and A ≻ 0 (no cluster at zero).
    interior = (lam1 > _TINY * scale) & (norm_rest <= Delta)
    # Hard case: nothing of b along v_1 (relative to ‖b‖), and the rest fits in the ball.
    hard = ~interior & (beta_cluster <= _TINY * np.maximum(b_norm, scale * Delta)) & (norm_rest <= Delta)
    boundary = ~interior & ~hard

    out[interior] = -coeff_rest[interior]
    if np.any(hard):
        c = -coeff_rest[hard]
        spare = np.sqrt(np.maximum(Delta[hard] ** 2 - norm_rest[hard] ** 2, 0.0))
        tau = np.where(lam1[hard] < 0, spare, 0.0)
        # τ continues the sign of −β_1 when β_1 is tiny but not zero, else τ ≥ 0.
        tau = np.where(beta[hard, 0] > 0, -tau, tau)
        c[:, 0] += tau  # v_1 is the first eigenvector; c is zero on the whole λ_1 cluster
        out[hard] = c
    if np.any(boundary):
        out[boundary] = _secular(
            shifted[boundary], beta[boundary], Delta[boundary], b_norm[boundary], max_iter
        )
    delta[active] = np.einsum("nij,nj->ni", V, out)
    return delta


def _secular(
    shifted: np.ndarray, beta: np.ndarray, Delta: np.ndarray, b_norm: np.ndarray, max_iter: int
) -> np.ndarray:
    """Coefficients −β_i/(λ_i + μ) at the root t = μ − μ_lo > 0 of ‖δ‖ = Δ (eigenbasis).

    ``shifted`` holds λ_i + μ_lo ≥ 0. On t ∈ (0, ‖b‖/Δ] the norm ‖δ‖ falls strictly from
    above Δ (or +∞) to at most Δ, since every λ_i + μ ≥ t there; the bracket is kept and Newton
    steps that leave it are replaced by bisection.
    """
    lo = np.zeros_like(Delta)
    hi = b_norm / Delta
    t = 0.5 * hi
    beta2 = beta * beta
    for _ in range(max_iter):
        d = shifted + t[:, None]
        norm = np.sqrt(np.sum(beta2 / (d * d), axis=-1))
        too_long = norm > Delta
        lo = np.where(too_long, t, lo)
        hi = np.where(too_long, hi, t)
        # Newton on ψ(t) = 1/‖δ‖ − 1/Δ; ψ'(t) = Σ β_i²/d_i³ / ‖δ‖³.
        slope = np.sum(beta2 / (d * d * d), axis=-1) / norm**3
        with np.errstate(divide="ignore", invalid="ignore"):
            step = t - (1.0 / norm - 1.0 / Delta) / slope
        inside = np.isfinite(step) & (step > lo) & (step < hi)
        t_new = np.where(inside, step, 0.5 * (lo + hi))
        # Stop on the sphere to rounding, or when the bracket is rounding-narrow relative to its
        # lower end (relative to lo, not hi: a near-hard case has a root t ≪ ‖b‖/Δ).
        eps = np.finfo(float).eps
        converged = (np.abs(norm - Delta) <= 4.0 * eps * Delta) | ((lo > 0) & (hi - lo <= 4.0 * eps * lo))
        t = np.where(converged, t, t_new)
        if np.all(converged):
            break
    coeff = -beta / (shifted + t[:, None])
    # Land exactly on the sphere (the root is accurate to rounding; this removes the residue).
    return coeff * (Delta / np.linalg.norm(coeff, axis=-1))[:, None]


def maximise_on_interval(h: np.ndarray, g: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
    """Closed form for m = 1: argmax_{|δ| ≤ Δ} h δ² + 2 g δ, batched over (N,).

    h < 0: the vertex −g/h clipped to [−Δ, Δ]. h ≥ 0: an end point, Δ·sign(g); with g = 0 the
    tie goes to +Δ when h > 0 and to 0 when h = g = 0 (a flat objective: spend nothing).
    """
    h = np.asarray(h, dtype=float)
    g = np.asarray(g, dtype=float)
    radius = np.broadcast_to(np.asarray(radius, dtype=float), h.shape)
    concave = h < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.clip(-g / np.where(concave, h, -1.0), -radius, radius)
    direction = np.where(g > 0, 1.0, np.where(g < 0, -1.0, np.where(h > 0, 1.0, 0.0)))
    delta = np.where(concave, vertex, radius * direction)
    delta = np.where(np.isfinite(h) & np.isfinite(g), delta, np.nan)
    return np.where(radius > 0, delta, 0.0)


def maximise_on_ball(H: np.ndarray, g: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
    """argmax_{‖δ‖ ≤ Δ} δᵀHδ + 2gᵀδ for a batch: H (N, m, m) symmetric, g (N, m) → δ (N, m).

    m = 1 uses :func:`maximise_on_interval`; larger m the exact trust-region solver with
    A = −2H, b = −2g.
    """
    H = np.asarray(H, dtype=float)
    g = np.asarray(g, dtype=float)
    if g.shape[-1] == 1:
        return maximise_on_interval(H[:, 0, 0], g[:, 0], radius)[:, None]
    return solve_trust_region(-2.0 * H, -2.0 * g, radius)
