"""One-step active input design (the dual effect of control): probe so the modes' predictions part.

After the nominal input u₀ = −K(π_k)x̂_k the input is u_k = u₀ + δ_k, where δ_k maximises the
belief-weighted divergence of the modes' one-step output predictions, minus a price on the
probe (Šimandl & Punčochář 2005; Škach, Punčochář & Šimandl 2014, for the one-step criterion):

    J(δ) = Σ_{i<j} π_i π_j ‖ŷ_i(δ) − ŷ_j(δ)‖²_{Σ_ij⁻¹} − λ δᵀRδ,   ‖δ‖ ≤ δ_max,

    ŷ_i(δ) = C_i (A_i x̂^(i)_k + B_i (u₀ + δ)),      Σ_ij = (Σ_i + Σ_j)/2,

with x̂^(i)_k the bank's mode-conditioned estimates, Σ_i the detector's likelihood covariance
(so with Σ_i = Σ the distance is the Mahalanobis distance in the detector's Σ) and R the LQR
input weight. ŷ_i(δ) − ŷ_j(δ) = e_ij + F_ij δ is affine in δ (e_ij = C_i(A_i x̂^(i) + B_iu₀) −
C_j(A_j x̂^(j) + B_ju₀), F_ij = C_iB_i − C_jB_j), so

    J(δ) = δᵀHδ + 2gᵀδ + c,   H = Σ π_iπ_j F_ijᵀΣ_ij⁻¹F_ij − λR,   g = Σ π_iπ_j F_ijᵀΣ_ij⁻¹e_ij,

an indefinite quadratic in general, maximised over the ball exactly by
:func:`~dcgame.remedies.trust_region.maximise_on_ball`. The separation of the predicted outputs
is the quantity Theorem 1 bounds |ℓ_{k+1}| by (through r^(0)_{k+1} − r^(1)_{k+1}), which is why
it is the thing to enlarge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..components.base import Component
from ._checks import nonnegative
from .trust_region import maximise_on_ball

__all__ = [
    "ActiveDesign",
    "divergence_quadratic",
    "divergence_objective",
    "active_input_design",
    "apply_probe",
]


def _pairs(n_modes: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n_modes, k=1)
    return i, j


def divergence_quadratic(
    x_hat_bank: np.ndarray,
    belief: np.ndarray,
    u0: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    likelihood_cov: np.ndarray,
    R: np.ndarray,
    weight: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, g, c) of J(δ) = δᵀHδ + 2gᵀδ + c, the active-design objective (module docstring).

    Parameters
    ----------
    x_hat_bank : array (N, M, n)
        x̂^(i)_k, the observer bank's estimates after step k's update.
    belief : array (N, M)
        π_k.
    u0 : array (N, m)
        The nominal input −K(π_k)x̂_k.
    A, B, C : arrays (M, n, n), (M, n, m), (M, p, n)
    likelihood_cov : array (M, p, p)
        Σ_i, positive definite.
    R : array (N, m, m) or (m, m)
        LQR input weight.
    weight : float
        λ ≥ 0, the price of the probe in units of δᵀRδ.

    Returns
    -------
    H : array (N, m, m), symmetric
    g : array (N, m)
    c : array (N,)
    """
    n_modes = A.shape[0]
    i, j = _pairs(n_modes)
    # One-step output predictions at δ = 0, (N, M, p), and their sensitivity to δ, (M, p, m).
    x_pred = np.einsum("mab,nmb->nma", A, x_hat_bank) + np.einsum("mab,nb->nma", B, u0)
    y_pred = np.einsum("mpa,nma->nmp", C, x_pred)
    G = C @ B
    # Whiten each pair by the Cholesky factor of Σ_ij = (Σ_i + Σ_j)/2: ‖S⁻¹d‖² = dᵀΣ_ij⁻¹d.
    chol = np.linalg.cholesky(0.5 * (likelihood_cov[i] + likelihood_cov[j]))  # (P, p, p)
    e = y_pred[:, i, :] - y_pred[:, j, :]  # (N, P, p)
    F = G[i] - G[j]  # (P, p, m)
    e_w = np.linalg.solve(chol[None], e[..., None])[..., 0]
    F_w = np.linalg.solve(chol, F)
    w = belief[:, i] * belief[:, j]  # (N, P)
    H = np.einsum("nq,qpa,qpb->nab", w, F_w, F_w) - weight * np.broadcast_to(R, (len(u0), *R.shape[-2:]))
    g = np.einsum("nq,qpa,nqp->na", w, F_w, e_w)
    c = np.einsum("nq,nqp,nqp->n", w, e_w, e_w)
    return 0.5 * (H + np.swapaxes(H, -1, -2)), g, c


