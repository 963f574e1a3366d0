"""The certainty-equivalent output-feedback loop: plant, observer bank and belief LQR together.

Lemma 1 and Theorem 1 reason about the *state-feedback* loop A_cl^i = A_i − B_iK(π). The paper's
controller feeds back estimates, u = −K(π)Σ_jπ_jx̂^(j) (eq. lqr_gain_compact_hatx), and the
observers of the bank run on the data of the true mode whatever the belief. At a fixed belief π
with steady-state observer gains L_l that loop is one linear system. In the step order of
docs/protocol.md, with the augmented state

    z_k = (x_k, x̂^(0)_{k−1}, …, x̂^(M−1)_{k−1})          (dimension d = n(M + 1))

and u_{k−1} = −K Σ_j π_j x̂^(j)_{k−1}, every step is

    x̂⁻^(l) = A_l E_l z_k − B_l K Σ_j π_j E_j z_k =: P_l z_k
    r^(l)_k = y_k − C_l x̂⁻^(l) = (C_θ E_x − C_l P_l) z_k + v_k =: H_l z_k + v_k
    x̂^(l)_k = (P_l + L_l H_l) z_k + L_l v_k
    x_{k+1} = A_θ x_k − B_θ K Σ_j π_j x̂^(j)_k + w_k

so z_{k+1} = F z_k + G_w w_k + G_v v_k (:func:`augmented_loop`). This module is the one place that
builds F: the detectability pre-check (:mod:`dcgame.changedetection.precheck`, one-hot beliefs,
"believed mode j"), the (A2) covariances of :func:`dcgame.theory.resilience.observer_error_covariances`
and the output-feedback map of ``dcgame margin`` (:func:`output_feedback_map`) all call it.

Evidence. The detector's log-likelihood ratio of mode a against mode b,

    ℓ_k = log 𝓛_k(a) − log 𝓛_k(b) = c_a − c_b − ½ r^(a)ᵀ Σ_a⁻¹ r^(a) + ½ r^(b)ᵀ Σ_b⁻¹ r^(b),

is a quadratic form in the jointly Gaussian innovations; with their mean μ and covariance S,
E ℓ = c_a − c_b + tr(QS) + μᵀQμ and Var ℓ = 2 tr(QSQS) + 4 μᵀQSQμ (:func:`llr_moments`). Σ_l is
the detector's likelihood covariance, not the innovation covariance, so E ℓ is not a
Kullback–Leibler divergence and can have either sign. Where F is Schur stable z has a stationary
covariance (:func:`stationary_covariance`, scipy's ``solve_discrete_lyapunov``) and the
**stationary drift** follows exactly; the **transient** from a given state at a switch is
propagated exactly by the mean and covariance recursions (:func:`evidence_path`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..controller import belief_gain, weight_matrices
from ..errors import DcgameError
from ..model import SwitchedLinearModel
from ..observers import steady_state_kalman_gains

__all__ = [
    "ClosedLoop",
    "augmented_loop",
    "closed_loop",
    "stationary_covariance",
    "llr_moments",
    "evidence_path",
    "error_covariances",
    "LoopEvidence",
    "loop_evidence",
    "output_feedback_map",
    "OUTPUT_FEEDBACK_COLUMNS",
]


@dataclass(frozen=True)
class ClosedLoop:
    """The augmented linear system z_{k+1} = F z_k + G_w w_k + G_v v_k, r_k = H z_k + J v_k.

    Attributes
    ----------
    F : array (d, d), d = n(M + 1)
    G_w : array (d, n)
    G_v : array (d, p)
    H : array (M p, d)
        Innovations of all modes stacked, r = (r^(0), …, r^(M−1)).
    J : array (M p, p)
        Stacked identities (every innovation carries the same v_k).
    estimate : array (M, n, d)
        x̂^(l)_k = estimate[l] z_k + L_l v_k.
    L : array (M, n, p)
        The observer gains of the loop.
    """

    F: np.ndarray
    G_w: np.ndarray
    G_v: np.ndarray
    H: np.ndarray
    J: np.ndarray
    estimate: np.ndarray
    L: np.ndarray

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.F))))

    def noise_covariance(self, W: np.ndarray, V: np.ndarray) -> np.ndarray:
        """G_w Σ_w G_wᵀ + G_v Σ_v G_vᵀ (w and v independent)."""
        return self.G_w @ W @ self.G_w.T + self.G_v @ V @ self.G_v.T


def augmented_loop(
    model: SwitchedLinearModel, plant: int, K: np.ndarray, weights: np.ndarray, L: np.ndarray
) -> ClosedLoop:
    """The augmented system of plant ``plant`` under u = −K Σ_j w_j x̂^(j) (module docstring).

    Parameters
    ----------
    model : SwitchedLinearModel
    plant : int
        θ, the true mode.
    K : array (m, n)
        The controller's gain (K(π) for the belief-LQR).
    weights : array (M,)
        The belief π that mixes the estimates (one-hot e_j: the controller uses x̂^(j) only).
    L : array (M, n, p)
        Observer gains (steady-state Kalman gains for the stationary analysis).
    """
    M, n, p = model.n_modes, model.n_states, model.n_outputs
    weights = np.asarray(weights, dtype=float)
    if weights.shape != (M,):
        raise DcgameError(f"belief: expected shape ({M},), got {weights.shape}")
    d = n * (M + 1)

    def select(block: int) -> np.ndarray:  # E_x (block 0) or E_l (block l + 1)
        E = np.zeros((n, d))
        E[:, n * block : n * (block + 1)] = np.eye(n)
        return E

    E_x = select(0)
    mixed = sum(weights[j] * select(j + 1) for j in range(M))  # Σ_j π_j E_j
    P = [model.A[l] @ select(l + 1) - model.B[l] @ K @ mixed for l in range(M)]
    H = [model.C[plant] @ E_x - model.C[l] @ P[l] for l in range(M)]
    post = [P[l] + L[l] @ H[l] for l in range(M)]  # x̂^(l)_k in terms of z_k (plus L_l v_k)
    post_mixed = sum(weights[j] * post[j] for j in range(M))
    L_mixed = sum(weights[j] * L[j] for j in range(M))
    F = np.vstack([model.A[plant] @ E_x - model.B[plant] @ K @ post_mixed, *post])
    G_v = np.vstack([-model.B[plant] @ K @ L_mixed, *[L[l] for l in range(M)]])
    G_w = np.vstack([np.eye(n), np.zeros((n * M, n))])
    return ClosedLoop(
        F=F,
        G_w=G_w,
        G_v=G_v,
        H=np.vstack(H),
        J=np.tile(np.eye(p), (M, 1)),
        estimate=np.stack(post),
        L=np.asarray(L, dtype=float),
    )


def closed_loop(
    model: SwitchedLinearModel, plant: int, K: np.ndarray, believed: int, L: np.ndarray
) -> ClosedLoop:
    """:func:`augmented_loop` at the one-hot belief e_believed (the controller uses x̂^(believed))."""
    return augmented_loop(model, plant, K, np.eye(model.n_modes)[believed], L)


def stationary_covariance(loop: ClosedLoop, W: np.ndarray, V: np.ndarray) -> np.ndarray:
    """X solving X = F X Fᵀ + G_wΣ_wG_wᵀ + G_vΣ_vG_vᵀ; raises if F is not Schur stable."""
    if loop.spectral_radius >= 1.0:
        raise DcgameError(f"closed loop: not Schur stable (spectral radius {loop.spectral_radius:.4g})")
    X = scipy.linalg.solve_discrete_lyapunov(loop.F, loop.noise_covariance(W, V))
    return 0.5 * (X + X.T)


def error_covariances(loop: ClosedLoop, X: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Cov(x_k − x̂^(l)_k) for every observer l from Cov z_k = X, (M, n, n).

    e^(l)_k = (E_x − estimate[l]) z_k − L_l v_k, and v_k is independent of z_k.
    """
    M, n, d = loop.estimate.shape
    E_x = np.zeros((n, d))
    E_x[:, :n] = np.eye(n)
    out = np.empty((M, n, n))
    for l in range(M):
        D = E_x - loop.estimate[l]
        C = D @ X @ D.T + loop.L[l] @ V @ loop.L[l].T
        out[l] = 0.5 * (C + C.T)
    return out


