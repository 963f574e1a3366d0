"""Deterministic local rollouts that check Theorem 1 (eq. single_lemma_bound) step by step.

The theorem is about *local noise-free trajectories with a fixed belief π and gain K(π)*. We make
that concrete as follows, for each of G points (belief, R) at once:

1. x_{k-1} is the current state; the two mode-indexed successors are x^(i)_k = A_cl^i x_{k-1}
   with A_cl^i = A_i − B_iK(π) (exact state feedback, as in Lemma 1 and eq. proof_state_converge).
2. The mode-conditioned estimates are x̂^(i)_k = x^(i)_k + e^(i)_k with ‖e^(i)_k‖ ≤ ē (A2): zero
   errors by default, or drawn uniformly in the ball of radius ē from an explicit Generator.
3. u_k = −K(π)x̂_k with x̂_k = Σ_i π_i x̂^(i)_k (eq. lqr_gain_compact_hatx).
4. The true mode θ is active: x_k = x^(θ)_k, x_{k+1} = A_θx_k + B_θu_k, y_{k+1} = C_θx_{k+1}.
5. Innovations r^(i)_{k+1} = y_{k+1} − C_i(A_ix̂^(i)_k + B_iu_k) (eqs. mode_observer, residual),
   ℓ_{k+1} = log N(r^(0); 0, Σ_0) − log N(r^(1); 0, Σ_1) and r̄_{k+1} = max_i ‖r^(i)‖_{Σ_0^{-1}}.
6. The next step starts from x_k.

Under these definitions every inequality of the theorem's proof is exact, so the bound must hold
at every step whenever its assumptions do; :func:`theorem1_check` tabulates it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import DcgameError
from ..model import SwitchedLinearModel
from .resilience import Theorem1Terms, evidence_bound, theorem1_terms

__all__ = ["local_rollout", "theorem1_check", "theorem1_summary"]


def _ball(rng: np.random.Generator, shape: tuple[int, ...], radius: float) -> np.ndarray:
    """Uniform samples in the Euclidean ball of the given radius, last axis the dimension."""
    direction = rng.standard_normal(shape)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    scale = radius * rng.random(shape[:-1]) ** (1.0 / shape[-1])
    return direction * scale[..., None]


def local_rollout(
    model: SwitchedLinearModel,
    terms: Theorem1Terms,
    *,
    true_mode: int,
    steps: int,
    x_start: np.ndarray | None = None,
    e_bar: float = 0.0,
    rng: np.random.Generator | None = None,
) -> dict[str, np.ndarray]:
    """Roll out the local trajectory of the module docstring for every point of ``terms``.

    Parameters
    ----------
    model : SwitchedLinearModel
        Two modes.
    terms : Theorem1Terms
        From :func:`~dcgame.theory.resilience.theorem1_terms` (gives π, K(π) per point).
    true_mode : int
        θ, the active mode on the interval.
    steps : int
        Number of evidence steps k + 1 = 1..steps.
    x_start : array (n,) or (G, n), optional
        x_{-1}; default the model's x_0.
    e_bar : float
        Radius of the estimation errors; ē > 0 needs ``rng``.
    rng : numpy.random.Generator, optional

    Returns
    -------
    dict of arrays (G, steps)
        ``x_prev_norm`` ‖x_{k-1}‖, ``abs_ell`` |ℓ_{k+1}|, ``r_bar`` r̄_{k+1},
        ``gap`` ‖r^(0)_{k+1} − r^(1)_{k+1}‖.
    """
    if model.n_modes != 2:
        raise DcgameError(f"Theorem 1: stated for two modes; the model has {model.n_modes}")
    if true_mode not in (0, 1):
        raise DcgameError(f"true_mode: expected 0 or 1, got {true_mode}")
    if int(steps) != steps or steps < 1:
        raise DcgameError(f"steps: expected a positive integer, got {steps}")
    if e_bar < 0 or not np.isfinite(e_bar):
        raise DcgameError(f"e_bar: expected a finite value >= 0, got {e_bar}")
    if e_bar > 0 and rng is None:
        raise DcgameError("rng: a numpy Generator is required when e_bar > 0")
    lem = terms.lemma1
    K, belief = lem.K, lem.belief
    G, n = K.shape[0], model.n_states
    x = np.broadcast_to(model.x0 if x_start is None else np.asarray(x_start, float), (G, n)).copy()
    A, B, C = model.A, model.B, model.C
    Acl = A[None] - B[None] @ K[:, None]  # (G, 2, n, n)
    sigma_inv = np.linalg.inv(model.likelihood_cov)  # (2, p, p), small and well conditioned
    _, logdet = np.linalg.slogdet(model.likelihood_cov)
    out = {name: np.empty((G, steps)) for name in ("x_prev_norm", "abs_ell", "r_bar", "gap")}
    for k in range(steps):
        out["x_prev_norm"][:, k] = np.linalg.norm(x, axis=1)
        x_modes = (Acl @ x[:, None, :, None])[..., 0]  # (G, 2, n)
        errors = _ball(rng, x_modes.shape, e_bar) if e_bar > 0 else 0.0
        x_hat_modes = x_modes + errors
        x_hat = np.einsum("gi,gin->gn", belief, x_hat_modes)
        u = -(K @ x_hat[..., None])[..., 0]  # (G, m)
        x_now = x_modes[:, true_mode]
        x_next = (A[true_mode] @ x_now[..., None])[..., 0] + (B[true_mode] @ u[..., None])[..., 0]
        y = (C[true_mode] @ x_next[..., None])[..., 0]
        pred = (C @ ((A @ x_hat_modes[..., None])[..., 0] + (B @ u[:, None, :, None])[..., 0])[..., None])[
            ..., 0
        ]
        r = y[:, None, :] - pred  # (G, 2, p)
        quad = np.einsum("gip,ipq,giq->gi", r, sigma_inv, r)
        loglik = -0.5 * (quad + logdet)  # the common (2π)^p term cancels in ℓ
        out["abs_ell"][:, k] = np.abs(loglik[:, 0] - loglik[:, 1])
        out["r_bar"][:, k] = np.sqrt(np.max(np.einsum("gip,pq,giq->gi", r, sigma_inv[0], r), axis=1))
        out["gap"][:, k] = np.linalg.norm(r[:, 0] - r[:, 1], axis=1)
        x = x_now
    return out


def theorem1_check(
    model: SwitchedLinearModel,
    belief: np.ndarray,
    R: np.ndarray | float,
    *,
    true_mode: int,
    steps: int,
    margin: str = "lemma1",
    x_start: np.ndarray | None = None,
    e_bar: float = 0.0,
    e_bar_level: float | None = None,
    rng: np.random.Generator | None = None,
    labels: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """One row per (point, step): realised |ℓ_{k+1}|, the bound r̄κ_Σω, their ratio and status.

    Parameters
    ----------
    model, belief, R, margin
        As for :func:`~dcgame.theory.resilience.theorem1_terms`.
    true_mode, steps, x_start, e_bar, rng
        As for :func:`local_rollout`.
    e_bar_level : float, optional
        If ē was chosen from a covariance confidence level (the paper's Remark), that level: the
        ``a2`` column then says that (A2) holds with probability ≥ 1 − 2(1 − level) per step,
        not surely. The rollout itself draws its errors inside the ball, so (A2) holds there.
    labels : DataFrame, optional
        G rows of extra columns (e.g. ``r_s``, ``pi0``) repeated on every step.

    Returns
    -------
    DataFrame
        point, step, x_prev_norm, abs_ell, bound, ratio (|ℓ|/bound), holds, status, a2.
        ``bound``, ``ratio`` and ``holds`` are NaN/empty where ``status`` is not ``ok``.
    """
    terms = theorem1_terms(model, belief, R, margin=margin)
    roll = local_rollout(
        model, terms, true_mode=true_mode, steps=steps, x_start=x_start, e_bar=e_bar, rng=rng
    )
    bound = evidence_bound(terms, roll["r_bar"], roll["x_prev_norm"], e_bar)
    G = bound.shape[0]
    point, step = np.meshgrid(np.arange(G), np.arange(1, steps + 1), indexing="ij")
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = roll["abs_ell"] / bound
    holds_values = (roll["abs_ell"] <= bound * (1 + 1e-12) + 1e-300).ravel()
    holds = pd.array(np.where(np.isnan(bound.ravel()), None, holds_values), dtype="boolean")
    if e_bar_level is None:
        a2 = "deterministic" if e_bar == 0 else "sure (errors drawn in the ball)"
    else:
        a2 = f"w.p. >= {1 - 2 * (1 - e_bar_level):.4g} (level {e_bar_level:g})"
    table = pd.DataFrame(
        {
            "point": point.ravel(),
            "step": step.ravel(),
            "x_prev_norm": roll["x_prev_norm"].ravel(),
            "abs_ell": roll["abs_ell"].ravel(),
            "bound": bound.ravel(),
            "ratio": ratio.ravel(),
            "holds": holds,
            "status": np.repeat(terms.status, steps),
            "a2": a2,
            "margin": margin,
            "true_mode": true_mode,
            "e_bar": e_bar,
        }
    )
    if labels is not None:
        extra = labels.reset_index(drop=True).iloc[table["point"].to_numpy()].reset_index(drop=True)
        table = pd.concat([extra, table], axis=1)
    return table


def theorem1_summary(table: pd.DataFrame, by: list[str] | None = None) -> pd.DataFrame:
    """Per point: steps, total |ℓ|, total bound, max tightness ratio, whether it held everywhere."""
    keys = by or ["point"]
    rows = []
    for key, group in table.groupby(keys, sort=False):
        valid = group["bound"].notna()
        rows.append(
            {
                **dict(zip(keys, key if isinstance(key, tuple) else (key,))),
                "steps": len(group),
                "sum_abs_ell": group["abs_ell"].sum(),
                "sum_bound": group["bound"].sum() if valid.all() else np.nan,
                "first_abs_ell": group["abs_ell"].iloc[0],
                "first_bound": group["bound"].iloc[0],
                "max_ratio": group["ratio"].max() if valid.all() else np.nan,
                "holds_every_step": bool(group["holds"].all()) if valid.all() else pd.NA,
                "status": group["status"].iloc[0],
                "a2": group["a2"].iloc[0],
            }
        )
    return pd.DataFrame(rows)
