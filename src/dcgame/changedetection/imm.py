"""Interacting multiple model (IMM) filter with mixing (Blom & Bar-Shalom 1988), batched.

Unlike the paper's observer bank, whose mode-conditioned Kalman filters never exchange
information, the IMM re-initialises each mode-matched filter from a mixture of all of them
before every prediction. One step, in docs/protocol.md's order (predict with u_{k−1}, update with y_k),
from the posteriors x̂^(i)_{k−1}, P^(i)_{k−1} and mode probabilities μ_{k−1}, with the transition
matrix Π (rows *from*, columns *to*):

1. predicted mode probabilities c̄_j = Σ_i Π_ij μ_i and mixing probabilities
   ω_ij = Π_ij μ_i / c̄_j (the probability that the mode was i given it is j now);
2. mixed initial conditions x̂⁰_j = Σ_i ω_ij x̂^(i), P⁰_j = Σ_i ω_ij (P^(i) + (x̂^(i) − x̂⁰_j)(·)ᵀ);
3. mode-matched Kalman filters: x⁻_j = A_j x̂⁰_j + B_j u_{k−1}, P⁻_j = A_j P⁰_j A_jᵀ + Σ_w;
   r_j = y_k − C_j x⁻_j, S_j = C_j P⁻_j C_jᵀ + Σ_v, L_j = P⁻_jC_jᵀS_j⁻¹, x̂^(j) = x⁻_j + L_j r_j,
   P^(j) = (I − L_jC_j)P⁻_j(I − L_jC_j)ᵀ + L_jΣ_vL_jᵀ (Joseph form, as the observer bank);
4. mode probabilities μ_j ∝ c̄_j 𝓛_j with 𝓛_j = N(r_j; 0, S_j) (the innovation covariance, as
   in the IMM; a detector covariance Σ_j may be given instead), computed in log space;
5. the combined estimate x̂ = Σ_j μ_j x̂^(j), P = Σ_j μ_j (P^(j) + (x̂^(j) − x̂)(·)ᵀ), on which a
   certainty-equivalent controller acts.

This is the recursion of filterpy's ``IMMEstimator`` (``predict(u)`` then ``update(z)``), which
the tests use as the oracle.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import DcgameError
from ..model import SwitchedLinearModel
from ..schedules import check_transition_matrix

__all__ = ["IMMState", "imm_init", "imm_mix", "imm_filter", "imm_probabilities", "imm_combine", "imm_step"]


class IMMState(NamedTuple):
    """Mode-conditioned posteriors ``x`` (N, M, n), ``P`` (N, M, n, n) and probabilities ``mu`` (N, M)."""

    x: np.ndarray
    P: np.ndarray
    mu: np.ndarray


def _mT(X: np.ndarray) -> np.ndarray:
    return np.swapaxes(X, -1, -2)


def imm_init(mu: np.ndarray, n_states: int, P0: np.ndarray | None = None) -> IMMState:
    """x̂^(i)_{−1} = 0 and P^(i)_{−1} = P0 (default I, as in docs/protocol.md) for beliefs μ (N, M)."""
    mu = np.atleast_2d(np.asarray(mu, dtype=float))
    N, M = mu.shape
    P = np.eye(n_states) if P0 is None else np.asarray(P0, dtype=float)
    return IMMState(np.zeros((N, M, n_states)), np.broadcast_to(P, (N, M, n_states, n_states)).copy(), mu)


def imm_mix(
    x: np.ndarray, P: np.ndarray, mu: np.ndarray, transition: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mixing step: (x̂⁰ (N, M, n), P⁰ (N, M, n, n), c̄ (N, M), ω (N, M, M)).

    ω[n, i, j] = Π_ij μ_i / c̄_j; column j mixes the estimates for mode-matched filter j.
    """
    joint = mu[:, :, None] * transition[None]  # (N, i, j)
    cbar = joint.sum(axis=1)
    omega = joint / cbar[:, None, :]
    x0 = np.einsum("nij,nia->nja", omega, x)
    dev = x[:, None, :, :] - x0[:, :, None, :]  # (N, j, i, n): x̂^(i) − x̂⁰_j
    spread = dev[..., :, None] * dev[..., None, :]
    P0 = np.einsum("nij,njiab->njab", omega, P[:, None] + spread)
    return x0, P0, cbar, omega


