"""Detector rule component: the tempered Bayesian update (paper eq. temp_bayes_general), in log space.

    log 𝓛_k(i) = log N(r^(i)_k; 0, Σ_i),   π⁻ = π_{k−1} Π (optional IMM prediction),
    log w_i = log max(π⁻_i, ε) + β log 𝓛_k(i);  normalise; clip at ε; renormalise.

The numpy reference is :func:`dcgame.detector.tempered_update` and friends; the compiled form below
does exactly the same operations per lane. State: π is the driver's; the component carries β
(one float per trajectory, read-only) and nothing else.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from ..detector import DetectorConfig, GaussianLikelihood, initial_belief, predict_belief, tempered_update
from .kinds import DetectorRule, RunInfo, Setup

__all__ = ["TemperedBayes", "gaussian_loglik_lanes"]


def gaussian_loglik_lanes(r, whitener, log_norm, loglik):
    """log N(r^(i); 0, Σ_i) per mode and lane into loglik (M, L), by the whitener L_i⁻¹."""
    M = whitener.shape[0]
    p = whitener.shape[1]
    for i in range(M):
        sq2 = _vfill(0.0)  # noqa: F821
        for a in range(p):
            sv = _vfill(0.0)  # noqa: F821
            for j in range(p):
                sv = _vaddcm(sv, whitener[i, a, j], _ld(r, i, j))  # noqa: F821
            sq2 = _vaddmul(sq2, sv, sv)  # noqa: F821
        _st1(loglik, i, _vcsubhalf(log_norm[i], sq2))  # noqa: F821


def tempered_update_lanes(belief, loglik, beta, floor, transition, use_transition, prior, logw, acc, qq, s2):
    """π_k (M, L) in place from π_{k−1}: optional prediction π⁻ = πΠ, then the floored, tempered
    update in log space with β (L,)."""
    M = belief.shape[0]
    Lq = belief.shape[1]
    for i in range(M):
        if use_transition:
            for q in range(Lq):
                acc[q] = 0.0
            for j in range(M):
                c = transition[j, i]
                for q in range(Lq):
                    acc[q] += belief[j, q] * c
            for q in range(Lq):
                prior[i, q] = acc[q]
        else:
            for q in range(Lq):
                prior[i, q] = belief[i, q]
    for q in range(Lq):
        acc[q] = -np.inf
    for i in range(M):
        for q in range(Lq):
            val = np.log(max(prior[i, q], floor)) + beta[q] * loglik[i, q]
            logw[i, q] = val
            acc[q] = val if val > acc[q] else acc[q]
    for q in range(Lq):
        qq[q] = 0.0
    for i in range(M):
        for q in range(Lq):
            e = np.exp(logw[i, q] - acc[q])
            belief[i, q] = e
            qq[q] += e
    for q in range(Lq):
        s2[q] = 0.0
    for i in range(M):
        for q in range(Lq):
            bq = max(belief[i, q] / qq[q], floor)
            belief[i, q] = bq
            s2[q] += bq
    for i in range(M):
        for q in range(Lq):
            belief[i, q] /= s2[q]


def tempered_bayes_workspace(const):
    """Scratch: π⁻ and log w (M, L), and three lane vectors."""
    M = const[0].shape[0]
    return (np.empty((M, LANES)), np.empty((M, LANES)), np.empty(LANES), np.empty(LANES), np.empty(LANES))  # noqa: F821


def tempered_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Compiled detector: log-likelihoods, then the tempered update with β = fs[0]."""
    whitener, log_norm, transition, floor, use_transition = const
    prior, logw, acc, qq, s2 = ws
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    tempered_update_lanes(belief, loglik, fs[0], floor, transition, use_transition, prior, logw, acc, qq, s2)


@dataclasses.dataclass(frozen=True, eq=False)
class TemperedBayes(DetectorRule):
    """Tempered Bayes on Gaussian innovation likelihoods with covariance ``model.likelihood_cov``.

    Parameters
    ----------
    floor : float
        ε, the probability floor, in [0, 1/M). Paper preset: 1e-12.
    initial_weight : float
        π_{−1}: uniform, then the initial true mode's entry set to this and renormalised (0.6).
    transition : array (M, M), optional
        IMM transition prior Π (rows *from*); ``None`` for the paper's detector.
    beta_policy : BetaPolicy, optional
        A Python context-dependent β (:class:`dcgame.detector.BetaPolicy`); numpy path only.
    """

    name: ClassVar[str] = "tempered_bayes"
    compiled_step = tempered_bayes_step
    compiled_workspace = tempered_bayes_workspace
    compiled_functions = (gaussian_loglik_lanes, tempered_update_lanes)

    floor: float = 1e-12
    initial_weight: float = 0.6
    transition: np.ndarray | None = None
    beta_policy: Any = None

    @classmethod
    def from_config(cls, config: DetectorConfig, beta_policy: Any = None) -> TemperedBayes:
        """The rule a :class:`~dcgame.detector.DetectorConfig` describes (its threshold belongs
        to the delay metric)."""
        return cls(
            floor=config.floor, initial_weight=config.initial_weight, transition=config.transition,
            beta_policy=beta_policy,
        )  # fmt: skip

    def config(self) -> DetectorConfig:
        return DetectorConfig(
            floor=self.floor, initial_weight=self.initial_weight, transition=self.transition
        )

    def validate(self, model: Any) -> None:
        self.config().validate(model.n_modes)

    def initial_belief(self, initial_modes: np.ndarray, n_modes: int) -> np.ndarray:
        return initial_belief(initial_modes, n_modes, self.config())

    def setup(self, model: Any, run: RunInfo) -> Setup:
        likelihood = GaussianLikelihood(model.likelihood_cov)
        M = model.n_modes
        transition = (
            np.eye(M) if self.transition is None else np.ascontiguousarray(self.transition, dtype=float)
        )
        f64 = np.ascontiguousarray
        const = (f64(likelihood.whitener), f64(likelihood.log_norm), transition, float(self.floor),
                 self.transition is not None)  # fmt: skip
        return Setup(const=const, fstate=np.asarray(run.beta, dtype=float)[:, None],
                     data={"likelihood": likelihood, "beta": np.asarray(run.beta, dtype=float)})  # fmt: skip

    def reference_state(self, setup: Setup) -> Any:
        N = len(setup.data["beta"])
        return {
            "policy": self.beta_policy.initial_state(N) if self.beta_policy is not None else None,
            "beta": None,
        }

    def reference_step(self, k, setup, state, innovation, modes, belief):
        """π_k (N, M) and log 𝓛_k (N, M) from innovations (N, M, p) and π_{k−1} (N, M) (the true
        modes θ_k (N,) are not used)."""
        loglik = setup.data["likelihood"](innovation)
        prior = predict_belief(belief, self.transition)
        beta = setup.data["beta"]
        if self.beta_policy is not None:
            beta, state["policy"] = self.beta_policy(k, beta, prior, loglik, state["policy"])
            state["beta"] = beta
        return tempered_update(prior, loglik, beta, self.floor), loglik, state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {}