def divergence_objective(
    delta: np.ndarray,
    x_hat_bank: np.ndarray,
    belief: np.ndarray,
    u0: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    likelihood_cov: np.ndarray,
    R: np.ndarray,
    weight: float,
) -> np.ndarray:
    """J(δ) evaluated directly from its definition (pairs of predictions), shape (N,).

    Written without :func:`divergence_quadratic` so each can check the other.
    """
    n_modes = A.shape[0]
    N = len(u0)
    R = np.broadcast_to(R, (N, *np.shape(R)[-2:]))
    u = u0 + delta
    total = -weight * np.einsum("na,nab,nb->n", delta, R, delta)
    for a in range(n_modes):
        for b in range(a + 1, n_modes):
            ya = (C[a] @ (x_hat_bank[:, a, :] @ A[a].T + u @ B[a].T).T).T
            yb = (C[b] @ (x_hat_bank[:, b, :] @ A[b].T + u @ B[b].T).T).T
            d = ya - yb
            cov = 0.5 * (likelihood_cov[a] + likelihood_cov[b])
            total = total + belief[:, a] * belief[:, b] * np.einsum(
                "np,np->n", d, np.linalg.solve(cov, d.T).T
            )
    return total


def active_input_design(
    x_hat_bank: np.ndarray,
    belief: np.ndarray,
    u0: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    likelihood_cov: np.ndarray,
    R: np.ndarray,
    weight: float,
    delta_max: float | np.ndarray,
) -> np.ndarray:
    """δ_k = argmax_{‖δ‖ ≤ δ_max} J(δ), exactly, for a batch (shapes as :func:`divergence_quadratic`).

    Returns
    -------
    delta : array (N, m)
        Exactly zero where δ_max = 0.
    """
    H, g, _ = divergence_quadratic(x_hat_bank, belief, u0, A, B, C, likelihood_cov, R, weight)
    return maximise_on_ball(H, g, delta_max)


def apply_probe(u0: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """u = u₀ + δ, and exactly u₀ (bit for bit, −0.0 kept) in every entry where δ = 0."""
    return np.where(delta == 0, u0, u0 + delta)


@dataclass(frozen=True)
class ActiveDesign(Component):
    """One-step active input design: u_k = −K(π_k)x̂_k + δ_k (module docstring).

    Parameters
    ----------
    delta_max : float
        δ_max ≥ 0, the radius of the probe's ball (0 gives δ = 0 exactly: no remedy).
    weight : float
        λ ≥ 0, the price of the probe δᵀRδ against the divergence.
    """

    kind: ClassVar[str] = "excitation"
    name: ClassVar[str] = "active_design"

    delta_max: float = 0.1
    weight: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "delta_max", nonnegative("active_design.delta_max", self.delta_max))
        object.__setattr__(self, "weight", nonnegative("active_design.weight", self.weight))

    def delta(
        self, x_hat_bank: np.ndarray, belief: np.ndarray, u0: np.ndarray, model, R: np.ndarray
    ) -> np.ndarray:
        """δ_k (N, m) for a :class:`~dcgame.model.SwitchedLinearModel` ``model``."""
        return active_input_design(
            x_hat_bank, belief, u0, model.A, model.B, model.C, model.likelihood_cov, R,
            self.weight, self.delta_max,
        )  # fmt: skip

    def input(
        self, x_hat_bank: np.ndarray, belief: np.ndarray, u0: np.ndarray, model, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(u_k, δ_k), both (N, m): u_k = u₀ + δ_k, bit-identical to u₀ where δ_k = 0."""
        delta = self.delta(x_hat_bank, belief, u0, model, R)
        return apply_probe(u0, delta), delta