def imm_combine(x: np.ndarray, P: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Combined estimate x̂ (N, n) and covariance P (N, n, n) of the mixture."""
    xc = np.einsum("nj,nja->na", mu, x)
    dev = x - xc[:, None]
    Pc = np.einsum("nj,njab->nab", mu, P + dev[..., :, None] * dev[..., None, :])
    return xc, Pc


def imm_filter(
    x0: np.ndarray,
    P0: np.ndarray,
    u_prev: np.ndarray,
    y: np.ndarray,
    model: SwitchedLinearModel,
    likelihood_cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 3 and the likelihoods of step 4: the mode-matched Kalman filters from the mixed
    initial conditions.

    Parameters
    ----------
    x0 : array (N, M, n)
        x̂⁰_j.
    P0 : array (N, M, n, n)
        P⁰_j.
    u_prev : array (N, m)
        u_{k−1}.
    y : array (N, p)
        y_k.
    model : SwitchedLinearModel
        A_j, B_j, C_j, Σ_w, Σ_v.
    likelihood_cov : array (M, p, p), optional
        If given, 𝓛_j = N(r_j; 0, Σ_j) instead of N(r_j; 0, S_j).

    Returns
    -------
    x : array (N, M, n)
        Posteriors x̂^(j)_k.
    P : array (N, M, n, n)
        Posterior covariances P^(j)_k (Joseph form).
    r : array (N, M, p)
        Innovations r_j = y_k − C_j x⁻_j.
    loglik : array (N, M)
        log 𝓛_j.
    """
    A, B, C, W, V = model.A, model.B, model.C, model.W, model.V
    x_pred = (A @ x0[..., None])[..., 0] + (B @ u_prev[:, None, :, None])[..., 0]
    P_pred = A @ P0 @ _mT(A) + W
    r = y[:, None, :] - (C @ x_pred[..., None])[..., 0]
    S = C @ P_pred @ _mT(C) + V
    gain = _mT(np.linalg.solve(S, C @ _mT(P_pred)))  # L = P⁻Cᵀ S⁻¹ (S, P⁻ symmetric)
    x_post = x_pred + (gain @ r[..., None])[..., 0]
    IKC = np.eye(model.n_states) - gain @ C
    P_post = IKC @ P_pred @ _mT(IKC) + gain @ V @ _mT(gain)
    cov = S if likelihood_cov is None else np.broadcast_to(likelihood_cov, S.shape)
    chol = np.linalg.cholesky(cov)
    white = np.linalg.solve(chol, r[..., None])[..., 0]
    p = model.n_outputs
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    loglik = -0.5 * (p * np.log(2.0 * np.pi) + logdet + np.sum(white * white, axis=-1))
    return x_post, P_post, r, loglik


def imm_probabilities(cbar: np.ndarray, loglik: np.ndarray) -> np.ndarray:
    """Step 4: μ_j ∝ c̄_j 𝓛_j, in log space (rows (N, M))."""
    with np.errstate(divide="ignore"):
        log_mu = np.log(cbar) + loglik
    log_mu -= log_mu.max(axis=1, keepdims=True)
    mu = np.exp(log_mu)
    return mu / mu.sum(axis=1, keepdims=True)


def imm_step(
    state: IMMState,
    u_prev: np.ndarray,
    y: np.ndarray,
    model: SwitchedLinearModel,
    transition: np.ndarray,
    likelihood_cov: np.ndarray | None = None,
) -> tuple[IMMState, np.ndarray, np.ndarray, np.ndarray]:
    """One IMM step for a batch: mixing, mode-matched filters, mode probabilities, combination.

    Parameters
    ----------
    state : IMMState
        Posteriors at k − 1.
    u_prev : array (N, m)
        u_{k−1}.
    y : array (N, p)
        y_k.
    model : SwitchedLinearModel
        A_j, B_j, C_j, Σ_w, Σ_v.
    transition : array (M, M)
        Π, rows *from*, columns *to*.
    likelihood_cov : array (M, p, p), optional
        If given, 𝓛_j = N(r_j; 0, Σ_j) (the paper detector's likelihood) instead of N(r_j; 0, S_j).

    Returns
    -------
    state : IMMState
        Posteriors and μ at k.
    x : array (N, n)
        Combined estimate.
    P : array (N, n, n)
        Combined covariance.
    loglik : array (N, M)
        log 𝓛_j.
    """
    transition = check_transition_matrix("transition", transition)
    if transition.shape[0] != model.n_modes:
        raise DcgameError(f"transition: expected {model.n_modes}x{model.n_modes}, got {transition.shape}")
    x0, P0, cbar, _ = imm_mix(state.x, state.P, state.mu, transition)
    x_post, P_post, _, loglik = imm_filter(x0, P0, u_prev, y, model, likelihood_cov)
    mu = imm_probabilities(cbar, loglik)
    xc, Pc = imm_combine(x_post, P_post, mu)
    return IMMState(x_post, P_post, mu), xc, Pc, loglik
