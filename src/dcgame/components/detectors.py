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
from ..errors import DcgameError
from ..policies import EntropyBeta, WeakEvidenceBeta
from .kinds import DetectorRule, RunInfo, Setup

__all__ = [
    "TemperedBayes",
    "WeakEvidenceBayes",
    "EntropyBayes",
    "gaussian_loglik_lanes",
    "tempered_update_lanes",
]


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


def predict_lanes(belief, transition, use_transition, prior, acc):
    """π⁻ = π_{k−1}Π (or π_{k−1} without a transition prior) into prior (M, L)."""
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


def tempered_posterior_lanes(prior, loglik, beta, floor, belief, logw, acc, qq, s2):
    """π_k into belief (M, L): the floored, tempered update of π⁻ in log space with β (L,)."""
    M = belief.shape[0]
    Lq = belief.shape[1]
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


def tempered_update_lanes(belief, loglik, beta, floor, transition, use_transition, prior, logw, acc, qq, s2):
    """π_k (M, L) in place from π_{k−1}: optional prediction π⁻ = πΠ, then the floored, tempered
    update in log space with β (L,)."""
    predict_lanes(belief, transition, use_transition, prior, acc)
    tempered_posterior_lanes(prior, loglik, beta, floor, belief, logw, acc, qq, s2)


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
    reads_beta: ClassVar[bool] = True  # 𝓛^β (its subclasses, weak_evidence and entropy, too)
    compiled_step = tempered_bayes_step
    compiled_workspace = tempered_bayes_workspace
    compiled_functions = (
        gaussian_loglik_lanes,
        predict_lanes,
        tempered_posterior_lanes,
        tempered_update_lanes,
    )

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

    def policy(self) -> Any:
        """The context-dependent β of the numpy reference, or ``None`` for a fixed β."""
        return self.beta_policy

    def reference_state(self, setup: Setup) -> Any:
        N, policy = len(setup.data["beta"]), self.policy()
        initial = policy.initial_state(N) if policy is not None else None
        return {"policy": initial, "beta": None, "records_beta": policy is not None}

    def reference_step(self, k, setup, state, innovation, modes, belief):
        """π_k (N, M) and log 𝓛_k (N, M) from innovations (N, M, p) and π_{k−1} (N, M) (the true
        modes θ_k (N,) are not used)."""
        loglik = setup.data["likelihood"](innovation)
        prior = predict_belief(belief, self.transition)
        beta, policy = setup.data["beta"], self.policy()
        if policy is not None:
            beta, state["policy"] = policy(k, beta, prior, loglik, state["policy"])
            state["beta"] = beta
        return tempered_update(prior, loglik, beta, self.floor), loglik, state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {}


# --- context-dependent β (dcgame.policies), compiled -------------------------------------------


def weak_evidence_workspace(const):
    """Scratch: the tempered rule's, plus β_k (L,)."""
    M = const[0].shape[0]
    return (np.empty((M, LANES)), np.empty((M, LANES)), np.empty(LANES), np.empty(LANES), np.empty(LANES),  # noqa: F821
            np.empty(LANES))  # noqa: F821  # fmt: skip


