"""The Nash conditions (eq. def_br) made checkable: Proposition 1, detector and controller best responses.

- **Proposition 1** (``prop:asym_belief``): with z_k = log(π_{k,0}/π_{k,1}) and
  Λ_k = Σ_t log(𝓛_t(0)/𝓛_t(1)) (eq. acc_log_likelihood), the tempered update gives
  z_k = z_0 + βΛ_k exactly, as long as the probability floor ε never acts. :func:`log_odds_identity`
  checks this on engine traces (``simulate(..., traces=True)``), reports where the floor acts and
  re-anchors the identity after each floored step. For M > 2 the same identity holds for every
  log-ratio log(π_0/π_i) with Λ^(i)_k = Σ_t log(𝓛_t(0)/𝓛_t(i)); with a varying β_k (a
  :class:`~dcgame.detector.BetaPolicy`), βΛ_k becomes Σ_t β_t ℓ_t.
- **Detector best response**: for a fixed controller the detector's stage problem
  (eq. stagewise_detector) min_{π∈Δ} KL(π‖π_{k-1}) − βΣ_iπ_i log𝓛_k(i) is solved by the tempered
  update (eq. temp_bayes_general). :func:`minimise_stagewise` solves it numerically (scipy, softmax
  parametrisation) as an independent check. Since KL(π‖π_{k-1}) − βΣπ_i log𝓛(i) + log Z_k =
  KL(π‖π*_k) with π*_k the tempered posterior, the detector cost along a trajectory
  (eq. def_det_prob, truncated at T) is J_D = Σ_k KL(π_k‖π*_k) ≥ 0, zero for the unfloored update.
- **Controller best response**: for a fixed belief the subjective LQR problem (eq. def_LQR_av) is
  solved by K(π); the cost of any stabilising gain K' is x̄ᵀP_{K'}x̄ with P_{K'} the solution of the
  Lyapunov equation P = Q̄ + K'ᵀRK' + (Ā − B̄K')ᵀP(Ā − B̄K'), and P_{K'} ⪰ P_{K(π)}.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.linalg
import scipy.optimize
import scipy.special

from ..controller import averaged_model, belief_gain
from ..detector import tempered_update
from ..errors import DcgameError
from ..linalg import symmetrise
from ..model import SwitchedLinearModel

__all__ = [
    "LogOddsDiagnostic",
    "log_odds_identity",
    "log_odds_table",
    "stagewise_objective",
    "log_partition",
    "detector_best_response",
    "minimise_stagewise",
    "detector_stage_costs",
    "subjective_cost_matrix",
    "controller_perturbation_check",
    "closed_loop_objectives",
    "grid_best_response",
    "refine_best_response",
]


# --------------------------------------------------------------------------- Proposition 1


@dataclass(frozen=True)
class LogOddsDiagnostic:
    """Proposition 1 on N traces of length T, for the M − 1 log-ratios log(π_0/π_i), i ≥ 1.

    Attributes
    ----------
    z : (N, T, M-1)
        z_k = log π_{k,0} − log π_{k,i}.
    z_initial : (N, M-1)
        z of the belief entering step 0 (the paper's z_0).
    predicted : (N, T, M-1)
        z_initial + Σ_{t≤k} β_t ℓ_t, the identity anchored at the start.
    floor_active : (N, T) bool
        Whether the floor changed step k (an entry of the unclipped posterior fell below ε).
    residual : (N, T, M-1)
        |z_k − predicted_k|; meaningful only before the first floored step.
    segment_residual : (N, T, M-1)
        |z_k − (z_{k0} + Σ_{k0<t≤k} β_tℓ_t)| with k0 the last floored step before k (or the
        start): the identity on every floor-free stretch; NaN on floored steps.
    """

    z: np.ndarray
    z_initial: np.ndarray
    predicted: np.ndarray
    floor_active: np.ndarray
    residual: np.ndarray
    segment_residual: np.ndarray

    @property
    def first_floor_step(self) -> np.ndarray:
        """First k at which the floor acted, −1 if never, (N,)."""
        any_active = self.floor_active.any(axis=1)
        return np.where(any_active, np.argmax(self.floor_active, axis=1), -1)

    @property
    def max_residual_before_floor(self) -> np.ndarray:
        """max_k |z_k − z_0 − βΛ_k| over the steps before the first floored one, (N,)."""
        T = self.z.shape[1]
        first = self.first_floor_step
        end = np.where(first < 0, T, first)
        mask = np.arange(T)[None, :] < end[:, None]
        res = np.where(mask[..., None], self.residual, 0.0)
        return res.max(axis=(1, 2))


def log_odds_identity(
    belief: np.ndarray,
    loglik: np.ndarray,
    beta: np.ndarray | float,
    initial: np.ndarray,
    floor: float,
) -> LogOddsDiagnostic:
    """Check z_k = z_0 + βΛ_k (Proposition 1) on belief and log-likelihood traces.

    Parameters
    ----------
    belief : array (N, T, M)
        π_k after the update of step k (``traces["belief"]``).
    loglik : array (N, T, M)
        log 𝓛_k(i) (``traces["loglik"]``).
    beta : float, array (N,) or array (N, T)
        β of each trajectory, or β_k per step (``traces["beta"]`` with a policy).
    initial : array (N, M) or (M,)
        The belief entering step 0 (:func:`~dcgame.detector.initial_belief`).
    floor : float
        The detector's ε.

    Notes
    -----
    Valid for the paper's detector (no transition prior): a prediction π⁻ = πΠ between steps
    breaks the identity by design.
    """
    belief = np.asarray(belief, dtype=float)
    loglik = np.asarray(loglik, dtype=float)
    if belief.ndim != 3 or loglik.shape != belief.shape or belief.shape[2] < 2:
        raise DcgameError(
            f"belief, loglik: expected equal shapes (N, T, M >= 2), got {belief.shape}, {loglik.shape}"
        )
    N, T, M = belief.shape
    beta = np.asarray(beta, dtype=float)
    beta_t = np.broadcast_to(beta[:, None] if beta.ndim == 1 else beta, (N, T))
    initial = np.broadcast_to(np.asarray(initial, dtype=float), (N, M))
    log_b = np.log(belief)
    z = log_b[..., :1] - log_b[..., 1:]
    z_initial = np.log(initial[:, :1]) - np.log(initial[:, 1:])
    ell = loglik[..., :1] - loglik[..., 1:]
    increments = beta_t[..., None] * ell
    predicted = z_initial[:, None] + np.cumsum(increments, axis=1)

    prior = np.concatenate([initial[:, None], belief[:, :-1]], axis=1)
    with np.errstate(divide="ignore"):
        log_w = np.log(np.maximum(prior, floor)) + beta_t[..., None] * loglik
    unclipped = np.exp(log_w - scipy.special.logsumexp(log_w, axis=-1, keepdims=True))
    floor_active = np.any(unclipped < floor, axis=-1) | np.any(prior < floor, axis=-1)

    # Segment identity: z_k − z_{k0} = Σ_{k0<t≤k} β_tℓ_t, k0 = last floored step (or start).
    segment = np.empty_like(z)
    anchor_z = z_initial.copy()
    running = np.zeros_like(z_initial)
    for k in range(T):
        running = running + increments[:, k]
        segment[:, k] = np.abs(z[:, k] - (anchor_z + running))
        reset = floor_active[:, k]
        anchor_z = np.where(reset[:, None], z[:, k], anchor_z)
        running = np.where(reset[:, None], 0.0, running)
    segment[floor_active] = np.nan
    return LogOddsDiagnostic(
        z=z,
        z_initial=z_initial,
        predicted=predicted,
        floor_active=floor_active,
        residual=np.abs(z - predicted),
        segment_residual=segment,
    )


def log_odds_table(diagnostic: LogOddsDiagnostic, labels: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per trajectory: first floored step, floored steps, max residuals (before floor / per segment)."""
    seg = diagnostic.segment_residual
    table = pd.DataFrame(
        {
            "first_floor_step": diagnostic.first_floor_step,
            "floor_active_steps": diagnostic.floor_active.sum(axis=1),
            "max_residual_before_floor": diagnostic.max_residual_before_floor,
            "max_segment_residual": np.nanmax(np.where(np.isnan(seg), -np.inf, seg), axis=(1, 2)),
            "max_abs_z": np.abs(diagnostic.z).max(axis=(1, 2)),
        }
    )
    if labels is not None:
        table = pd.concat([labels.reset_index(drop=True), table], axis=1)
    return table


# --------------------------------------------------------------------------- detector best response


def stagewise_objective(
    pi: np.ndarray, prior: np.ndarray, loglik: np.ndarray, beta: float | np.ndarray
) -> np.ndarray:
    """KL(π‖π_{k-1}) − βΣ_iπ_i log𝓛_k(i) (eq. stagewise_detector), over the last axis.

    0·log 0 is taken as 0; π_i > 0 with π_{k-1,i} = 0 gives +inf.
    """
    pi, prior, loglik = (np.asarray(a, dtype=float) for a in (pi, prior, loglik))
    beta = np.asarray(beta, dtype=float)[..., None]
    kl = np.sum(scipy.special.rel_entr(pi, prior), axis=-1)
    return kl - np.sum(pi * beta * loglik, axis=-1)


def log_partition(prior: np.ndarray, loglik: np.ndarray, beta: float | np.ndarray) -> np.ndarray:
    """log Z_k = log Σ_i π_{k-1,i}𝓛_k(i)^β (eq. def_det_prob), stably."""
    beta = np.asarray(beta, dtype=float)[..., None]
    with np.errstate(divide="ignore"):
        return scipy.special.logsumexp(np.log(prior) + beta * np.asarray(loglik, float), axis=-1)


def detector_best_response(prior: np.ndarray, loglik: np.ndarray, beta: float | np.ndarray) -> np.ndarray:
    """The minimiser of eq. stagewise_detector: the unfloored tempered update (eq. temp_bayes_general)."""
    prior = np.atleast_2d(prior)
    return tempered_update(prior, np.atleast_2d(loglik), np.broadcast_to(beta, prior.shape[:1]), 0.0)


def minimise_stagewise(
    prior: np.ndarray, loglik: np.ndarray, beta: float, *, polish: bool = True
) -> np.ndarray:
    """Numerically minimise eq. stagewise_detector over the simplex (an independent check).

    scipy's SLSQP on π itself, with the constraint Σπ_i = 1, bounds 0 ≤ π_i ≤ 1, the analytic
    gradient log π_i − log π_{k-1,i} + 1 − β log𝓛(i), started from π = π_{k-1}. Near the optimum the
    objective is flat to rounding (δf ~ δπ²), so SLSQP stops at δπ ~ 1e-8; the result is then
    polished by Newton's method on the KKT system (log π_i − log π_{k-1,i} − β log𝓛(i) + λ = 0,
    Σπ_i = 1) in (log π, λ), started from the SLSQP point. The entropy term makes the optimum
    interior, so no bound is active there. The closed form is not used.

    Parameters
    ----------
    prior, loglik : arrays (M,)
    beta : float
    polish : bool
        False returns SLSQP's point as it is (agreement ~1e-6 to 1e-8).
    """
    prior = np.asarray(prior, dtype=float)
    loglik = np.asarray(loglik, dtype=float)
    support = prior > 0
    c = np.log(prior[support]) + beta * loglik[support]
    tiny = 1e-300

    def fun(pi: np.ndarray) -> float:
        return float(np.sum(scipy.special.xlogy(pi, pi)) - pi @ c)

    def jac(pi: np.ndarray) -> np.ndarray:
        return np.log(np.maximum(pi, tiny)) + 1.0 - c

    result = scipy.optimize.minimize(
        fun,
        prior[support],
        jac=jac,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * int(support.sum()),
        constraints=[{"type": "eq", "fun": lambda pi: np.sum(pi) - 1.0, "jac": lambda pi: np.ones_like(pi)}],
        options={"ftol": 1e-16, "maxiter": 1000},
    )
    pi = np.clip(result.x, 0.0, 1.0)
    pi /= pi.sum()
    if polish:
        y = np.log(np.maximum(pi, tiny))
        lam = 0.0
        n_sup = y.size
        for _ in range(100):
            F = np.concatenate([y - c + lam, [np.sum(np.exp(y)) - 1.0]])
            Jm = np.zeros((n_sup + 1, n_sup + 1))
            Jm[:n_sup, :n_sup] = np.eye(n_sup)
            Jm[:n_sup, n_sup] = 1.0
            Jm[n_sup, :n_sup] = np.exp(y)
            delta = np.linalg.solve(Jm, F)
            y, lam = y - delta[:n_sup], lam - delta[n_sup]
            if np.max(np.abs(delta)) <= 1e-14 * max(1.0, float(np.max(np.abs(y)))):
                break
        pi = np.exp(y)
    out = np.zeros_like(prior)
    out[support] = pi
    return out


def detector_stage_costs(
    belief: np.ndarray, loglik: np.ndarray, beta: np.ndarray | float, initial: np.ndarray
) -> np.ndarray:
    """ℓ_D(π_k, π_{k-1}) + log Z_k per step (eq. def_det_prob), (N, T); J_D is its sum over k.

    Equals KL(π_k‖π*_k) ≥ 0 with π*_k the tempered update of π_{k-1}: zero for the exact best
    response, positive where the floor acted or the belief came from another detector.

    Parameters
    ----------
    belief, loglik : arrays (N, T, M)
    beta : float, (N,) or (N, T)
        The β of the *objective* (which need not be the β that produced ``belief``).
    initial : array (N, M) or (M,)
    """
    belief = np.asarray(belief, dtype=float)
    N, T, M = belief.shape
    beta = np.asarray(beta, dtype=float)
    beta_t = np.broadcast_to(beta[:, None] if beta.ndim == 1 else beta, (N, T))
    prior = np.concatenate([np.broadcast_to(initial, (N, M))[:, None], belief[:, :-1]], axis=1)
    return stagewise_objective(belief, prior, loglik, beta_t) + log_partition(prior, loglik, beta_t)


# --------------------------------------------------------------------------- controller best response


def subjective_cost_matrix(
    K: np.ndarray, A_bar: np.ndarray, B_bar: np.ndarray, Q_bar: np.ndarray, R: np.ndarray
) -> np.ndarray | None:
    """P_K with x̄ᵀP_Kx̄ = Σ_t x̄_tᵀQ̄x̄_t + u_tᵀRu_t under u = −Kx̄ (eq. def_LQR_av), or None.

    Solves the Lyapunov (Stein) equation P = Q̄ + KᵀRK + A_Kᵀ P A_K, A_K = Ā − B̄K, with scipy;
    returns None if A_K is not Schur stable (infinite cost).
    """
    A_K = A_bar - B_bar @ K
    if np.max(np.abs(np.linalg.eigvals(A_K))) >= 1.0:
        return None
    return symmetrise(scipy.linalg.solve_discrete_lyapunov(A_K.T, Q_bar + K.T @ R @ K))


def controller_perturbation_check(
    model: SwitchedLinearModel,
    belief: np.ndarray,
    r_s: float,
    *,
    n_perturbations: int,
    scale: float,
    rng: np.random.Generator,
    x: np.ndarray | None = None,
) -> pd.DataFrame:
    """Is K(π) the subjective-LQR best response? Compare its cost with K(π) + δ for random δ.

    Parameters
    ----------
    model : SwitchedLinearModel
    belief : array (M,)
    r_s : float
        R = r_s·I.
    n_perturbations : int
    scale : float
        δ has i.i.d. N(0, 1) entries scaled to ‖δ‖_F = scale·‖K(π)‖_F.
    rng : numpy.random.Generator
    x : array (n,), optional
        Initial state of the subjective problem; default the model's x_0.

    Returns
    -------
    DataFrame
        One row per δ: delta_fro, stable, cost (x̄ᵀP_{K+δ}x̄), cost_K (x̄ᵀP_Kx̄), cost_gap,
        min_eig_gap = λ_min(P_{K+δ} − P_K) (≥ 0 up to rounding if K is optimal).
    """
    belief = np.asarray(belief, dtype=float)[None]
    R = r_s * np.eye(model.n_inputs)
    K, _ = belief_gain(belief, model, R[None])
    A_bar, B_bar, Q_bar = (a[0] for a in averaged_model(belief, model))
    K = K[0]
    x = model.x0 if x is None else np.asarray(x, dtype=float)
    P_K = subjective_cost_matrix(K, A_bar, B_bar, Q_bar, R)
    if P_K is None:
        raise DcgameError("belief: K(pi) does not stabilise the averaged model")
    cost_K = float(x @ P_K @ x)
    rows = []
    for _ in range(n_perturbations):
        delta = rng.standard_normal(K.shape)
        delta *= scale * np.linalg.norm(K) / np.linalg.norm(delta)
        P_d = subjective_cost_matrix(K + delta, A_bar, B_bar, Q_bar, R)
        stable = P_d is not None
        rows.append(
            {
                "delta_fro": float(np.linalg.norm(delta)),
                "stable": stable,
                "cost": float(x @ P_d @ x) if stable else np.inf,
                "cost_K": cost_K,
                "cost_gap": float(x @ P_d @ x) - cost_K if stable else np.inf,
                "min_eig_gap": float(np.linalg.eigvalsh(P_d - P_K)[0]) if stable else np.inf,
            }
        )
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- closed-loop objectives


def closed_loop_objectives(
    model: SwitchedLinearModel,
    batch,
    result,
    *,
    detector,
    beta_objective: float,
    R_objective: np.ndarray,
) -> pd.DataFrame:
    """The paper's own objectives on closed-loop engine trajectories, one row per trajectory.

    - J_C = Σ_k x_kᵀQ_{θ_k}x_k + u_kᵀR u_k (eq. def_JC_general, truncated at T) on the switching
      plant, with the *objective's* R (``R_objective``), whatever weight designed the gain.
    - J_D = Σ_k ℓ_D(π_k, π_{k-1}) + log Z_k (eq. def_det_prob, truncated at T) with the
      objective's β (``beta_objective``) = Σ_k KL(π_k‖π*_k) (:func:`detector_stage_costs`),
      evaluated on the data the closed loop produced under the detector that actually ran:
      the belief's effect on future data (through u = −K(π)x̂) is in the trajectory.
    - J_total = Σ_k‖x_k‖² (eq. J_total_empirical).

    Diverged trajectories get NaN.

    Parameters
    ----------
    model : SwitchedLinearModel
    batch : TrajectoryBatch
    result : SimulationResult
        With traces.
    detector : DetectorConfig
        For the initial belief.
    beta_objective : float
    R_objective : array (m, m)
    """
    from ..detector import initial_belief

    tr = result.traces
    if tr is None:
        raise DcgameError("result: expected traces (simulate(..., traces=True))")
    x, u, modes = tr["state"], tr["input"], tr["mode"]
    Q = model.Q[modes]  # (N, T, n, n)
    J_C = np.einsum("nti,ntij,ntj->n", x, Q, x) + np.einsum("nti,ij,ntj->n", u, R_objective, u)
    init = initial_belief(batch.initial_modes(), model.n_modes, detector)
    with np.errstate(divide="ignore", invalid="ignore"):
        J_D = detector_stage_costs(tr["belief"], tr["loglik"], beta_objective, init).sum(axis=1)
    J_total = np.einsum("nti,nti->n", x, x)
    bad = result.diverged
    return pd.DataFrame(
        {
            "J_C": np.where(bad, np.nan, J_C),
            "J_D": np.where(bad, np.nan, J_D),
            "J_total_trace": np.where(bad, np.nan, J_total),
        }
    )


def grid_best_response(values: pd.Series, *, tol: float = 0.0) -> dict:
    """argmin of a cost over a 1-D grid (index = the choice), with the grid-edge flag.

    Returns ``best`` (the argmin), ``cost``, ``at_edge`` (the argmin is the first or last grid
    point, so the true best response may lie outside the grid) and ``ties`` (all choices within
    ``tol`` of the minimum).
    """
    values = values.sort_index()
    finite = values[np.isfinite(values.to_numpy(dtype=float))]
    if finite.empty:
        return {"best": np.nan, "cost": np.nan, "at_edge": False, "ties": []}
    best = finite.idxmin()
    ties = list(finite.index[finite <= finite.min() + tol])
    edge = best in (values.index[0], values.index[-1]) and len(values) > 1
    return {"best": best, "cost": float(finite.min()), "at_edge": bool(edge), "ties": ties}


def refine_best_response(
    cost, lower: float, upper: float, *, points: int = 11, levels: int = 2, log_scale: bool = True
) -> tuple[float, float, int, bool]:
    """Minimise a scalar closed-loop cost over [lower, upper] by a zooming grid search.

    Closed-loop costs are not smooth in the design (a detection that happens one step earlier
    changes the whole remaining trajectory), so a local optimiser can stop in a side basin. The
    search evaluates ``points`` values evenly spaced (on log scale by default), then ``levels``
    times a grid of ``points`` between the neighbours of the best value so far. ``cost(value)``
    must be deterministic (common random numbers).

    Returns
    -------
    best, best_cost, evaluations, at_bound
        ``at_bound``: the optimum is ``lower`` or ``upper`` (a grid-edge optimum; the best
        response may lie outside the interval).
    """
    if log_scale and not (0 < lower < upper):
        raise DcgameError(f"bounds: expected 0 < lower < upper, got {lower}, {upper}")
    if not log_scale and not lower < upper:
        raise DcgameError(f"bounds: expected lower < upper, got {lower}, {upper}")
    if int(points) != points or points < 3 or int(levels) != levels or levels < 0:
        raise DcgameError(f"points, levels: expected integers >= 3 and >= 0, got {points}, {levels}")
    space = np.geomspace if log_scale else np.linspace
    seen: dict[float, float] = {}

    def evaluate(values: np.ndarray) -> None:
        for v in values:
            if float(v) not in seen:
                seen[float(v)] = float(cost(float(v)))

    grid = space(lower, upper, int(points))
    evaluate(grid)
    for _ in range(int(levels)):
        xs = np.array(sorted(seen))
        k = int(np.argmin([seen[x] for x in xs]))
        lo, hi = xs[max(k - 1, 0)], xs[min(k + 1, len(xs) - 1)]
        evaluate(space(lo, hi, int(points)))
    best = min(seen, key=seen.get)
    return best, seen[best], len(seen), bool(best in (lower, upper) or np.isclose(best, [lower, upper]).any())
