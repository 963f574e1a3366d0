"""Detectability pre-check: the expected evidence a switch produces, computed without simulation.

Right after a switch j → i the plant runs in mode i while the controller still acts on the
believed mode j (the belief-LQR at the one-hot belief e_j, i.e. mode j's LQR gain K_j), and the
whole observer bank keeps running. With steady-state observer gains L_l this closed loop is a
linear system driven by the noise. In docs/protocol.md's step order, with the augmented state

    z_k = (x_k, x̂^(0)_{k−1}, …, x̂^(M−1)_{k−1})          (dimension n(M + 1))

and u_{k−1} = −K_j x̂^(j)_{k−1}, every step is

    x̂⁻^(l) = (A_l E_l − B_l K_j E_j) z_k =: P_l z_k
    r^(l)_k = y_k − C_l x̂⁻^(l) = (C_i E_x − C_l P_l) z_k + v_k =: H_l z_k + v_k
    x̂^(l)_k = (P_l + L_l H_l) z_k + L_l v_k
    x_{k+1} = A_i x_k − B_i K_j x̂^(j)_k + w_k

so z_{k+1} = F z_k + G_w w_k + G_v v_k. The loop, its stationary covariance and the evidence
moments are computed once, in :mod:`dcgame.theory.loop` (``closed_loop``, ``loop_evidence``;
re-exported here); ``dcgame margin``'s output-feedback map calls the same functions, so its
spectral radii and drifts are these numbers. The detector's log-likelihood ratio of an alternative a
against the believed mode j,

    ℓ_k = log 𝓛_k(a) − log 𝓛_k(j) = c_a − c_j − ½ r^(a)ᵀ Σ_a⁻¹ r^(a) + ½ r^(j)ᵀ Σ_j⁻¹ r^(j),

is a quadratic form in the jointly Gaussian innovations; with their mean μ and covariance S,
E ℓ = c_a − c_j + tr(QS) + μᵀQμ and Var ℓ = 2 tr(QSQS) + 4 μᵀQSQμ (Q the block-diagonal
−½Σ_a⁻¹, +½Σ_j⁻¹). Σ_l is the detector's likelihood covariance, not the innovation covariance,
so E ℓ is not a Kullback–Leibler divergence and can have either sign.

- Where F is Schur stable, z has a stationary covariance X = F X Fᵀ + G_wΣ_wG_wᵀ + G_vΣ_vG_vᵀ
  (``scipy.linalg.solve_discrete_lyapunov``) and the **stationary drift** E ℓ follows exactly;
  CUSUM's expected delay is then ≈ h / drift.
- Where F is unstable there is no stationary drift: the report gives the growth rate (spectral
  radius of F) and the mean evidence accumulated from the state at the switch.
- In both cases the **transient** drift d_t, t = 0, 1, …, from the state at the switch (by default
  the stationary distribution of the pre-switch loop, plant j with controller j) is propagated
  exactly by the mean and covariance recursions, and its running sum is the mean accumulated
  evidence E Λ_t (the mean evidence of the paper's Theorem 1, per step and summed).
- With a = i ≠ j this is the detection side; with plant i = j (true and believed mode equal) and
  a ≠ j it is the false-alarm side (the drift is then negative when the detector works).

A switch is flagged **practically undetectable** when the mean evidence accumulated over the
dwell time (the steps until the next switch) stays below the evidence the detector needs, h —
the mean evidence path never reaches the threshold in the time available.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..controller import belief_gain
from ..errors import DcgameError
from ..model import SwitchedLinearModel
from ..observers import steady_state_kalman_gains
from ..theory.loop import (
    ClosedLoop,
    closed_loop,
    evidence_path,
    llr_moments,
    loop_evidence,
    stationary_covariance,
)

__all__ = [
    "UndetectableSwitchWarning",
    "DriftReport",
    "ClosedLoop",
    "closed_loop",
    "stationary_covariance",
    "llr_moments",
    "evidence_path",
    "bayes_evidence_needed",
    "detectability",
    "warn_undetectable",
]


class UndetectableSwitchWarning(UserWarning):
    """A switch whose mean evidence over its dwell time does not reach the detector's threshold."""


@dataclass(frozen=True)
class DriftReport:
    """Expected evidence of one (plant mode, believed mode, alternative) at one r_s.

    ``from_mode → to_mode`` is the switch (equal for the false-alarm side, where ``alternative``
    is the wrong mode whose evidence is measured). ``drift`` and ``llr_sd`` are the stationary
    mean and standard deviation of ℓ per step (NaN if the loop is unstable); ``transient`` (t,)
    the mean drift d_t from the state at the switch and ``evidence`` its running sum.
    """

    from_mode: int
    to_mode: int
    alternative: int
    r_s: float
    stable: bool
    spectral_radius: float
    drift: float
    llr_sd: float
    transient: np.ndarray
    evidence: np.ndarray
    h: float
    dwell: int
    expected_cusum_delay: float
    mean_evidence_time: int
    undetectable: bool

    def row(self) -> dict[str, float | int | bool | str]:
        """One flat table row (no arrays)."""
        return {
            "switch": f"{self.from_mode}->{self.to_mode}",
            "alternative": self.alternative,
            "r_s": self.r_s,
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "drift": self.drift,
            "llr_sd": self.llr_sd,
            "evidence_at_dwell": float(self.evidence[min(self.dwell, self.evidence.size) - 1]),
            "expected_cusum_delay": self.expected_cusum_delay,
            "mean_evidence_time": self.mean_evidence_time,
            "undetectable": self.undetectable,
        }