def weak_evidence_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Compiled :class:`~dcgame.policies.WeakEvidenceBeta`: β_k = base·boost while the mean
    log-likelihood spread of the last ``window`` steps (ring buffer fs[1:]) is below ``level``."""
    whitener, log_norm, transition, floor, use_transition, window, level, boost = const
    prior, logw, acc, qq, s2, beta = ws
    M = belief.shape[0]
    Lq = belief.shape[1]
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    predict_lanes(belief, transition, use_transition, prior, acc)
    filled = min(k, window)
    for q in range(Lq):
        base = fs[0, q]
        if filled == 0:
            beta[q] = base
        else:
            s = 0.0
            for j in range(filled):
                s += fs[1 + j, q]
            beta[q] = base * boost if s / filled < level else base
    slot = 1 + k % window
    for q in range(Lq):
        big = loglik[0, q]
        small = loglik[0, q]
        for i in range(1, M):
            big = max(big, loglik[i, q])
            small = min(small, loglik[i, q])
        fs[slot, q] = big - small
    tempered_posterior_lanes(prior, loglik, beta, floor, belief, logw, acc, qq, s2)


@dataclasses.dataclass(frozen=True, eq=False)
class WeakEvidenceBayes(TemperedBayes):
    """Tempered Bayes with β_k raised while evidence is weak (:class:`~dcgame.policies.WeakEvidenceBeta`).

    Parameters
    ----------
    window, level, boost
        As for :class:`~dcgame.policies.WeakEvidenceBeta` (20, 1.0, 6.0).
    """

    name: ClassVar[str] = "weak_evidence"
    compiled_step = weak_evidence_step
    compiled_workspace = weak_evidence_workspace

    window: int = 20
    level: float = 1.0
    boost: float = 6.0

    def policy(self) -> WeakEvidenceBeta:
        return WeakEvidenceBeta(window=self.window, level=self.level, boost=self.boost)

    def validate(self, model: Any) -> None:
        super().validate(model)
        _checked_policy(self)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        setup = super().setup(model, run)
        setup.const = (*setup.const, int(self.window), float(self.level), float(self.boost))
        setup.fstate = np.concatenate(
            [setup.fstate, np.zeros((run.n_trajectories, int(self.window)))], axis=1
        )
        return setup


def entropy_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Compiled :class:`~dcgame.policies.EntropyBeta`: β_k = base·(boost − (boost − 1)·H(π⁻)/log M)."""
    whitener, log_norm, transition, floor, use_transition, boost = const
    prior, logw, acc, qq, s2, beta = ws
    M = belief.shape[0]
    Lq = belief.shape[1]
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    predict_lanes(belief, transition, use_transition, prior, acc)
    for q in range(Lq):
        s = 0.0
        for i in range(M):
            pi = prior[i, q]
            if pi > 0.0:
                s += pi * np.log(pi)
        fraction = min(max(-s / np.log(M), 0.0), 1.0)
        beta[q] = fs[0, q] * (boost - (boost - 1.0) * fraction)
    tempered_posterior_lanes(prior, loglik, beta, floor, belief, logw, acc, qq, s2)


@dataclasses.dataclass(frozen=True, eq=False)
class EntropyBayes(TemperedBayes):
    """Tempered Bayes, β_k high when the prior belief is confident (:class:`~dcgame.policies.EntropyBeta`).

    Parameters
    ----------
    boost : float
        As for :class:`~dcgame.policies.EntropyBeta` (6.0).
    """

    name: ClassVar[str] = "entropy"
    compiled_step = entropy_step
    compiled_workspace = weak_evidence_workspace

    boost: float = 6.0

    def policy(self) -> EntropyBeta:
        return EntropyBeta(boost=self.boost)

    def validate(self, model: Any) -> None:
        super().validate(model)
        _checked_policy(self)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        setup = super().setup(model, run)
        setup.const = (*setup.const, float(self.boost))
        return setup


def _checked_policy(rule: TemperedBayes) -> None:
    """The policy's own checks, with the field named as ``detector.<parameter>``."""
    try:
        rule.policy()
    except DcgameError as exc:
        raise DcgameError(f"detector.{exc}") from None


def compiled_policy_rule(config: DetectorConfig, policy: Any) -> TemperedBayes | None:
    """The compiled detector component equivalent to ``policy`` with ``config``, or ``None`` if
    the policy is an arbitrary Python callable."""
    common = {"floor": config.floor, "initial_weight": config.initial_weight, "transition": config.transition}
    if type(policy) is WeakEvidenceBeta:
        return WeakEvidenceBayes(**common, window=policy.window, level=policy.level, boost=policy.boost)
    if type(policy) is EntropyBeta:
        return EntropyBayes(**common, boost=policy.boost)
    return None
