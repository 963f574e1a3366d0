"""Lemma 1 (belief-dependent LQR resilience) and Theorem 1 (resilience-to-detection bound) as formulas.

Pure array functions: no simulation happens here (the deterministic local rollouts that check
Theorem 1 live in :mod:`dcgame.theory.rollout`). Every norm ‖·‖ is the spectral norm (the matrix
2-norm, largest singular value) and every vector norm is Euclidean, as in the paper.

Lemma 1 (``lem:robust_stability``), for a belief π, a weight R and a mode i:

    Ā_cl = Ā − B̄K(π),   S = Q̄ + K(π)ᵀRK(π),   α = λ_min(S),
    ε_av^i = η_i‖A_1 − A_0‖ + η_i‖K(π)‖‖B_1 − B_0‖                    (eq. lm1:epsilon_av)
    m_i = α − 2‖P‖‖Ā_cl‖ε_av^i − ‖P‖(ε_av^i)²                          (eq. resilience_margin)

and m_i > 0 implies A_cl^iᵀPA_cl^i − P ⪯ −m_i I with A_cl^i = A_i − B_iK(π) (eq. lyapunov_margin).
For M = 2, η_0 = π_1 and η_1 = π_0 (the paper writes π for π_0). For M > 2 we use the same proof
with E_i = A_cl^i − Ā_cl = Σ_j π_j[(A_i − A_j) − (B_i − B_j)K] and the triangle inequality:

    ε_av^i = Σ_{j≠i} π_j (‖A_i − A_j‖ + ‖K(π)‖‖B_i − B_j‖),

which is exactly the paper's expression when M = 2. Beside the sufficient margin m_i we report
the actual Lyapunov decrease λ_max(A_cl^iᵀPA_cl^i − P) (its negative, ``true_margin``, is the largest
m for which eq. lyapunov_margin holds) and the spectral radius of A_cl^i (Schur stability).

Theorem 1 (``lem:res_det_bound``) is stated for two modes only; for M ≠ 2 it raises
:class:`~dcgame.errors.DcgameError`. With a margin m_i > 0 for both modes,

    ρ_i = sqrt(1 − m_i/λ_max(P)),  c_P = sqrt(λ_max(P)/λ_min(P)),  κ_Σ = ‖Σ^{-1/2}‖,
    Γ_e = 2‖C_1A_1‖ + ‖C_1A_1 − C_0A_0‖ + K̄‖C_1B_1 − C_0B_0‖,
    ω_{k+1} = (‖C_1A_1‖c_P(ρ_0 + ρ_1) + K̄c_P max(ρ_0, ρ_1)‖C_1B_1 − C_0B_0‖
              + ‖C_1A_1 − C_0A_0‖c_Pρ_0)‖x_{k-1}‖ + Γ_e ē_k                 (eq. Gamma_xe)
    |ℓ_{k+1}| ≤ r̄_{k+1} κ_Σ ω_{k+1}                                         (eq. single_lemma_bound)

Where an assumption fails the bound is NaN and a status string says which one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..controller import averaged_model, belief_gain, weight_matrices
from ..errors import DcgameError
from ..linalg import symmetrise
from ..model import SwitchedLinearModel
from ..observers import steady_state_prediction_covariance

__all__ = [
    "Lemma1Terms",
    "Theorem1Terms",
    "spectral_norm",
    "belief_grid",
    "lemma1_terms",
    "theorem1_terms",
    "omega",
    "evidence_bound",
    "kalman_error_covariance",
    "e_bar_from_covariance",
    "STATUS_OK",
]

STATUS_OK = "ok"


def spectral_norm(X: np.ndarray) -> np.ndarray:
    """‖X‖₂, the largest singular value, over the last two axes (batched)."""
    X = np.asarray(X, dtype=float)
    return np.linalg.svd(X, compute_uv=False)[..., 0]


def belief_grid(pi0: np.ndarray) -> np.ndarray:
    """Two-mode beliefs (π_0, 1 − π_0) for values π_0 (G,) in [0, 1]: shape (G, 2).

    The paper's scalar belief π is π_0, the belief in the nominal mode 0.
    """
    pi0 = np.atleast_1d(np.asarray(pi0, dtype=float))
    if np.any(~np.isfinite(pi0)) or np.any(pi0 < 0) or np.any(pi0 > 1):
        raise DcgameError("pi: expected beliefs in [0, 1]")
    return np.stack([pi0, 1.0 - pi0], axis=-1)


@dataclass(frozen=True)
class Lemma1Terms:
    """Lemma 1 quantities on G (belief, R) points, for each of the M modes.

    Attributes
    ----------
    belief : (G, M)
        π.
    R : (G, m, m)
    K : (G, m, n)
        K(π), eq. lqr_gain_compact.
    P : (G, n, n)
        P(π), the stabilising DARE solution (eq. riccati_eq) on (Ā, B̄, Q̄, R).
    alpha : (G,)
        α = λ_min(Q̄ + KᵀRK).
    norm_P, lambda_min_P, norm_K, norm_Acl_bar : (G,)
        ‖P‖ (= λ_max(P)), λ_min(P), ‖K‖, ‖Ā_cl‖ (spectral norms).
    eps_av : (G, M)
        ε_av^i (eq. lm1:epsilon_av, generalised for M > 2 as in the module docstring).
    eps_exact : (G, M)
        ‖E_i‖ = ‖A_cl^i − Ā_cl‖ ≤ ε_av^i, the quantity ε_av^i bounds.
    margin : (G, M)
        m_i of eq. resilience_margin (sufficient condition holds iff m_i > 0).
    true_decrease : (G, M)
        λ_max(A_cl^iᵀPA_cl^i − P).
    spectral_radius : (G, M)
        max |eig(A_cl^i)|.
    """

    belief: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    alpha: np.ndarray
    norm_P: np.ndarray
    lambda_min_P: np.ndarray
    norm_K: np.ndarray
    norm_Acl_bar: np.ndarray
    eps_av: np.ndarray
    eps_exact: np.ndarray
    margin: np.ndarray
    true_decrease: np.ndarray
    spectral_radius: np.ndarray

    @property
    def true_margin(self) -> np.ndarray:
        """−λ_max(A_cl^iᵀPA_cl^i − P): the largest m with A_cl^iᵀPA_cl^i − P ⪯ −mI, (G, M)."""
        return -self.true_decrease

    @property
    def condition_holds(self) -> np.ndarray:
        """Lemma 1's sufficient condition α > 2‖P‖‖Ā_cl‖ε + ‖P‖ε², i.e. m_i > 0, (G, M)."""
        return self.margin > 0

    @property
    def schur(self) -> np.ndarray:
        """A_cl^i Schur stable (spectral radius < 1), (G, M)."""
        return self.spectral_radius < 1.0


