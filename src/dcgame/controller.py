"""Belief-dependent LQR (paper eqs. def_LQR_av, riccati_eq, lqr_gain_compact_hatx), batched.

For a belief π the controller averages the mode models, Ā = Σ_i π_i A_i, B̄ = Σ_i π_i B_i,
Q̄ = Σ_i π_i Q_i, solves the DARE on (Ā, B̄, Q̄, R) for P(π), and applies
u = −K(π) x̂ with K(π) = (R + B̄ᵀPB̄)⁻¹B̄ᵀPĀ and x̂ = Σ_i π_i x̂^(i) (eq. def_mode_est).
"""

from __future__ import annotations

import numpy as np

from .linalg import lqr_gain, solve_dare
from .model import SwitchedLinearModel

__all__ = [
    "averaged_model",
    "belief_gain",
    "true_mode_gains",
    "weight_matrices",
    "unstabilisable_eigenvalue",
    "dare_failure_cause",
]

# PBH rank tolerance, relative to 1 + ‖Ā‖_F + ‖B̄‖_F (as the study-file check of the belief grid).
PBH_RTOL = 1e-9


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


def unstabilisable_eigenvalue(A: np.ndarray, B: np.ndarray, rtol: float = PBH_RTOL) -> complex | None:
    """An eigenvalue λ of A with |λ| ≥ 1 that B cannot move (PBH: the smallest singular value of
    [A − λI, B] is at most ``rtol``·(1 + ‖A‖_F + ‖B‖_F)), the largest such in modulus; ``None``
    if (A, B) is stabilisable."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n = A.shape[0]
    scale = 1.0 + np.linalg.norm(A) + np.linalg.norm(B)
    found = None
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0:
            continue
        pencil = np.hstack([A - lam * np.eye(n), B.astype(complex)])
        smallest = np.linalg.svd(pencil, compute_uv=False)[-1]
        if smallest <= rtol * scale and (found is None or abs(lam) > abs(found)):
            found = complex(lam)
    return found


def dare_failure_cause(model: SwitchedLinearModel, belief: np.ndarray, R: np.ndarray) -> tuple[str, str]:
    """Why the DARE of the belief LQR (eq. riccati_eq) has no stabilising solution at ``belief``
    (M,) with weight ``R`` (m, m): ``(field, reason)``, the study field held responsible and one
    clause saying why.

    If the belief-averaged pair (Ā, B̄) = Σ π_i (A_i, B_i) is not stabilisable there (an
    eigenvalue |λ| ≥ 1 of Ā that B̄ cannot move, PBH test) the plant's modes are named, those
    with π_i > 0; otherwise (a stabilisable pair whose equation still broke down: an overflow, an
    ill-conditioned R + B̄ᵀPB̄) the control weight ``controller.r_s``.
    """
    belief = np.asarray(belief, dtype=float)
    if not np.all(np.isfinite(belief)):
        return "detector", "the belief is not finite"
    A_bar, B_bar, _ = (X[0] for X in averaged_model(belief[None], model))
    lam = unstabilisable_eigenvalue(A_bar, B_bar)
    weights = np.linalg.eigvalsh(0.5 * (R + R.T))
    if lam is not None:
        text = f"{lam.real:.4g}" if abs(lam.imag) < 1e-12 else f"{lam.real:.4g}{lam.imag:+.4g}j"
        modes = ", ".join(f"plant.modes[{i}] ({model.mode_names[i]!r})" for i in np.flatnonzero(belief > 0))
        return "plant.modes", (
            f"the belief-averaged pair (A_bar, B_bar) = sum_i pi_i (A_i, B_i) of {modes} is not "
            f"stabilisable there (the eigenvalue {text} of A_bar cannot be moved by B_bar)"
        )
    return "controller.r_s", (
        f"(A_bar, B_bar) is stabilisable there, so the weight R = r_s R0 (eigenvalues "
        f"{weights.min():.3g} to {weights.max():.3g}) is out of scale for the plant"
    )
