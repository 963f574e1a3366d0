"""Mode-conditioned observer bank (paper eq. mode_observer), batched.

For each mode i the observer runs

    x̂⁻ = A_i x̂ + B_i u_{k-1},   r^(i)_k = y_k − C_i x̂⁻,   x̂ = x̂⁻ + L_{i,k} r^(i)_k.

The gains L_{i,k} do not depend on the data: for the time-varying Kalman filter they follow from
the covariance recursion alone, so they are computed once per (model, horizon) and shared by
every trajectory. A gain sequence is stored as an array ``(T_c, M, n, p)``; step k uses entry
``min(k, T_c − 1)``, so a fixed-gain observer is a sequence of length one and a Kalman filter
whose gain has converged stops growing with the horizon.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

from .errors import DcgameError
from .linalg import symmetrise
from .model import SwitchedLinearModel, check_matrix

__all__ = [
    "kalman_gain_sequence",
    "steady_state_kalman_gains",
    "steady_state_prediction_covariance",
    "fixed_gains",
    "gain_at",
    "observer_step",
]


def kalman_gain_sequence(
    model: SwitchedLinearModel,
    horizon: int,
    *,
    P0: Any = None,
    converged_rtol: float = 0.0,
) -> np.ndarray:
    """Gains of the time-varying Kalman filter of every mode, for steps k = 0..horizon-1.

    The recursion follows docs/protocol.md: predict P⁻ = A_i P A_iᵀ + Σ_w (symmetrised), gain
    L = P⁻C_iᵀ(C_i P⁻ C_iᵀ + Σ_v)⁻¹, Joseph update P = (I−LC_i)P⁻(I−LC_i)ᵀ + LΣ_vLᵀ
    (symmetrised), starting from P^(i)_0 = ``P0`` (default I) before the step-0 prediction.

    Parameters
    ----------
    model : SwitchedLinearModel
    horizon : int
        T, the number of steps.
    P0 : array (n, n), optional
        Initial error covariance, default the identity.
    converged_rtol : float
        If positive, stop early once every mode's gain changes by at most this relative amount
        in one step; later steps reuse the last gain (see :func:`gain_at`). Zero keeps all T.

    Returns
    -------
    L : array (T_c, M, n, p) with T_c ≤ horizon
    """
    n, p, n_modes = model.n_states, model.n_outputs, model.n_modes
    P = np.broadcast_to(np.eye(n) if P0 is None else check_matrix("P0", P0, (n, n)), (n_modes, n, n))
    A, C, W, V = model.A, model.C, model.W, model.V
    At, Ct = np.swapaxes(A, -1, -2), np.swapaxes(C, -1, -2)
    eye = np.eye(n)
    gains: list[np.ndarray] = []  # grown step by step: a converged filter stops early
    for k in range(horizon):
        P_pred = symmetrise(A @ P @ At + W)
        S = C @ P_pred @ Ct + V
        # L = P⁻Cᵀ S⁻¹, solved rather than inverted: Lᵀ = S⁻¹ C P⁻ (S symmetric).
        L = np.swapaxes(np.linalg.solve(S, C @ P_pred), -1, -2)
        IKC = eye - L @ C
        P = symmetrise(IKC @ P_pred @ np.swapaxes(IKC, -1, -2) + L @ V @ np.swapaxes(L, -1, -2))
        gains.append(L)
        if converged_rtol > 0 and k > 0:
            change = np.linalg.norm(gains[k] - gains[k - 1], axis=(-2, -1))
            if np.all(change <= converged_rtol * np.linalg.norm(gains[k], axis=(-2, -1))):
                break
    return np.stack(gains) if gains else np.empty((0, n_modes, n, p))


def steady_state_prediction_covariance(model: SwitchedLinearModel) -> np.ndarray:
    """P̄⁻_i of every mode's steady-state Kalman filter, shape (M, n, n).

    The stabilising solution of the filter DARE P̄ = A_iP̄A_iᵀ − A_iP̄C_iᵀ(C_iP̄C_iᵀ + Σ_v)⁻¹C_iP̄A_iᵀ + Σ_w
    (scipy), i.e. the one-step prediction error covariance.
    """
    out = []
    for i in range(model.n_modes):
        A, C = model.A[i], model.C[i]
        try:
            out.append(scipy.linalg.solve_discrete_are(A.T, C.T, model.W, model.V))
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise DcgameError(f"observer: no steady-state Kalman filter for mode {i} ({exc})") from None
    return np.stack(out)


def steady_state_kalman_gains(model: SwitchedLinearModel) -> np.ndarray:
    """Steady-state Kalman gains L_i = P̄C_iᵀ(C_iP̄C_iᵀ + Σ_v)⁻¹, shape (1, M, n, p).

    P̄ is :func:`steady_state_prediction_covariance`.
    """
    P_pred = steady_state_prediction_covariance(model)
    S = model.C @ P_pred @ np.swapaxes(model.C, -1, -2) + model.V
    return np.swapaxes(np.linalg.solve(S, model.C @ P_pred), -1, -2)[None]


def fixed_gains(model: SwitchedLinearModel, L: Any) -> np.ndarray:
    """Validate user-given fixed observer gains L_i, shape (M, n, p) → (1, M, n, p).

    Raises if some (I − L_iC_i)A_i is not Schur stable, as the paper assumes.
    """
    gains = check_matrix("observer.L", L, (model.n_modes, model.n_states, model.n_outputs))
    for i in range(model.n_modes):
        error_dynamics = (np.eye(model.n_states) - gains[i] @ model.C[i]) @ model.A[i]
        radius = float(np.max(np.abs(np.linalg.eigvals(error_dynamics))))
        if radius >= 1.0:
            raise DcgameError(
                f"observer.L[{i}]: (I - L C) A is not Schur stable (spectral radius {radius:.4g})"
            )
    return np.array(gains)[None]


def gain_at(gains: np.ndarray, k: int) -> np.ndarray:
    """The gains used at step k: entry min(k, T_c − 1) of a gain sequence (T_c, M, n, p)."""
    return gains[min(k, gains.shape[0] - 1)]


def observer_step(
    x_hat: np.ndarray,
    u_prev: np.ndarray,
    y: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    L: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of every mode's observer for a batch of trajectories.

    Parameters
    ----------
    x_hat : array (N, M, n)
        Mode-conditioned estimates x̂^(i)_{k-1}.
    u_prev : array (N, m)
        u_{k-1}.
    y : array (N, p)
        y_k.
    A, B, C : arrays (M, n, n), (M, n, m), (M, p, n)
    L : array (M, n, p)
        Gains at step k.

    Returns
    -------
    x_hat_new : array (N, M, n)
        x̂^(i)_k.
    innovation : array (N, M, p)
        r^(i)_k = y_k − C_i x̂^(i)_{k|k-1} (paper eq. residual).
    """
    x_pred = (A @ x_hat[..., None])[..., 0] + (B @ u_prev[:, None, :, None])[..., 0]
    innovation = y[:, None, :] - (C @ x_pred[..., None])[..., 0]
    x_hat_new = x_pred + (L @ innovation[..., None])[..., 0]
    return x_hat_new, innovation
