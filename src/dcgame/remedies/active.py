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

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..components.kinds import Excitation, RunInfo, Setup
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


# Compiled form (lane layout, see dcgame.components.kinds), one lane at a time.


def active_design_interval(h, g, radius):
    """m = 1 closed form, as :func:`~dcgame.remedies.trust_region.maximise_on_interval`:
    argmax_{|δ| ≤ Δ} hδ² + 2gδ."""
    if not radius > 0.0:
        return 0.0
    if not (math.isfinite(h) and math.isfinite(g)):
        return np.nan
    if h < 0.0:
        return min(max(-g / h, -radius), radius)
    if g > 0.0:
        return radius
    if g < 0.0:
        return -radius
    return radius if h > 0.0 else 0.0


def active_design_trust_region(Am, b, radius, out, max_iter):
    """Exact global minimiser of ½δᵀAδ + bᵀδ on ‖δ‖ ≤ Δ into ``out`` (m,), for one problem: the
    algorithm of :func:`~dcgame.remedies.trust_region.solve_trust_region` (eigen-decomposition,
    interior / hard case / secular equation by safeguarded Newton), with the same tie-breaking."""
    m = b.shape[0]
    tiny = 64.0 * 2.220446049250313e-16
    if not radius > 0.0:
        for a in range(m):
            out[a] = 0.0
        return
    finite = True
    for a in range(m):
        if not math.isfinite(b[a]):
            finite = False
        for c in range(m):
            if not math.isfinite(Am[a, c]):
                finite = False
    if not finite:
        for a in range(m):
            out[a] = np.nan
        return
    lam, V = np.linalg.eigh(Am)
    beta = np.empty(m)
    for c in range(m):
        lead = 0
        for r in range(1, m):
            if abs(V[r, c]) > abs(V[lead, c]):
                lead = r
        sign = -1.0 if V[lead, c] < 0 else 1.0
        acc = 0.0
        for r in range(m):
            V[r, c] = V[r, c] * sign
            acc += V[r, c] * b[r]
        beta[c] = acc
    scale = 2.2250738585072014e-308
    b_norm = 0.0
    for c in range(m):
        scale = max(scale, abs(lam[c]))
        b_norm += beta[c] * beta[c]
    b_norm = math.sqrt(b_norm)
    lam1 = lam[0]
    mu_lo = max(0.0, -lam1)
    shifted = np.empty(m)
    coeff = np.empty(m)
    beta_cluster = 0.0
    norm_rest = 0.0
    for c in range(m):
        shifted[c] = lam[c] + mu_lo
        if shifted[c] <= tiny * scale:
            beta_cluster += beta[c] * beta[c]
            coeff[c] = 0.0
        else:
            coeff[c] = beta[c] / shifted[c]
            norm_rest += coeff[c] * coeff[c]
    beta_cluster = math.sqrt(beta_cluster)
    norm_rest = math.sqrt(norm_rest)
    interior = lam1 > tiny * scale and norm_rest <= radius
    hard = (not interior) and beta_cluster <= tiny * max(b_norm, scale * radius) and norm_rest <= radius
    if interior or hard:
        for c in range(m):
            coeff[c] = -coeff[c]
        if hard:
            tau = math.sqrt(max(radius * radius - norm_rest * norm_rest, 0.0)) if lam1 < 0 else 0.0
            if beta[0] > 0:
                tau = -tau
            coeff[0] += tau
    else:
        eps = 2.220446049250313e-16
        lo = 0.0
        hi = b_norm / radius
        t = 0.5 * hi
        for _ in range(max_iter):
            norm = 0.0
            slope = 0.0
            for c in range(m):
                d = shifted[c] + t
                norm += beta[c] * beta[c] / (d * d)
                slope += beta[c] * beta[c] / (d * d * d)
            norm = math.sqrt(norm)
            if norm > radius:
                lo = t
            else:
                hi = t
            slope = slope / norm**3
            step = t - (1.0 / norm - 1.0 / radius) / slope
            if abs(norm - radius) <= 4.0 * eps * radius or (lo > 0 and hi - lo <= 4.0 * eps * lo):
                break
            t = step if (math.isfinite(step) and lo < step < hi) else 0.5 * (lo + hi)
        total = 0.0
        for c in range(m):
            coeff[c] = -beta[c] / (shifted[c] + t)
            total += coeff[c] * coeff[c]
        ratio = radius / math.sqrt(total)
        for c in range(m):
            coeff[c] = coeff[c] * ratio
    for a in range(m):
        acc = 0.0
        for c in range(m):
            acc += V[a, c] * coeff[c]
        out[a] = acc


def active_design_workspace(const):
    """Scratch for one lane: predictions x̂⁺ (M, n), ŷ (M, p), a pair's separation e, e_w (p,),
    H, A = −2H (m, m), g, b = −2g, δ (m,)."""
    A, B, C = const[0], const[1], const[2]
    M, n = A.shape[0], A.shape[1]
    m, p = B.shape[2], C.shape[1]
    return (np.empty((M, n)), np.empty((M, p)), np.empty(p), np.empty(p), np.empty((m, m)),
            np.empty((m, m)), np.empty(m), np.empty(m), np.empty(m))  # fmt: skip