def _check_belief(belief: np.ndarray, n_modes: int) -> np.ndarray:
    belief = np.atleast_2d(np.asarray(belief, dtype=float))
    if belief.ndim != 2 or belief.shape[1] != n_modes:
        raise DcgameError(f"belief: expected shape (G, {n_modes}), got {belief.shape}")
    if np.any(~np.isfinite(belief)) or np.any(belief < 0) or np.any(np.abs(belief.sum(axis=1) - 1) > 1e-9):
        raise DcgameError("belief: expected non-negative rows summing to 1")
    return belief


def _check_R(R: np.ndarray | float, n_points: int, n_inputs: int) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.ndim <= 1:
        r_s = np.broadcast_to(R, (n_points,))
        if np.any(~np.isfinite(r_s)) or np.any(r_s <= 0):
            raise DcgameError(f"r_s: expected values > 0, got {np.unique(r_s).tolist()}")
        return weight_matrices(r_s, n_inputs)
    R = np.broadcast_to(R, (n_points, n_inputs, n_inputs))
    if np.any(~np.isfinite(R)) or np.any(np.linalg.eigvalsh(symmetrise(R)) <= 0):
        raise DcgameError("R: expected finite positive definite control weights")
    return R


def lemma1_terms(model: SwitchedLinearModel, belief: np.ndarray, R: np.ndarray | float) -> Lemma1Terms:
    """Lemma 1's terms for G beliefs and weights, all modes at once (one batched DARE).

    Parameters
    ----------
    model : SwitchedLinearModel
    belief : array (G, M)
        Beliefs π on the simplex (use :func:`belief_grid` for the paper's scalar π).
    R : float, array (G,) of r_s, or array (G, m, m)
        Control weights; a scalar or (G,) means R = r_s·I.

    Returns
    -------
    Lemma1Terms
    """
    belief = _check_belief(belief, model.n_modes)
    G = belief.shape[0]
    R = _check_R(R, G, model.n_inputs)
    K, P = belief_gain(belief, model, R)
    A_bar, B_bar, Q_bar = averaged_model(belief, model)
    Acl_bar = A_bar - B_bar @ K
    S = symmetrise(Q_bar + np.swapaxes(K, -1, -2) @ R @ K)
    alpha = np.linalg.eigvalsh(S)[:, 0]
    eig_P = np.linalg.eigvalsh(P)
    norm_P = eig_P[:, -1]
    norm_K = spectral_norm(K)
    norm_Acl_bar = spectral_norm(Acl_bar)

    dA = spectral_norm(model.A[:, None] - model.A[None, :])  # (M, M): ‖A_i − A_j‖
    dB = spectral_norm(model.B[:, None] - model.B[None, :])
    # ε_av^i = Σ_j π_j (‖A_i − A_j‖ + ‖K‖‖B_i − B_j‖); the j = i term is zero.
    eps_av = np.einsum("gj,ij->gi", belief, dA) + norm_K[:, None] * np.einsum("gj,ij->gi", belief, dB)
    Acl = model.A[None] - model.B[None] @ K[:, None]  # (G, M, n, n): A_i − B_i K(π)
    eps_exact = spectral_norm(Acl - Acl_bar[:, None])
    margin = alpha[:, None] - 2 * (norm_P * norm_Acl_bar)[:, None] * eps_av - norm_P[:, None] * eps_av**2
    decrease = symmetrise(np.swapaxes(Acl, -1, -2) @ P[:, None] @ Acl - P[:, None])
    true_decrease = np.linalg.eigvalsh(decrease)[..., -1]
    spectral_radius = np.max(np.abs(np.linalg.eigvals(Acl)), axis=-1)
    return Lemma1Terms(
        belief=belief,
        R=R,
        K=K,
        P=P,
        alpha=alpha,
        norm_P=norm_P,
        lambda_min_P=eig_P[:, 0],
        norm_K=norm_K,
        norm_Acl_bar=norm_Acl_bar,
        eps_av=eps_av,
        eps_exact=eps_exact,
        margin=margin,
        true_decrease=true_decrease,
        spectral_radius=spectral_radius,
    )


