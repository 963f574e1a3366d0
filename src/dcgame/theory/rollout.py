"""Local closed-loop trajectories that check Theorem 1 (eq. single_lemma_bound) step by step.

The theorem is about *local noise-free trajectories with a fixed belief π and gain K(π)*. We make
that concrete as **one trajectory**, for each of G points (belief, R) at once:

1. The state sequence x_{-1}, x_0, x_1, … of the active mode θ: x_{t+1} = A_θx_t + B_θu_t, with
   u_t = −K(π)x̂_t, x̂_t = Σ_i π_i x̂^(i)_t (eq. lqr_gain_compact_hatx) and u_{-1} = −K(π)x_{-1}.
2. Every observer of the bank estimates the *same* true state: x̂^(i)_t = x_t + e^(i)_t with
   ‖e^(i)_t‖ ≤ ē (A2, read on a trajectory: matched and mismatched observers alike); zero errors
   by default, or drawn uniformly in the ball of radius ē from an explicit Generator.
3. y_{t} = C_θx_t; innovations r^(i)_{k+1} = y_{k+1} − C_i(A_ix̂^(i)_k + B_iu_k) (eqs. mode_observer,
   residual); ℓ_{k+1} = log N(r^(0); 0, Σ_0) − log N(r^(1); 0, Σ_1); r̄_{k+1} = max_i‖r^(i)‖_{Σ_0^{-1}}.
4. The step k+1 is bounded in terms of ‖x_{k-1}‖, as in eq. Gamma_xe; the next step continues
   from the x_{k+1} that generated y_{k+1} (the same sequence generates y and continues).

Three columns are reported for each step:

- ``bound``: :func:`~dcgame.theory.resilience.evidence_bound` — the theorem as printed when
  ē = 0, the trajectory chain below when ē > 0 (the printed ω is not a bound then).
- ``bound_printed``: r̄κ_Σω_{k+1} with ω of eq. Gamma_xe, as printed, for the record.
- ``bound_trajectory``: the proof's chain applied to this trajectory. Since every observer
  estimates the one true state x_k, ‖x̂^(1)_k − x̂^(0)_k‖ ≤ 2ē, ‖x̂^(0)_k‖ ≤ ‖x_k‖ + ē and
  ‖u_k‖ ≤ K̄(‖x_k‖ + ē); and x_k = A_cl^θx_{k-1} + B_θK(x_{k-1} − x̂_{k-1}) with
  ‖A_cl^θx‖ ≤ c_Pρ_θ‖x‖ (eq. proof_state_converge), so

      ‖r^(0)_{k+1} − r^(1)_{k+1}‖ ≤ (‖C_1A_1 − C_0A_0‖ + K̄‖C_1B_1 − C_0B_0‖)
                                      · (c_Pρ_θ‖x_{k-1}‖ + ‖B_θ‖K̄ē) + Γ_eē,

  and |ℓ_{k+1}| ≤ r̄κ_Σ times that. Every inequality is exact, so it holds at every step where
  the assumptions do. The printed ω dominates it when θ = 0 and ē = 0 (its state coefficient is
  then larger term by term); with ē > 0 the printed form can fail (x_{k-1} = 0 and errors in the
  ball: the printed ω has no term for x_k = −B_θKe_{k-1}).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import DcgameError
from ..model import SwitchedLinearModel
from .resilience import Theorem1Terms, chain_coefficients, evidence_bound, omega, theorem1_terms

__all__ = ["local_rollout", "theorem1_check", "theorem1_summary", "trajectory_state_coefficient"]


def _ball(rng: np.random.Generator, shape: tuple[int, ...], radius: float) -> np.ndarray:
    """Uniform samples in the Euclidean ball of the given radius, last axis the dimension."""
    direction = rng.standard_normal(shape)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    scale = radius * rng.random(shape[:-1]) ** (1.0 / shape[-1])
    return direction * scale[..., None]


def trajectory_state_coefficient(
    model: SwitchedLinearModel, terms: Theorem1Terms, true_mode: int
) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (a, b) of the trajectory bound ‖r^(0) − r^(1)‖ ≤ a‖x_{k-1}‖ + bē, each (G,).

    :func:`~dcgame.theory.resilience.chain_coefficients` (kept here under its earlier name).
    """
    return chain_coefficients(terms, true_mode)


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
    """Roll out the one closed-loop trajectory of the module docstring for every point of ``terms``.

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
    dict of arrays
        ``state`` (G, steps + 2, n): x_{-1}, x_0, …, x_steps (one sequence);
        ``output`` (G, steps + 2, p): y_t = C_θx_t; ``input`` (G, steps + 1, m): u_{-1}..u_{steps-1};
        ``errors`` (G, steps + 1, 2, n): e^(i)_t for t = −1..steps−1 (zero at t = −1);
        per evidence step (G, steps): ``x_prev_norm`` ‖x_{k-1}‖, ``abs_ell`` |ℓ_{k+1}|,
        ``r_bar`` r̄_{k+1}, ``gap`` ‖r^(0)_{k+1} − r^(1)_{k+1}‖.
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
    A, B, C = model.A, model.B, model.C
    th = true_mode
    x = np.empty((G, steps + 2, n))
    u = np.empty((G, steps + 1, model.n_inputs))
    err = np.zeros((G, steps + 1, 2, n))
    x[:, 0] = np.broadcast_to(model.x0 if x_start is None else np.asarray(x_start, float), (G, n))
    u[:, 0] = -(K @ x[:, 0, :, None])[..., 0]  # u_{-1} from exact estimates
    x[:, 1] = (A[th] @ x[:, 0, :, None])[..., 0] + (B[th] @ u[:, 0, :, None])[..., 0]
    sigma_inv = np.linalg.inv(model.likelihood_cov)  # (2, p, p), small and well conditioned
    _, logdet = np.linalg.slogdet(model.likelihood_cov)
    out = {name: np.empty((G, steps)) for name in ("x_prev_norm", "abs_ell", "r_bar", "gap")}
    for k in range(steps):  # evidence step k+1; arrays index time t by t + 1
        x_now = x[:, k + 1]
        e = _ball(rng, (G, 2, n), e_bar) if e_bar > 0 else np.zeros((G, 2, n))
        err[:, k + 1] = e
        x_hat_modes = x_now[:, None, :] + e
        x_hat = np.einsum("gi,gin->gn", belief, x_hat_modes)
        u[:, k + 1] = -(K @ x_hat[..., None])[..., 0]
        x[:, k + 2] = (A[th] @ x_now[..., None])[..., 0] + (B[th] @ u[:, k + 1, :, None])[..., 0]
        y = (C[th] @ x[:, k + 2, :, None])[..., 0]
        x_pred = (A @ x_hat_modes[..., None])[..., 0] + (B @ u[:, k + 1][:, None, :, None])[..., 0]
        r = y[:, None, :] - (C @ x_pred[..., None])[..., 0]  # (G, 2, p)
        quad = np.einsum("gip,ipq,giq->gi", r, sigma_inv, r)
        loglik = -0.5 * (quad + logdet)  # the common (2π)^p term cancels in ℓ
        out["x_prev_norm"][:, k] = np.linalg.norm(x[:, k], axis=1)
        out["abs_ell"][:, k] = np.abs(loglik[:, 0] - loglik[:, 1])
        out["r_bar"][:, k] = np.sqrt(np.max(np.einsum("gip,pq,giq->gi", r, sigma_inv[0], r), axis=1))
        out["gap"][:, k] = np.linalg.norm(r[:, 0] - r[:, 1], axis=1)
    out["state"] = x
    out["output"] = (C[th] @ x[..., None])[..., 0]
    out["input"] = u
    out["errors"] = err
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
    a2_covers: str = "both observers",
) -> pd.DataFrame:
    """One row per (point, step): realised |ℓ_{k+1}|, both bounds, their ratios and the status.

    Parameters
    ----------
    model, belief, R, margin
        As for :func:`~dcgame.theory.resilience.theorem1_terms`.
    true_mode, steps, x_start, e_bar, rng
        As for :func:`local_rollout`.
    e_bar_level : float, optional
        If ē was chosen from a covariance confidence level (the paper's Remark), that per-step,
        per-observer level: the ``a2`` column then states the probability that (A2) holds for
        both observers on every step of the rollout, 1 − 2·steps·(1 − level) by the union bound
        (not the per-step level). The rollout itself draws its errors inside the ball.
    labels : DataFrame, optional
        G rows of extra columns (e.g. ``r_s``, ``pi0``) repeated on every step.
    a2_covers : str
        What the covariance behind ē covers, in words for the ``a2`` column (e.g. "the matched
        filter of each mode only"); used with ``e_bar_level``.

    Returns
    -------
    DataFrame
        point, step, x_prev_norm, abs_ell, bound, ratio, holds (:func:`evidence_bound`: the
        printed theorem if ē = 0, the chain if ē > 0), bound_printed, ratio_printed,
        holds_printed (the printed ω whatever ē), bound_trajectory, ratio_trajectory,
        holds_trajectory (the chain on this trajectory),
        status, a2. Bounds, ratios and holds are NaN/empty where ``status`` is not ``ok``.
    """
    terms = theorem1_terms(model, belief, R, margin=margin)
    roll = local_rollout(
        model, terms, true_mode=true_mode, steps=steps, x_start=x_start, e_bar=e_bar, rng=rng
    )
    bound = evidence_bound(terms, roll["r_bar"], roll["x_prev_norm"], e_bar, true_mode=true_mode)
    printed = roll["r_bar"] * terms.kappa_sigma * omega(terms, roll["x_prev_norm"], e_bar)
    a, b = chain_coefficients(terms, true_mode)
    bound_traj = roll["r_bar"] * terms.kappa_sigma * (a[:, None] * roll["x_prev_norm"] + b[:, None] * e_bar)
    G = bound.shape[0]
    point, step = np.meshgrid(np.arange(G), np.arange(1, steps + 1), indexing="ij")

    def verdict(limit: np.ndarray) -> tuple[np.ndarray, pd.arrays.BooleanArray]:
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = roll["abs_ell"] / limit
        values = (roll["abs_ell"] <= limit * (1 + 1e-12) + 1e-300).ravel()
        return ratio.ravel(), pd.array(np.where(np.isnan(limit.ravel()), None, values), dtype="boolean")

    ratio, holds = verdict(bound)
    ratio_t, holds_t = verdict(bound_traj)
    ratio_p, holds_p = verdict(printed)
    if e_bar_level is None:
        a2 = "deterministic" if e_bar == 0 else "sure (errors drawn in the ball)"
    else:
        total = max(0.0, 1 - 2 * steps * (1 - e_bar_level))
        a2 = (
            f"w.p. >= {total:.4g} over the {steps} steps for {a2_covers} "
            f"(union bound, per-step level {e_bar_level:g}); the rollout draws its errors in the ball"
        )
    table = pd.DataFrame(
        {
            "point": point.ravel(),
            "step": step.ravel(),
            "x_prev_norm": roll["x_prev_norm"].ravel(),
            "abs_ell": roll["abs_ell"].ravel(),
            "bound": bound.ravel(),
            "ratio": ratio,
            "holds": holds,
            "bound_printed": printed.ravel(),
            "ratio_printed": ratio_p,
            "holds_printed": holds_p,
            "bound_trajectory": bound_traj.ravel(),
            "ratio_trajectory": ratio_t,
            "holds_trajectory": holds_t,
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
                "sum_bound_printed": group["bound_printed"].sum() if valid.all() else np.nan,
                "sum_bound_trajectory": group["bound_trajectory"].sum() if valid.all() else np.nan,
                "max_ratio": group["ratio"].max() if valid.all() else np.nan,
                "holds_every_step": bool(group["holds"].all()) if valid.all() else pd.NA,
                "holds_printed_every_step": bool(group["holds_printed"].all()) if valid.all() else pd.NA,
                "holds_trajectory_every_step": bool(group["holds_trajectory"].all())
                if valid.all()
                else pd.NA,
                "status": group["status"].iloc[0],
                "a2": group["a2"].iloc[0],
            }
        )
    return pd.DataFrame(rows)