def active_design_step(k, belief, loglik, x_hat, xi, u, delta, const, fs, is_, ws):
    """Compiled active design: H, g of J(δ) = δᵀHδ + 2gᵀδ + c from the bank's one-step predictions
    (pairs whitened by the Cholesky factor of Σ_ij), δ_k = argmax on the ball, u_k = u₀ + δ_k."""
    A, B, C, pi, pj, chol, F_w, weight, radius, max_iter = const
    x_pred, y_pred, e, e_w, H, Am, g, b, d = ws
    M = A.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    p = C.shape[1]
    P = pi.shape[0]
    for q in range(u.shape[1]):
        for i in range(M):
            for a in range(n):
                sa = 0.0
                for c in range(n):
                    sa += A[i, a, c] * x_hat[i, c, q]
                sb = 0.0
                for c in range(m):
                    sb += B[i, a, c] * u[c, q]
                x_pred[i, a] = sa + sb
            for r in range(p):
                sy = 0.0
                for a in range(n):
                    sy += C[i, r, a] * x_pred[i, a]
                y_pred[i, r] = sy
        for a in range(m):
            g[a] = 0.0
            for c in range(m):
                H[a, c] = 0.0
        for t in range(P):
            i = pi[t]
            j = pj[t]
            w = belief[i, q] * belief[j, q]
            for r in range(p):
                # Forward substitution: e_w = chol⁻¹ (ŷ_i − ŷ_j).
                acc = y_pred[i, r] - y_pred[j, r]
                for c in range(r):
                    acc -= chol[t, r, c] * e_w[c]
                e_w[r] = acc / chol[t, r, r]
            for a in range(m):
                sg = 0.0
                for r in range(p):
                    sg += F_w[t, r, a] * e_w[r]
                g[a] += w * sg
                for c in range(m):
                    sh = 0.0
                    for r in range(p):
                        sh += F_w[t, r, a] * F_w[t, r, c]
                    H[a, c] += w * sh
        for a in range(m):
            for c in range(m):
                H[a, c] = H[a, c] - weight * fs[a * m + c, q]
        for a in range(m):
            for c in range(m):
                Am[a, c] = -2.0 * (0.5 * (H[a, c] + H[c, a]))
        if m == 1:
            d[0] = active_design_interval(0.5 * (H[0, 0] + H[0, 0]), g[0], radius)
        else:
            for a in range(m):
                b[a] = -2.0 * g[a]
            active_design_trust_region(Am, b, radius, d, max_iter)
        for a in range(m):
            delta[a, q] = d[a]
            if d[a] != 0.0:
                u[a, q] = u[a, q] + d[a]


@dataclass(frozen=True)
class ActiveDesign(Excitation):
    """One-step active input design: u_k = −K(π_k)x̂_k + δ_k (module docstring).

    A step component (excitation): numpy reference :func:`active_input_design`; compiled, the
    closed form for m = 1 and the exact trust-region solve (eigen-decomposition and secular
    equation) for m > 1, lane by lane. State: R (m·m) per trajectory, read-only.

    Parameters
    ----------
    delta_max : float
        δ_max ≥ 0, the radius of the probe's ball (0 gives δ = 0 exactly: no remedy).
    weight : float
        λ ≥ 0, the price of the probe δᵀRδ against the divergence.
    """

    kind: ClassVar[str] = "excitation"
    name: ClassVar[str] = "active_design"
    compiled_step = active_design_step
    compiled_workspace = active_design_workspace
    compiled_functions = (active_design_interval, active_design_trust_region)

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

    def setup(self, model, run: RunInfo) -> Setup:
        i, j = _pairs(model.n_modes)
        cov = np.asarray(model.likelihood_cov, dtype=float)
        chol = np.linalg.cholesky(0.5 * (cov[i] + cov[j]))  # (P, p, p), as divergence_quadratic
        G = model.C @ model.B
        F_w = np.linalg.solve(chol, G[i] - G[j])  # (P, p, m), data-independent
        f64 = np.ascontiguousarray
        const = (f64(model.A, dtype=float), f64(model.B, dtype=float), f64(model.C, dtype=float),
                 f64(i, dtype=np.int64), f64(j, dtype=np.int64), f64(chol), f64(F_w), float(self.weight),
                 float(self.delta_max), 200)  # fmt: skip
        N, m = run.n_trajectories, model.n_inputs
        return Setup(const=const, fstate=run.R.reshape(N, m * m), data={"model": model, "R": run.R})

    def reference_step(self, k, setup, state, belief, loglik, x_hat, xi, u):
        """(u_k, δ_k, state) by :meth:`input`."""
        u_new, delta = self.input(x_hat, belief, u, setup.data["model"], setup.data["R"])
        return u_new, delta, state

    def reference_finish(self, setup: Setup, state) -> dict:
        return {}
