"""Belief-dependent LQR (paper eqs. def_LQR_av, riccati_eq, lqr_gain_compact_hatx), batched.

For a belief π the controller averages the mode models, Ā = Σ_i π_i A_i, B̄ = Σ_i π_i B_i,
Q̄ = Σ_i π_i Q_i, solves the DARE on (Ā, B̄, Q̄, R) for P(π), and applies
u = −K(π) x̂ with K(π) = (R + B̄ᵀPB̄)⁻¹B̄ᵀPĀ and x̂ = Σ_i π_i x̂^(i) (eq. def_mode_est).
"""

from __future__ import annotations

import numpy as np

from .linalg import lqr_gain, solve_dare
from .model import SwitchedLinearModel

__all__ = ["averaged_model", "belief_gain", "true_mode_gains", "weight_matrices"]


def weight_matrices(r_s: np.ndarray, n_inputs: int) -> np.ndarray:
    """R = r_s·I for each entry of ``r_s`` (N,), shape (N, m, m)."""
    return np.asarray(r_s, dtype=float)[:, None, None] * np.eye(n_inputs)


def averaged_model(
    belief: np.ndarray, model: SwitchedLinearModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ā, B̄, Q̄) for beliefs (N, M): shapes (N, n, n), (N, n, m), (N, n, n)."""
    return (
        np.einsum("nm,mij->nij", belief, model.A),
        np.einsum("nm,mij->nij", belief, model.B),
        np.einsum("nm,mij->nij", belief, model.Q),
    )


def belief_gain(
    belief: np.ndarray, model: SwitchedLinearModel, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """K(π) and P(π) for beliefs (N, M) and weights R (N, m, m).

    Returns
    -------
    K : array (N, m, n)
    P : array (N, n, n)
    """
    A_bar, B_bar, Q_bar = averaged_model(belief, model)
    P = solve_dare(A_bar, B_bar, Q_bar, R)
    return lqr_gain(A_bar, B_bar, R, P), P


def true_mode_gains(model: SwitchedLinearModel, R: np.ndarray) -> np.ndarray:
    """K_true(i): the LQR gain of each mode i with weight R, for R (N, m, m) → (N, M, m, n).

    Distinct R are solved once each.
    """
    unique_R, inverse = np.unique(R.reshape(len(R), -1), axis=0, return_inverse=True)
    unique_R = unique_R.reshape(-1, *R.shape[1:])
    A = model.A[None]
    B = model.B[None]
    Rb = unique_R[:, None]
    P = solve_dare(A, B, model.Q[None], Rb)
    K = lqr_gain(np.broadcast_to(A, P.shape), np.broadcast_to(B, (*P.shape[:2], *model.B.shape[1:])), Rb, P)
    return K[inverse.ravel()]