def llr_moments(
    S: np.ndarray, mu: np.ndarray, likelihood_cov: np.ndarray, alternative: int, believed: int
) -> tuple[float, float]:
    """Mean and variance of ℓ = log 𝓛(a) − log 𝓛(b) for innovations r ~ N(μ, S) of all modes.

    Parameters
    ----------
    S : array (M p, M p)
        Covariance of the stacked innovations.
    mu : array (M p,)
        Their mean.
    likelihood_cov : array (M, p, p)
        Σ_l of the detector.
    alternative, believed : int
        a and b (the pre-check's alternative and believed mode).
    """
    M, p, _ = likelihood_cov.shape
    Q = np.zeros((M * p, M * p))
    sa, sj = slice(alternative * p, (alternative + 1) * p), slice(believed * p, (believed + 1) * p)
    Q[sa, sa] = -0.5 * np.linalg.inv(likelihood_cov[alternative])
    Q[sj, sj] += 0.5 * np.linalg.inv(likelihood_cov[believed])
    logdet = np.linalg.slogdet(likelihood_cov)[1]
    const = -0.5 * (logdet[alternative] - logdet[believed])
    QS = Q @ S
    mean = const + float(np.trace(QS)) + float(mu @ Q @ mu)
    var = 2.0 * float(np.trace(QS @ QS)) + 4.0 * float(mu @ Q @ S @ Q @ mu)
    return mean, var


