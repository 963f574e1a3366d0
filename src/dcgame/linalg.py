"""Small batched linear algebra: the DARE, symmetrisation, log-space normalisation.

All functions operate on the last two axes and broadcast over any leading batch axes.
"""

from __future__ import annotations

import numpy as np

from .errors import DcgameError

__all__ = [
    "symmetrise",
    "solve_dare",
    "dare_residual",
    "lqr_gain",
    "log_normalise",
]


def symmetrise(X: np.ndarray) -> np.ndarray:
    """(X + Xᵀ)/2 over the last two axes."""
    return 0.5 * (X + np.swapaxes(X, -1, -2))


def _mT(X: np.ndarray) -> np.ndarray:
    return np.swapaxes(X, -1, -2)


def solve_dare(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    *,
    rtol: float = 1e-15,
    max_iter: int = 60,
) -> np.ndarray:
    """Stabilising solution P of the discrete algebraic Riccati equation, batched.

    Solves the paper's eq. (riccati_eq)

        P = Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA

    for every batch entry at once with the structure-preserving doubling algorithm (SDA;
    Chu, Fan, Lin & Wang 2004), which converges quadratically and needs no initial stabilising
    gain. A final Newton–Kleinman correction (one Stein-equation solve, done in closed form via
    the Kronecker form) polishes the result to the rounding level of the equation's residual.

    Parameters
    ----------
    A : array (..., n, n)
    B : array (..., n, m)
    Q : array (..., n, n), symmetric positive semidefinite
    R : array (..., m, m), symmetric positive definite
    rtol : float
        Doubling stops when every entry's relative change ‖H_{j+1} − H_j‖_F/‖H_{j+1}‖_F ≤ rtol.
    max_iter : int
        Raise :class:`DcgameError` if the doubling has not converged by then (a sign of a
        non-stabilisable pair (A, B) or an undetectable (A, Q)).

    Returns
    -------
    P : array (..., n, n), symmetric positive semidefinite
    """
    A, B, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Q, R))
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2], Q.shape[:-2], R.shape[:-2])
    n = A.shape[-1]
    A = np.broadcast_to(A, (*batch, n, n))
    B = np.broadcast_to(B, (*batch, *B.shape[-2:]))
    Q = np.broadcast_to(Q, (*batch, n, n))
    R = np.broadcast_to(R, (*batch, *R.shape[-2:]))
    eye = np.eye(n)
    Ak = A.copy()
    Gk = symmetrise(B @ np.linalg.solve(R, _mT(B)))  # B R⁻¹ Bᵀ
    Hk = symmetrise(Q.copy())
    active = np.ones(batch, dtype=bool)
    # The doubling of a non-stabilisable pair overflows: that is detected below (``finite``) and
    # raised as a DcgameError, so numpy's own overflow warnings would only repeat it, raw.
    with np.errstate(over="ignore"):
        for _ in range(max_iter):
            idx = np.nonzero(active) if batch else ()
            a, g, h = Ak[idx], Gk[idx], Hk[idx]
            Wm = eye + g @ h
            sol = np.linalg.solve(Wm, np.concatenate([a, g], axis=-1))
            Winv_a, Winv_g = sol[..., :n], sol[..., n:]
            a_new = a @ Winv_a
            g_new = symmetrise(g + a @ Winv_g @ _mT(a))
            h_new = symmetrise(h + _mT(a) @ h @ Winv_a)
            change = np.linalg.norm(h_new - h, axis=(-2, -1))
            scale = np.linalg.norm(h_new, axis=(-2, -1))
            Ak[idx], Gk[idx], Hk[idx] = a_new, g_new, h_new
            finite = np.isfinite(scale) & np.isfinite(change)
            if not np.all(finite):  # overflow: (A, B) not stabilisable or (A, Q) not detectable
                raise DcgameError("DARE: doubling overflowed; is (A, B) stabilisable and (A, Q) detectable?")
            done = change <= rtol * scale
            if batch:
                active[idx] = ~done
                if not active.any():
                    break
            elif done:
                break
        else:
            if np.any(active):
                raise DcgameError(
                    "DARE: doubling did not converge; is (A, B) stabilisable and (A, Q) detectable?"
                )
    if not np.all(np.isfinite(Hk)):
        raise DcgameError("DARE: non-finite solution; is (A, B) stabilisable?")
    with np.errstate(all="ignore"):
        P = _newton_polish(A, B, Q, R, Hk)
    # The polish keeps the doubling result unless it is at least as accurate.
    better = dare_residual(A, B, Q, R, P) <= dare_residual(A, B, Q, R, Hk)
    return np.where(np.asarray(better)[..., None, None], P, Hk)


def _newton_polish(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """One Newton–Kleinman step from P: solve P' = A_clᵀP'A_cl + Q + KᵀRK for K = K(P)."""
    n = A.shape[-1]
    K = lqr_gain(A, B, R, P)
    Acl = A - B @ K
    rhs = Q + _mT(K) @ R @ K
    # Stein equation in Kronecker form: (I − A_clᵀ ⊗ A_clᵀ) vec(P') = vec(rhs), row-major vec.
    kron = np.einsum("...ij,...kl->...ikjl", _mT(Acl), _mT(Acl)).reshape(*Acl.shape[:-2], n * n, n * n)
    lhs = np.eye(n * n) - kron
    vec = np.linalg.solve(lhs, rhs.reshape(*rhs.shape[:-2], n * n, 1))
    return symmetrise(vec.reshape(*rhs.shape[:-2], n, n))


def lqr_gain(A: np.ndarray, B: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """K = (R + BᵀPB)⁻¹ BᵀPA (paper eq. lqr_gain_compact), batched; shape (..., m, n)."""
    BtP = _mT(B) @ P
    return np.linalg.solve(R + BtP @ B, BtP @ A)


def dare_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Relative Frobenius residual of the DARE at P, per batch entry.

    ‖Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P‖_F / max(1, ‖P‖_F).
    """
    BtPA = _mT(B) @ P @ A
    res = Q + _mT(A) @ P @ A - _mT(BtPA) @ np.linalg.solve(R + _mT(B) @ P @ B, BtPA) - P
    return np.linalg.norm(res, axis=(-2, -1)) / np.maximum(1.0, np.linalg.norm(P, axis=(-2, -1)))


def log_normalise(log_weights: np.ndarray) -> np.ndarray:
    """exp(log w) / Σ exp(log w) over the last axis, subtracting the max first (no overflow)."""
    shifted = log_weights - np.max(log_weights, axis=-1, keepdims=True)
    weights = np.exp(shifted)
    return weights / np.sum(weights, axis=-1, keepdims=True)