@dataclass(frozen=True)
class Theorem1Terms:
    """Theorem 1's belief-level terms on G points (two modes).

    Attributes
    ----------
    lemma1 : Lemma1Terms
    margin_used : (G, 2)
        The m_i put into ρ_i: Lemma 1's m_i (``margin="lemma1"``) or the true Lyapunov margin
        −λ_max(A_cl^iᵀPA_cl^i − P) (``margin="true"``; the proof of Theorem 1 only uses eq.
        lyapunov_margin, which the true margin satisfies with equality).
    rho : (G, 2)
        ρ_i = sqrt(1 − m_i/λ_max(P)); NaN where m_i ≤ 0.
    c_P : (G,)
    kappa_sigma : float
        κ_Σ = ‖Σ^{-1/2}‖ = 1/sqrt(λ_min(Σ)); NaN if Σ_0 ≠ Σ_1.
    K_bar : (G,)
        K̄ of (A3); default ‖K(π)‖, so (A3) holds by construction.
    Gamma_e : (G,)
    omega_state : (G,)
        The coefficient of ‖x_{k-1}‖ in ω_{k+1}.
    status : (G,) of str
        ``"ok"``, or which assumption fails (the bound is then NaN).
    """

    lemma1: Lemma1Terms
    margin_used: np.ndarray
    rho: np.ndarray
    c_P: np.ndarray
    kappa_sigma: float
    K_bar: np.ndarray
    Gamma_e: np.ndarray
    omega_state: np.ndarray
    status: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """Where every assumption of Theorem 1 holds (the bound is a number), (G,)."""
        return self.status == STATUS_OK