def evidence_path(
    loop: ClosedLoop,
    model: SwitchedLinearModel,
    alternative: int,
    believed: int,
    mean0: np.ndarray,
    cov0: np.ndarray,
    steps: int,
) -> np.ndarray:
    """Mean drift d_t = E ℓ_t for t = 0..steps−1 from z_0 ~ (mean0, cov0), exactly.

    m_{t+1} = F m_t, X_{t+1} = F X_t Fᵀ + G_wΣ_wG_wᵀ + G_vΣ_vG_vᵀ; the innovations have mean H m_t
    and covariance H X_t Hᵀ + J Σ_v Jᵀ.
    """
    noise = loop.noise_covariance(model.W, model.V)
    innovation_noise = loop.J @ model.V @ loop.J.T
    m, X = np.asarray(mean0, dtype=float), np.asarray(cov0, dtype=float)
    out = np.empty(steps)
    for t in range(steps):
        S = loop.H @ X @ loop.H.T + innovation_noise
        out[t] = llr_moments(S, loop.H @ m, model.likelihood_cov, alternative, believed)[0]
        m, X = loop.F @ m, loop.F @ X @ loop.F.T + noise
        if not np.all(np.isfinite(X)):
            out[t + 1 :] = np.inf
            break
    return out


@dataclass(frozen=True)
class LoopEvidence:
    """Evidence of mode a against mode b on one augmented loop.

    ``drift`` and ``llr_sd``: stationary mean and standard deviation of ℓ per step (NaN if the
    loop is unstable); ``transient`` (steps,): the mean drift d_t from the given state.
    """

    stable: bool
    spectral_radius: float
    drift: float
    llr_sd: float
    transient: np.ndarray


def loop_evidence(
    loop: ClosedLoop,
    model: SwitchedLinearModel,
    alternative: int,
    reference: int,
    *,
    mean0: np.ndarray,
    cov0: np.ndarray,
    steps: int,
    stationary: np.ndarray | None = None,
) -> LoopEvidence:
    """Stationary drift (where stable) and transient of ℓ = log 𝓛(alternative) − log 𝓛(reference).

    ``stationary``: the loop's stationary covariance if already known (else solved here).
    """
    radius = loop.spectral_radius
    stable = radius < 1.0
    drift = sd = np.nan
    if stable:
        X = stationary_covariance(loop, model.W, model.V) if stationary is None else stationary
        S = loop.H @ X @ loop.H.T + loop.J @ model.V @ loop.J.T
        drift, var = llr_moments(S, np.zeros(S.shape[0]), model.likelihood_cov, alternative, reference)
        sd = float(np.sqrt(var))
    transient = evidence_path(loop, model, alternative, reference, mean0, cov0, steps)
    return LoopEvidence(stable=stable, spectral_radius=radius, drift=drift, llr_sd=sd, transient=transient)


OUTPUT_FEEDBACK_COLUMNS = (
    "r_s",
    "true_mode",
    "belief",
    "believed",
    "alternative",
    "spectral_radius",
    "stable",
    "decrease_rate",
    "state_feedback_radius",
    "true_margin",
    "lemma1_margin",
    "drift",
    "llr_sd",
    "transient_steps",
    "transient_evidence",
    "transient_first_drift",
    "transient_last_drift",
)


