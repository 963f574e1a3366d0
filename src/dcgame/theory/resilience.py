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

The printed ω is a bound with exact estimates (ē = 0). With ē > 0 its step P1 misses the
estimate-feedback term: :func:`evidence_bound` then returns the trajectory chain of
:func:`chain_coefficients`, which adds ‖B_θ‖K̄ē, and refuses without the active mode θ.

Where an assumption fails the bound is NaN and a status string says which one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..controller import averaged_model, belief_gain, weight_matrices
from ..errors import DcgameError
from ..linalg import symmetrise
from ..model import SwitchedLinearModel
from ..observers import steady_state_kalman_gains, steady_state_prediction_covariance

__all__ = [
    "Lemma1Terms",
    "Theorem1Terms",
    "spectral_norm",
    "belief_grid",
    "lemma1_terms",
    "theorem1_terms",
    "omega",
    "evidence_bound",
    "chain_coefficients",
    "kalman_error_covariance",
    "e_bar_from_covariance",
    "CertifiedRates",
    "certified_rates",
    "multistep_bound",
    "MarginSensitivity",
    "margin_sensitivity",
    "observer_error_covariances",
    "a2_radius",
    "two_mode_subplant",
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
    lead : (G,)
        ‖C_1A_1 − C_0A_0‖ + K̄‖C_1B_1 − C_0B_0‖, the factor of ‖x_k‖ in the innovation gap.
    norm_B : (2,)
        ‖B_0‖, ‖B_1‖ (the estimate-feedback term ‖B_θ‖K̄ē of the trajectory chain).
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
    lead: np.ndarray
    norm_B: np.ndarray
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
        lead=n_dCA + K_bar_arr * n_dCB,
        norm_B=spectral_norm(model.B),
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


def chain_coefficients(terms: Theorem1Terms, true_mode: int) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (a, b) of the trajectory chain ‖r^(0)_{k+1} − r^(1)_{k+1}‖ ≤ a‖x_{k-1}‖ + bē, (G,).

    The input uses estimates, u_{k-1} = −K x̂_{k-1}, so on the trajectory of the active mode θ
    x_k = A_cl^θ x_{k-1} + B_θK(x_{k-1} − x̂_{k-1}) and ‖x_k‖ ≤ c_Pρ_θ‖x_{k-1}‖ + ‖B_θ‖K̄ē (step P1
    with the estimate error kept). With ‖x̂^(1)_k − x̂^(0)_k‖ ≤ 2ē, ‖x̂^(0)_k‖ ≤ ‖x_k‖ + ē and
    ‖u_k‖ ≤ K̄(‖x_k‖ + ē) in eq. r_tau_bound:

        a = lead·c_Pρ_θ,   b = lead·‖B_θ‖K̄ + Γ_e,   lead = ‖C_1A_1 − C_0A_0‖ + K̄‖C_1B_1 − C_0B_0‖.

    NaN where an assumption of the theorem fails.
    """
    if true_mode not in (0, 1):
        raise DcgameError(f"true_mode: expected 0 or 1, got {true_mode}")
    a = terms.lead * terms.c_P * terms.rho[:, true_mode]
    b = terms.lead * terms.norm_B[true_mode] * terms.K_bar + terms.Gamma_e
    bad = ~terms.valid
    return np.where(bad, np.nan, a), np.where(bad, np.nan, b)


def evidence_bound(
    terms: Theorem1Terms,
    r_bar: np.ndarray,
    x_prev_norm: np.ndarray,
    e_bar: np.ndarray | float,
    *,
    true_mode: int | None = None,
) -> np.ndarray:
    """A valid bound on |ℓ_{k+1}|: eq. single_lemma_bound with ē = 0, the trajectory chain with ē > 0.

    With ē = 0 this is the theorem as printed, r̄_{k+1}κ_Σω_{k+1} (it dominates the chain for
    θ = 0). With ē > 0 the printed ω is not a bound: its step P1, ‖x_k‖ ≤ c_Pρ‖x_{k-1}‖, treats
    the state as fed back exactly, while u_{k-1} = −Kx̂_{k-1} — with x_{k-1} = 0 and errors within
    ē the printed bound can be exceeded (tested). The bound returned is then the chain
    r̄κ_Σ(a‖x_{k-1}‖ + bē) of :func:`chain_coefficients`, which needs the active mode θ; without
    ``true_mode`` it is refused. NaN where assumptions fail.

    Parameters
    ----------
    terms : Theorem1Terms
    r_bar : array (G,) or (G, T)
        r̄_{k+1} = max_i ‖r^(i)_{k+1}‖_{Σ^{-1}}.
    x_prev_norm : array like ``r_bar``
        ‖x_{k-1}‖.
    e_bar : float or array broadcastable to ``r_bar``
        ē of (A2).
    true_mode : {0, 1}, optional
        θ, the active mode; required when ē > 0.
    """
    r_bar = np.asarray(r_bar, dtype=float)
    e = np.asarray(e_bar, dtype=float)
    if np.any(e < 0) or not np.all(np.isfinite(e)):
        raise DcgameError("e_bar: expected finite values >= 0")
    if not np.any(e > 0):
        return r_bar * terms.kappa_sigma * omega(terms, x_prev_norm, 0.0)
    if true_mode is None:
        raise DcgameError(
            "true_mode: needed when e_bar > 0 (the input uses estimates, so the bound adds "
            "||B_theta|| K_bar e_bar for the active mode theta; the printed omega is not a bound then)"
        )
    a, b = chain_coefficients(terms, true_mode)
    x = np.asarray(x_prev_norm, dtype=float)
    extra = (None,) * (x.ndim - 1)
    return r_bar * terms.kappa_sigma * (a[(slice(None), *extra)] * x + b[(slice(None), *extra)] * e)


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


# --------------------------------------------------------------------------- certified margins


@dataclass(frozen=True)
class CertifiedRates:
    """Decrease rates γ (V(A_cl^i x) ≤ (1 − γ)V(x)) of every mode's closed loop, each (G, M).

    Margins from different Lyapunov functions are compared as rates, because a margin m in
    A_clᵀPA_cl − P ⪯ −mI is in the units of P: with P = P(π), m certifies γ = m/λ_max(P).

    Attributes
    ----------
    lemma1 : (G, M)
        m_i/λ_max(P), Lemma 1's margin as a rate (negative where m_i < 0).
    true_margin : (G, M)
        m_true/λ_max(P) with m_true = −λ_max(A_cl^iᵀPA_cl^i − P) (the largest m for this P).
    P_rate : (G, M)
        1 − λ_max(P^{-1/2}A_cl^iᵀPA_cl^iP^{-1/2}): the best rate V = xᵀP(π)x itself certifies.
    certified : (G, M)
        The best rate any quadratic Lyapunov function certifies, to tolerance: 1 − ρ_c² with ρ_c
        the smallest ρ (bisection) for which (A/ρ)ᵀX(A/ρ) − X = −I has a positive definite
        solution X (scipy); NaN where A_cl^i is not Schur stable.
    certificate_c : (G, M)
        sqrt(λ_max(X)/λ_min(X)) of that certificate: the prefactor of ‖x_j‖ ≤ c ρ_c^j‖x_0‖.
    asymptotic : (G, M)
        1 − sr(A_cl^i)², the decrease no Lyapunov function can beat (sr: spectral radius).
    """

    lemma1: np.ndarray
    true_margin: np.ndarray
    P_rate: np.ndarray
    certified: np.ndarray
    certificate_c: np.ndarray
    asymptotic: np.ndarray


def _lyapunov_certificate(A: np.ndarray, rho: float) -> np.ndarray | None:
    """X ≻ 0 with (A/ρ)ᵀX(A/ρ) − X = −I, or None if the solution is not positive definite."""
    import scipy.linalg

    scaled = A / rho
    try:
        X = symmetrise(scipy.linalg.solve_discrete_lyapunov(scaled.T, np.eye(A.shape[0])))
        np.linalg.cholesky(X)
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not np.all(np.isfinite(X)):
        return None
    residual = scaled.T @ X @ scaled - X + np.eye(A.shape[0])
    return X if np.max(np.abs(residual)) <= 1e-8 * max(1.0, float(np.max(np.abs(X)))) else None


def certified_rates(terms: Lemma1Terms, model: SwitchedLinearModel, *, rtol: float = 1e-6) -> CertifiedRates:
    """Lemma 1's rate, the true margin's, P(π)'s best and the best certified rate, per mode.

    The certified rate is found by bisection on ρ ∈ (0, 1): a Lyapunov equation is solved at
    each trial ρ and the trial succeeds if its solution is positive definite (the certificate).
    The returned ρ_c is the smallest successful trial, within ``rtol`` (relative) of the
    infimum, so the ordering lemma1 ≤ true_margin ≤ P_rate ≤ certified ≤ asymptotic holds.

    Parameters
    ----------
    terms : Lemma1Terms
        From :func:`lemma1_terms` (K(π) and P(π) per point).
    model : SwitchedLinearModel
    rtol : float
        Relative tolerance of the bisection on ρ.
    """
    K, P = terms.K, terms.P
    G, M = terms.margin.shape
    Acl = model.A[None] - model.B[None] @ K[:, None]  # (G, M, n, n)
    lam_max = terms.norm_P[:, None]
    eig, vec = np.linalg.eigh(P)
    P_half_inv = vec @ (vec.swapaxes(-1, -2) / np.sqrt(eig)[..., None])  # P^{-1/2}, (G, n, n)
    inner = P_half_inv[:, None] @ np.swapaxes(Acl, -1, -2) @ P[:, None] @ Acl @ P_half_inv[:, None]
    P_rate = 1.0 - np.linalg.eigvalsh(symmetrise(inner))[..., -1]
    radius = terms.spectral_radius
    certified = np.full((G, M), np.nan)
    cert_c = np.full((G, M), np.nan)
    for g in range(G):
        for i in range(M):
            if not radius[g, i] < 1.0:
                continue
            lo, hi = radius[g, i], 1.0  # infeasible below sr; feasible at 1 for a Schur matrix
            X = _lyapunov_certificate(Acl[g, i], hi)
            if X is None:
                continue
            while hi - lo > rtol * hi:
                mid = 0.5 * (lo + hi)
                trial = _lyapunov_certificate(Acl[g, i], mid)
                if trial is None:
                    lo = mid
                else:
                    hi, X = mid, trial
            ev = np.linalg.eigvalsh(X)
            certified[g, i] = 1.0 - hi**2
            cert_c[g, i] = float(np.sqrt(ev[-1] / ev[0]))
    return CertifiedRates(
        lemma1=terms.margin / lam_max,
        true_margin=terms.true_margin / lam_max,
        P_rate=P_rate,
        certified=certified,
        certificate_c=cert_c,
        asymptotic=1.0 - radius**2,
    )


def multistep_bound(c: np.ndarray, rho: np.ndarray, steps: int) -> np.ndarray:
    """c·ρ^j for j = 0..steps (eq. proof_state_converge iterated): ‖x_j‖ ≤ cρ^j‖x_0‖, (..., steps+1).

    With c = c_P and ρ = ρ_i of Theorem 1 this is the paper's multi-step bound; the first j with
    cρ^j < 1 is the first step at which the certificate promises that ‖x‖ has shrunk.
    """
    j = np.arange(int(steps) + 1)
    return np.asarray(c, float)[..., None] * np.asarray(rho, float)[..., None] ** j


# --------------------------------------------------------------------------- sensitivity of ω


@dataclass(frozen=True)
class MarginSensitivity:
    """How ω's state coefficient depends on the margins m_0, m_1 (Theorem 1, two modes), (G, 2).

    Attributes
    ----------
    d_omega_dm : (G, 2)
        ∂(omega_state)/∂m_i at the margins used, K̄, c_P and λ_max(P) held fixed (analytic):
        ∂ρ_i/∂m_i = −1/(2λ_max(P)ρ_i). Multiply by ‖x_{k-1}‖ for ∂ω_{k+1}/∂m_i.
    elasticity : (G, 2)
        (m_i/omega_state)·∂omega_state/∂m_i: the relative change of ω per relative change of m_i.
    span : (G, 2)
        1 − omega_state(m_i = λ_min(P))/omega_state(m_i → 0+), the other margin fixed: the
        largest relative reduction of ω that any admissible m_i (0 < m_i ≤ λ_min(P)) can buy.
    """

    d_omega_dm: np.ndarray
    elasticity: np.ndarray
    span: np.ndarray


def _omega_state_of(terms: Theorem1Terms, model: SwitchedLinearModel, rho: np.ndarray) -> np.ndarray:
    CA, CB = model.C @ model.A, model.C @ model.B
    n_CA1 = float(spectral_norm(CA[1]))
    n_dCA = float(spectral_norm(CA[1] - CA[0]))
    n_dCB = float(spectral_norm(CB[1] - CB[0]))
    return terms.c_P * (
        n_CA1 * (rho[:, 0] + rho[:, 1]) + terms.K_bar * np.max(rho, axis=1) * n_dCB + n_dCA * rho[:, 0]
    )


def margin_sensitivity(terms: Theorem1Terms, model: SwitchedLinearModel) -> MarginSensitivity:
    """∂ω/∂m_i, its elasticity and the span of ω over admissible m_i (eq. Gamma_xe); NaN where invalid.

    Differentiates ω_{k+1}'s coefficient of ‖x_{k-1}‖ through ρ_i = sqrt(1 − m_i/λ_max(P)); at a
    tie ρ_0 = ρ_1 the max is not differentiable and the derivative of the branch of mode i is used.
    """
    CA, CB = model.C @ model.A, model.C @ model.B
    n_CA1 = float(spectral_norm(CA[1]))
    n_dCA = float(spectral_norm(CA[1] - CA[0]))
    n_dCB = float(spectral_norm(CB[1] - CB[0]))
    rho = terms.rho
    lam_max, lam_min = terms.lemma1.norm_P, terms.lemma1.lambda_min_P
    kb = terms.K_bar * n_dCB
    is_max = np.stack([rho[:, 0] >= rho[:, 1], rho[:, 1] > rho[:, 0]], axis=1)
    coeff = np.stack([n_CA1 + n_dCA + kb * is_max[:, 0], n_CA1 + kb * is_max[:, 1]], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = -terms.c_P[:, None] * coeff / (2.0 * lam_max[:, None] * rho)
        omega_s = _omega_state_of(terms, model, rho)
        elasticity = terms.margin_used * d / omega_s[:, None]
        span = np.empty_like(rho)
        for i in range(2):
            hi, lo = rho.copy(), rho.copy()
            hi[:, i] = 1.0  # m_i → 0+
            lo[:, i] = np.sqrt(np.clip(1.0 - lam_min / lam_max, 0.0, None))  # m_i = λ_min(P)
            span[:, i] = 1.0 - _omega_state_of(terms, model, lo) / _omega_state_of(terms, model, hi)
    bad = ~terms.valid[:, None]
    return MarginSensitivity(
        d_omega_dm=np.where(bad, np.nan, d),
        elasticity=np.where(bad, np.nan, elasticity),
        span=np.where(bad, np.nan, span),
    )


# --------------------------------------------------------------------------- (A2) on the whole bank


def observer_error_covariances(
    model: SwitchedLinearModel, belief: np.ndarray, R: np.ndarray | float, true_mode: int
) -> np.ndarray:
    """Stationary covariances of e^(i) = x − x̂^(i) for EVERY observer of the bank, (G, M, n, n).

    The closed loop at a fixed belief π (gain K(π), certainty-equivalent u = −KΣ_jπ_jx̂^(j)) with
    the true mode θ and the steady-state Kalman gains L_i is the augmented loop of
    :func:`dcgame.theory.loop.augmented_loop` (the one the detectability pre-check and the
    output-feedback map use), so Cov z solves a discrete Lyapunov equation (scipy) and Cov e^(i)
    follows (:func:`dcgame.theory.loop.error_covariances`). For i = θ this is
    the matched filter's error covariance (:func:`kalman_error_covariance`); for i ≠ θ it is the
    mismatched observer's, which the control and the model error drive. NaN where the augmented
    loop is not Schur stable (no stationary covariance).

    Parameters
    ----------
    model : SwitchedLinearModel
    belief : array (G, M)
    R : float, (G,) or (G, m, m)
    true_mode : int
    """
    from .loop import augmented_loop, error_covariances, stationary_covariance

    belief = _check_belief(belief, model.n_modes)
    if not (0 <= int(true_mode) < model.n_modes) or int(true_mode) != true_mode:
        raise DcgameError(f"true_mode: expected a mode in 0..{model.n_modes - 1}, got {true_mode}")
    G, M, n = belief.shape[0], model.n_modes, model.n_states
    K, _ = belief_gain(belief, model, _check_R(R, G, model.n_inputs))
    L = steady_state_kalman_gains(model)[0]  # (M, n, p)
    out = np.full((G, M, n, n), np.nan)
    for g in range(G):
        loop = augmented_loop(model, int(true_mode), K[g], belief[g], L)
        if loop.spectral_radius >= 1.0:
            continue
        out[g] = error_covariances(loop, stationary_covariance(loop, model.W, model.V), model.V)
    return out


def a2_radius(covariances: np.ndarray, *, steps: int, confidence: float) -> tuple[np.ndarray, float]:
    """ē with P((A2) on every observer and every step) ≥ ``confidence`` (union bound), and the level.

    With M observers and ``steps`` steps, the per-step, per-observer level is
    1 − (1 − confidence)/(M·steps); ē = sqrt(χ²_n⁻¹(level)·max_i λ_max(Cov e^(i))) bounds each
    Gaussian error with that probability (see :func:`e_bar_from_covariance`), so all M·steps
    events hold together with probability ≥ ``confidence``. Exact for zero-mean stationary
    errors; after a switch the mismatched errors have a transient mean, so it is a model, and
    the dwell tables report the realised coverage beside it.

    Parameters
    ----------
    covariances : array (..., M, n, n)
        From :func:`observer_error_covariances`; a NaN block gives NaN.
    steps : int
    confidence : float in (0, 1)

    Returns
    -------
    e_bar : array (...)
    level : float
    """
    if not (0.0 < confidence < 1.0):
        raise DcgameError(f"confidence: expected a probability in (0, 1), got {confidence}")
    if int(steps) != steps or steps < 1:
        raise DcgameError(f"steps: expected a positive integer, got {steps}")
    cov = np.asarray(covariances, dtype=float)
    M, n = cov.shape[-3], cov.shape[-1]
    level = 1.0 - (1.0 - confidence) / (M * int(steps))
    from scipy.stats import chi2

    bad = np.any(np.isnan(cov), axis=(-3, -2, -1))
    lam = np.linalg.eigvalsh(np.where(np.isnan(cov), 0.0, cov))[..., -1].max(axis=-1)
    return np.where(bad, np.nan, np.sqrt(chi2.ppf(level, n) * lam)), float(level)


def two_mode_subplant(model: SwitchedLinearModel, a: int, b: int) -> SwitchedLinearModel:
    """The plant restricted to modes (a, b), renumbered (0, 1): where Theorem 1 (two modes) applies.

    For an M-mode plant Theorem 1 is read on one pair at a time, e.g. the nominal mode and one
    fault; the belief, the averaged model and K(π) then live on that pair only.
    """
    M = model.n_modes
    if not (0 <= a < M and 0 <= b < M) or a == b:
        raise DcgameError(f"modes: expected two distinct modes in 0..{M - 1}, got ({a}, {b})")
    pick = [a, b]
    names = tuple(model.mode_names[i] for i in pick) if model.mode_names else ()
    return SwitchedLinearModel(
        A=model.A[pick],
        B=model.B[pick],
        C=model.C[pick],
        W=model.W,
        V=model.V,
        likelihood_cov=model.likelihood_cov[pick],
        Q=model.Q[pick],
        x0=model.x0,
        mode_names=names,
    )
