"""Tempered Bayesian mode detector (paper eq. temp_bayes_general), in log space.

    π_k(i) ∝ π_{k-1}(i) · 𝓛_k(i)^β

with 𝓛_k(i) = N(r^(i)_k; 0, Σ_i). The update is done on logarithms, with an explicit probability
floor ε (docs/protocol.md): log w_i = log max(π_{k-1,i}, ε) + β log 𝓛_k(i); normalise; clip at ε again;
renormalise. The floor bounds the log-odds, so it changes detection delays; it is a parameter.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .checks import is_number, type_text
from .errors import DcgameError
from .linalg import log_normalise

__all__ = [
    "DetectorConfig",
    "GaussianLikelihood",
    "tempered_update",
    "predict_belief",
    "initial_belief",
    "BetaPolicy",
]


@dataclass(frozen=True)
class DetectorConfig:
    """Detector parameters other than β (which may vary per trajectory).

    Parameters
    ----------
    floor : float
        ε, the probability floor, in [0, 1/M). Paper preset: 1e-12.
    threshold : float
        Detection threshold on π_{k,θ_k} for detection delays, in (0, 1). Paper preset: 0.99.
    initial_weight : float
        The initial belief starts uniform, then the entry of the initial true mode is set to this
        value and the vector renormalised (paper preset 0.6, giving 6/11 for M = 2).
    transition : array (M, M), optional
        Mode transition prior Π (rows *from*, columns *to*, rows sum to 1). If given, the belief
        is predicted π⁻ = πΠ before each update, as in interacting-multiple-model filters. The
        paper's detector is not told of switches: ``None``.
    """

    floor: float = 1e-12
    threshold: float = 0.99
    initial_weight: float = 0.6
    transition: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("floor", "threshold", "initial_weight"):  # the ranges need M: validate()
            value = getattr(self, name)
            if not is_number(value):
                raise DcgameError(f"detector.{name}: expected a number, got {type_text(value)}")

    def validate(self, n_modes: int) -> None:
        """Raise :class:`DcgameError` for values outside their ranges."""
        if self.transition is not None:
            P = np.asarray(self.transition, dtype=float)
            if P.shape != (n_modes, n_modes):
                raise DcgameError(
                    f"detector.transition: expected {n_modes}x{n_modes}, got {'x'.join(map(str, P.shape))}"
                )
            if not np.all(np.isfinite(P)) or np.any(P < 0):
                raise DcgameError("detector.transition: expected finite, non-negative probabilities")
            bad = np.flatnonzero(np.abs(P.sum(axis=1) - 1.0) > 1e-9)
            if bad.size:
                raise DcgameError(
                    f"detector.transition: row {bad[0]} sums to {P[bad[0]].sum():.6g}, expected 1"
                )
        if not (0.0 <= self.floor < 1.0 / n_modes):
            raise DcgameError(
                f"detector.floor: expected a value in [0, 1/M) = [0, {1.0 / n_modes:.4g}), got {self.floor}"
            )
        if not (0.0 < self.threshold < 1.0):
            raise DcgameError(f"detector.threshold: expected a value in (0, 1), got {self.threshold}")
        if not (0.0 < self.initial_weight) or not np.isfinite(self.initial_weight):
            raise DcgameError(
                f"detector.initial_weight: expected a positive number, got {self.initial_weight}"
            )


class GaussianLikelihood:
    """log 𝓛(i) = log N(r^(i); 0, Σ_i) for every mode, batched.

    Parameters
    ----------
    likelihood_cov : array (M, p, p)
        Σ_i, positive definite.
    """

    def __init__(self, likelihood_cov: np.ndarray) -> None:
        cov = np.asarray(likelihood_cov, dtype=float)
        chol = np.linalg.cholesky(cov)
        p = cov.shape[-1]
        # Whitening by L_i⁻¹ (Σ_i = L_i L_iᵀ): ‖L_i⁻¹ r‖² = rᵀ Σ_i⁻¹ r.
        self.whitener = np.linalg.solve(chol, np.broadcast_to(np.eye(p), cov.shape))
        self.log_norm = -0.5 * (
            p * np.log(2.0 * np.pi) + 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
        )

    def __call__(self, innovation: np.ndarray) -> np.ndarray:
        """Log-likelihoods (N, M) of innovations (N, M, p)."""
        white = (self.whitener @ innovation[..., None])[..., 0]
        return self.log_norm - 0.5 * np.sum(white * white, axis=-1)


def tempered_update(belief: np.ndarray, loglik: np.ndarray, beta: np.ndarray, floor: float) -> np.ndarray:
    """π_k from π_{k-1}: the floored, tempered Bayes update in log space.

    Parameters
    ----------
    belief : array (N, M)
        π_{k-1}, rows on the simplex.
    loglik : array (N, M)
        log 𝓛_k(i); may be very negative (−1e4 is fine: only differences are exponentiated).
    beta : array (N,) or float
        β > 0; β = 1 is Bayes' rule, β → 0 leaves the belief unchanged.
    floor : float
        ε ≥ 0.

    Returns
    -------
    array (N, M)
    """
    beta = np.asarray(beta, dtype=float)
    with np.errstate(divide="ignore"):  # floor = 0 with a zero entry gives log 0 = −inf, as it should
        log_prior = np.log(np.maximum(belief, floor))
    posterior = log_normalise(log_prior + beta[..., None] * loglik)
    posterior = np.maximum(posterior, floor)
    return posterior / np.sum(posterior, axis=-1, keepdims=True)


def predict_belief(belief: np.ndarray, transition: np.ndarray | None) -> np.ndarray:
    """π⁻ = πΠ for beliefs (N, M) and a transition matrix Π (M, M); identity if ``None``."""
    if transition is None:
        return belief
    return belief @ np.asarray(transition, dtype=float)


def initial_belief(initial_modes: np.ndarray, n_modes: int, config: DetectorConfig) -> np.ndarray:
    """π_{-1}: uniform, the initial true mode's entry set to ``initial_weight``, renormalised.

    Parameters
    ----------
    initial_modes : array (N,) of int
        θ_0 of each trajectory.
    """
    belief = np.full((len(initial_modes), n_modes), 1.0 / n_modes)
    belief[np.arange(len(initial_modes)), initial_modes] = config.initial_weight
    return belief / belief.sum(axis=1, keepdims=True)


class BetaPolicy(Protocol):
    """A context-dependent detector sensitivity β_k (the paper's future-work item).

    The engine calls ``initial_state(N)`` once, then at every step k, before the update,
    ``beta_k, state = policy(k, base_beta, prior, loglik, state)`` with ``base_beta`` (N,) the
    trajectory's configured β, ``prior`` (N, M) the belief entering the update and ``loglik``
    (N, M) the step's log-likelihoods. ``beta_k`` must be (N,) and > 0.
    """

    def initial_state(self, n_trajectories: int) -> Any:  # pragma: no cover - protocol
        ...

    def __call__(
        self, k: int, base_beta: np.ndarray, prior: np.ndarray, loglik: np.ndarray, state: Any
    ) -> tuple[np.ndarray, Any]:  # pragma: no cover - protocol
        ...