def output_feedback_map(
    model: SwitchedLinearModel,
    r_s,
    *,
    beliefs: np.ndarray | None = None,
    observer_gains: np.ndarray | None = None,
    transient_steps: int = 20,
):
    """The output-feedback map: every (r_s, true mode θ, belief π, alternative a ≠ θ), one row.

    Columns (:data:`OUTPUT_FEEDBACK_COLUMNS`):

    - ``spectral_radius``/``stable`` of the augmented loop F (plant θ, bank, belief-LQR K(π));
      ``decrease_rate`` = 1 − sr(F)² where stable (the asymptotic decrease of any quadratic
      Lyapunov function, as ``certified_rates.asymptotic`` of the state-feedback loop), NaN else;
    - beside it the state-feedback loop of Lemma 1: ``state_feedback_radius`` = sr(A_θ − B_θK(π)),
      ``true_margin`` −λ_max(A_clᵀPA_cl − P) and Lemma 1's ``lemma1_margin`` m_θ;
    - ``drift``, ``llr_sd``: stationary mean and sd of ℓ = log 𝓛(θ) − log 𝓛(a) per step (evidence
      *for* the true mode; NaN where the loop is unstable);
    - the transient from the pre-switch state, for one-hot beliefs e_j with j ≠ θ (the switch
      j → θ not yet seen by the detector): z at the switch drawn from the stationary distribution
      of the loop (plant j, belief e_j); ``transient_evidence`` = Σ_{t<steps} E ℓ_t, and the mean
      drift of its first and last step. NaN for other beliefs or an unstable pre-switch loop.

    Parameters
    ----------
    model : SwitchedLinearModel
    r_s : iterable of float
        R = r_s·I.
    beliefs : array (G, M), optional
        Default the M one-hot beliefs (the believed mode j).
    observer_gains : array (M, n, p), optional
        Default the steady-state Kalman gains.
    transient_steps : int

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    from .resilience import lemma1_terms

    M = model.n_modes
    if M < 2:
        raise DcgameError("model: the output-feedback map needs at least two modes")
    if int(transient_steps) != transient_steps or transient_steps < 1:
        raise DcgameError(f"transient_steps: expected a positive integer, got {transient_steps}")
    one_hot = beliefs is None
    beliefs = np.eye(M) if one_hot else np.atleast_2d(np.asarray(beliefs, dtype=float))
    if beliefs.ndim != 2 or beliefs.shape[1] != M:
        raise DcgameError(f"beliefs: expected shape (G, {M}), got {beliefs.shape}")
    if np.any(beliefs < 0) or np.any(np.abs(beliefs.sum(axis=1) - 1) > 1e-9):
        raise DcgameError("beliefs: expected non-negative rows summing to 1")
    L = steady_state_kalman_gains(model)[0] if observer_gains is None else np.asarray(observer_gains, float)
    if L.shape != (M, model.n_states, model.n_outputs):
        raise DcgameError(
            f"observer_gains: expected shape {(M, model.n_states, model.n_outputs)}, got {L.shape}"
        )
    r_s = [float(r) for r in r_s]
    if not r_s or any(not (np.isfinite(r) and r > 0) for r in r_s):
        raise DcgameError(f"r_s: expected values > 0, got {r_s}")
    d = model.n_states * (M + 1)
    rows = []
    for rs in r_s:
        lem = lemma1_terms(model, beliefs, np.full(len(beliefs), rs))
        K_hot = belief_gain(np.eye(M), model, weight_matrices(np.full(M, rs), model.n_inputs))[0]
        for g, belief in enumerate(beliefs):
            hot = np.flatnonzero(np.abs(belief - 1.0) < 1e-12)
            believed = int(hot[0]) if hot.size else -1
            label = f"mode {believed}" if believed >= 0 else "(" + ", ".join(f"{b:.4g}" for b in belief) + ")"
            for theta in range(M):
                loop = augmented_loop(model, theta, lem.K[g], belief, L)
                X = stationary_covariance(loop, model.W, model.V) if loop.spectral_radius < 1.0 else None
                mean0, cov0 = np.zeros(d), None
                if believed >= 0 and believed != theta:
                    before = augmented_loop(model, believed, K_hot[believed], belief, L)
                    if before.spectral_radius < 1.0:
                        cov0 = stationary_covariance(before, model.W, model.V)
                for a in range(M):
                    if a == theta:
                        continue
                    ev = loop_evidence(
                        loop, model, theta, a, mean0=mean0,
                        cov0=np.zeros((d, d)) if cov0 is None else cov0,
                        steps=int(transient_steps) if cov0 is not None else 1, stationary=X,
                    )  # fmt: skip
                    has_transient = cov0 is not None
                    rows.append(
                        {
                            "r_s": rs,
                            "true_mode": theta,
                            "belief": label,
                            **{f"pi_{i}": float(belief[i]) for i in range(M)},
                            "believed": believed,
                            "alternative": a,
                            "spectral_radius": ev.spectral_radius,
                            "stable": ev.stable,
                            "decrease_rate": 1.0 - ev.spectral_radius**2 if ev.stable else np.nan,
                            "state_feedback_radius": float(lem.spectral_radius[g, theta]),
                            "true_margin": float(lem.true_margin[g, theta]),
                            "lemma1_margin": float(lem.margin[g, theta]),
                            "drift": ev.drift,
                            "llr_sd": ev.llr_sd,
                            "transient_steps": int(transient_steps),
                            "transient_evidence": float(ev.transient.sum()) if has_transient else np.nan,
                            "transient_first_drift": float(ev.transient[0]) if has_transient else np.nan,
                            "transient_last_drift": float(ev.transient[-1]) if has_transient else np.nan,
                        }
                    )
    return pd.DataFrame(rows)