def bayes_evidence_needed(floor: float = 1e-12, threshold: float = 0.99, beta: float = 1.0) -> float:
    """Log-likelihood-ratio evidence the tempered Bayes detector needs after a switch (two modes).

    From the saturated log-odds log((1 − ε)/ε) of the old mode to log(c/(1 − c)) for the new one:
    (log((1 − ε)/ε) + log(c/(1 − c))) / β.
    """
    if not 0.0 < floor < 0.5 or not 0.0 < threshold < 1.0 or not beta > 0:
        raise DcgameError("bayes_evidence_needed: expected 0 < floor < 1/2, 0 < threshold < 1, beta > 0")
    return (np.log((1.0 - floor) / floor) + np.log(threshold / (1.0 - threshold))) / beta


def detectability(
    model: SwitchedLinearModel,
    r_s: Iterable[float],
    *,
    switches: Iterable[tuple[int, int]] | None = None,
    h: float | None = None,
    dwell: int = 200,
    horizon: int | None = None,
    observer_gains: np.ndarray | None = None,
    initial_state: np.ndarray | None = None,
) -> list[DriftReport]:
    """The pre-check for every switch j → i and every r_s (R = r_s I).

    Parameters
    ----------
    model : SwitchedLinearModel
    r_s : iterable of float
    switches : iterable of (j, i), optional
        Switches to check; default every ordered pair j ≠ i, plus every (j, j) — the false-alarm
        side, one report per alternative a ≠ j.
    h : float, optional
        Evidence the detector needs (CUSUM's h; for the tempered Bayes detector
        :func:`bayes_evidence_needed`). Default the paper detector's, ≈ 32.2.
    dwell : int
        Steps until the next switch (the paper's periodic H = 200).
    horizon : int, optional
        Length of the transient evidence path, default ``dwell``.
    observer_gains : array (M, n, p) or (T_c, M, n, p), optional
        Observer gains L_l (of a sequence, the last entry); default the steady-state Kalman gains.
    initial_state : array (n (M+1),), optional
        z at the switch (x, then every x̂^(l)); default the stationary pre-switch distribution
        (plant j, controller j; zero mean). Given, it is a deterministic state (zero covariance).

    Returns
    -------
    list of DriftReport
    """
    M = model.n_modes
    if M < 2:
        raise DcgameError("model: the detectability pre-check needs at least two modes")
    h = bayes_evidence_needed() if h is None else float(h)
    if not h > 0:
        raise DcgameError(f"h: expected a positive number, got {h}")
    if int(dwell) != dwell or dwell < 1:
        raise DcgameError(f"dwell: expected a positive integer, got {dwell}")
    steps = int(dwell if horizon is None else horizon)
    L = (
        steady_state_kalman_gains(model)
        if observer_gains is None
        else np.asarray(observer_gains, dtype=float)
    )
    L = L[-1] if L.ndim == 4 else L  # a gain sequence (T_c, M, n, p): its converged last entry
    want = (M, model.n_states, model.n_outputs)
    if L.shape != want:
        raise DcgameError(
            f"observer_gains: expected shape {want} or (T_c, {M}, {want[1]}, {want[2]}), got {L.shape}"
        )
    if switches is None:
        switches = [(j, i) for j in range(M) for i in range(M)]
    d = model.n_states * (M + 1)
    reports = []
    for rs in r_s:
        if not rs > 0:
            raise DcgameError(f"r_s: expected a positive number, got {rs}")
        R = rs * np.eye(model.n_inputs)[None]
        K = [belief_gain(np.eye(M)[j][None], model, R)[0][0] for j in range(M)]
        for j, i in switches:
            before = closed_loop(model, j, K[j], j, L)
            loop = closed_loop(model, i, K[j], j, L)
            if initial_state is not None:
                mean0, cov0 = np.asarray(initial_state, dtype=float), np.zeros((d, d))
            elif before.spectral_radius < 1.0:
                mean0, cov0 = np.zeros(d), stationary_covariance(before, model.W, model.V)
            else:
                raise DcgameError(f"switch {j}->{i}: the pre-switch loop is unstable; give initial_state")
            for a in [i] if i != j else [a for a in range(M) if a != j]:
                ev = loop_evidence(loop, model, a, j, mean0=mean0, cov0=cov0, steps=steps)
                stable, drift, sd, transient = ev.stable, ev.drift, ev.llr_sd, ev.transient
                evidence = np.cumsum(transient)
                reached = np.flatnonzero(evidence >= h)
                at_dwell = evidence[min(int(dwell), steps) - 1]
                reports.append(
                    DriftReport(
                        from_mode=j,
                        to_mode=i,
                        alternative=a,
                        r_s=float(rs),
                        stable=stable,
                        spectral_radius=loop.spectral_radius,
                        drift=drift,
                        llr_sd=sd,
                        transient=transient,
                        evidence=evidence,
                        h=h,
                        dwell=int(dwell),
                        expected_cusum_delay=h / drift if stable and drift > 0 else np.nan,
                        mean_evidence_time=int(reached[0]) if reached.size else -1,
                        undetectable=bool(i != j and not at_dwell >= h),
                    )  # fmt: skip
                )
    return reports


def warn_undetectable(reports: Iterable[DriftReport]) -> list[DriftReport]:
    """Warn (:class:`UndetectableSwitchWarning`) once per practically undetectable switch; return them."""
    flagged = [r for r in reports if r.undetectable]
    for r in flagged:
        warnings.warn(
            f"switch {r.from_mode}->{r.to_mode} at r_s={r.r_s:g}: mean evidence over {r.dwell} steps is "
            f"{r.evidence[min(r.dwell, r.evidence.size) - 1]:.3g} < h = {r.h:.3g}; practically undetectable",
            UndetectableSwitchWarning,
            stacklevel=2,
        )
    return flagged