def theorem1_terms(
    model: SwitchedLinearModel,
    belief: np.ndarray,
    R: np.ndarray | float,
    *,
    margin: str = "lemma1",
    K_bar: float | np.ndarray | None = None,
) -> Theorem1Terms:
    """Theorem 1's terms ρ_i, c_P, κ_Σ, Γ_e and the state coefficient of ω_{k+1} (eq. Gamma_xe).

    Parameters
    ----------
    model : SwitchedLinearModel
        Two modes (Theorem 1 is stated for Θ = {0, 1}).
    belief : array (G, 2)
        The fixed belief π of each local trajectory.
    R : float, array (G,) or array (G, m, m)
    margin : {"lemma1", "true"}
        Which m_i defines ρ_i (see :class:`Theorem1Terms`).
    K_bar : float or array (G,), optional
        The gain bound of (A3); default ‖K(π)‖. A value below ‖K(π)‖ violates (A3).

    Returns
    -------
    Theorem1Terms
    """
    if model.n_modes != 2:
        raise DcgameError(
            f"Theorem 1: stated for two modes (Gamma_e and omega single out modes 0 and 1); "
            f"the model has {model.n_modes} modes"
        )
    if margin not in ("lemma1", "true"):
        raise DcgameError(f"margin: expected 'lemma1' or 'true', got {margin!r}")
    lem = lemma1_terms(model, belief, R)
    G = lem.belief.shape[0]
    m_used = lem.margin if margin == "lemma1" else lem.true_margin
    lam_max, lam_min = lem.norm_P, lem.lambda_min_P
    with np.errstate(invalid="ignore"):
        rho = np.where(m_used > 0, np.sqrt(np.clip(1.0 - m_used / lam_max[:, None], 0.0, None)), np.nan)
    c_P = np.sqrt(lam_max / lam_min)
    K_bar_arr = lem.norm_K.copy() if K_bar is None else np.broadcast_to(np.asarray(K_bar, float), (G,)).copy()

    CA = model.C @ model.A  # (2, p, n)
    CB = model.C @ model.B
    n_CA1 = float(spectral_norm(CA[1]))
    n_dCA = float(spectral_norm(CA[1] - CA[0]))
    n_dCB = float(spectral_norm(CB[1] - CB[0]))
    Gamma_e = 2 * n_CA1 + n_dCA + K_bar_arr * n_dCB
    omega_state = c_P * (
        n_CA1 * (rho[:, 0] + rho[:, 1]) + K_bar_arr * np.max(rho, axis=1) * n_dCB + n_dCA * rho[:, 0]
    )

    sigma = model.likelihood_cov
    same_sigma = np.allclose(sigma[0], sigma[1], rtol=0.0, atol=1e-14 * max(1.0, float(np.abs(sigma).max())))
    kappa = 1.0 / np.sqrt(np.linalg.eigvalsh(sigma[0])[0]) if same_sigma else np.nan

    status = np.full(G, STATUS_OK, dtype=object)
    for g in range(G):
        problems = []
        if not same_sigma:
            problems.append("A1 fails: Sigma_0 != Sigma_1")
        if K_bar_arr[g] < lem.norm_K[g] * (1 - 1e-12):
            problems.append("A3 fails: K_bar < ||K(pi)||")
        for i in range(2):
            if not m_used[g, i] > 0:
                problems.append(f"m_{i} <= 0" + (" (Lemma 1)" if margin == "lemma1" else " (true margin)"))
        if problems:
            status[g] = "; ".join(problems)
    bad = status != STATUS_OK
    omega_state = np.where(bad, np.nan, omega_state)
    return Theorem1Terms(
        lemma1=lem,
        margin_used=m_used,
        rho=rho,
        c_P=c_P,
        kappa_sigma=float(kappa),
        K_bar=K_bar_arr,
        Gamma_e=Gamma_e,
        omega_state=omega_state,
        status=status,
    )


def omega(terms: Theorem1Terms, x_prev_norm: np.ndarray, e_bar: np.ndarray | float) -> np.ndarray:
    """ω_{k+1} = omega_state·‖x_{k-1}‖ + Γ_e ē_k (eq. Gamma_xe), broadcast over (G, ...) inputs.

    ``x_prev_norm`` has shape (G,) or (G, T); NaN where an assumption fails.
    """
    x_prev_norm = np.asarray(x_prev_norm, dtype=float)
    extra = (None,) * (x_prev_norm.ndim - 1)
    e_bar = np.asarray(e_bar, dtype=float)
    return (
        terms.omega_state[(slice(None), *extra)] * x_prev_norm + terms.Gamma_e[(slice(None), *extra)] * e_bar
    )


def evidence_bound(
    terms: Theorem1Terms, r_bar: np.ndarray, x_prev_norm: np.ndarray, e_bar: np.ndarray | float
) -> np.ndarray:
    """The right side of eq. single_lemma_bound, r̄_{k+1} κ_Σ ω_{k+1}; NaN where assumptions fail.

    Parameters
    ----------
    terms : Theorem1Terms
    r_bar : array (G,) or (G, T)
        r̄_{k+1} = max_i ‖r^(i)_{k+1}‖_{Σ^{-1}}.
    x_prev_norm : array like ``r_bar``
        ‖x_{k-1}‖.
    e_bar : float or array broadcastable to ``r_bar``
        ē_k of (A2).
    """
    return np.asarray(r_bar, dtype=float) * terms.kappa_sigma * omega(terms, x_prev_norm, e_bar)


def kalman_error_covariance(model: SwitchedLinearModel) -> np.ndarray:
    """Steady-state filtered error covariance of each mode's Kalman filter, (M, n, n).

    P⁻_i solves the filter DARE P⁻ = A_iP⁻A_iᵀ − A_iP⁻C_iᵀ(C_iP⁻C_iᵀ + Σ_v)⁻¹C_iP⁻A_iᵀ + Σ_w
    (scipy), and P_i = P⁻_i − P⁻_iC_iᵀ(C_iP⁻_iC_iᵀ + Σ_v)⁻¹C_iP⁻_i. This is the covariance the
    paper's Remark (rem:probability) turns into a confidence radius ē.
    """
    P_pred = steady_state_prediction_covariance(model)
    Ct = np.swapaxes(model.C, -1, -2)
    S = model.C @ P_pred @ Ct + model.V
    return symmetrise(P_pred - P_pred @ Ct @ np.linalg.solve(S, model.C @ P_pred))


def e_bar_from_covariance(covariance: np.ndarray, level: float) -> float:
    """ē = sqrt(χ²_n⁻¹(level) · max_i λ_max(P_i)) for error covariances P_i (M, n, n) or (n, n).

    For a Gaussian error e ~ N(0, P_i), P(‖e‖ ≤ ē) ≥ P(eᵀP_i⁻¹e ≤ χ²_n⁻¹(level)) = level, so (A2)
    holds for one mode with probability at least ``level`` and for both with at least
    1 − 2(1 − level) (union bound): the Remark's high-probability event, not a certainty.
    """
    if not (0.0 < level < 1.0):
        raise DcgameError(f"level: expected a confidence level in (0, 1), got {level}")
    cov = np.asarray(covariance, dtype=float)
    n = cov.shape[-1]
    from scipy.stats import chi2  # imported here: scipy.stats alone costs ~0.4 s at start-up

    return float(np.sqrt(chi2.ppf(level, n) * np.max(np.linalg.eigvalsh(cov)[..., -1])))
