"""Context-dependent detector sensitivity β_k (the paper's future-work item), as BetaPolicy objects.

Each policy implements :class:`dcgame.detector.BetaPolicy` and is passed to
``simulate(..., beta_policy=policy)``. At step k the engine gives the trajectory's base β, the
belief entering the update π⁻ (N, M) and the step's log-likelihoods log𝓛_k (N, M); the policy
returns β_k (N,) > 0 and its new state. Policies see only the detector's information 𝓘^D_k
(eq. def_det_prob's information), never the true mode.

The *evidence* of a step is its log-likelihood spread s_k = max_i log𝓛_k(i) − min_i log𝓛_k(i),
which is |ℓ_k| for two modes (eq. log_odds_llr_compact).

- :class:`WeakEvidenceBeta`: β_k = base·boost while the mean evidence over the last ``window``
  steps (excluding step k) is below ``level``, else base. It targets resilience-induced
  blindness directly: Theorem 1 says a strongly contracting loop makes |ℓ| small, so the detector
  raises its gain exactly when evidence is scarce.
- :class:`EntropyBeta`: β_k = base·(boost − (boost − 1)·H(π⁻)/log M), H the Shannon entropy: a
  confident belief (H ≈ 0) gets base·boost, a uniform one gets base. It targets posterior inertia
  (eq. post_switch_decomposition): the more confident the inherited belief, the more evidence a
  switch needs, so the detector weighs new evidence more.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import DcgameError

__all__ = ["evidence", "WeakEvidenceBeta", "EntropyBeta", "policy_from_name"]


def evidence(loglik: np.ndarray) -> np.ndarray:
    """s_k = max_i log𝓛_k(i) − min_i log𝓛_k(i) for log-likelihoods (N, M); |ℓ_k| when M = 2."""
    return np.max(loglik, axis=-1) - np.min(loglik, axis=-1)


def _check_positive(name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0:
        raise DcgameError(f"{name}: expected a finite value > 0, got {value}")


@dataclass(frozen=True)
class WeakEvidenceBeta:
    """β_k = base·boost when the windowed mean evidence is below ``level``, else base.

    Parameters
    ----------
    window : int
        Number of past steps averaged (steps before the window is full use what there is;
        at k = 0 there is no past and β_0 = base).
    level : float
        Evidence level (in nats of log-likelihood spread) below which evidence counts as weak.
    boost : float
        Multiplier ≥ 1 applied while evidence is weak.
    """

    window: int = 20
    level: float = 1.0
    boost: float = 6.0

    def __post_init__(self) -> None:
        if int(self.window) != self.window or self.window < 1:
            raise DcgameError(f"window: expected a positive integer, got {self.window}")
        _check_positive("level", self.level)
        if not np.isfinite(self.boost) or self.boost < 1:
            raise DcgameError(f"boost: expected a finite value >= 1, got {self.boost}")

    @property
    def name(self) -> str:
        """A short label for tables."""
        return f"weak_evidence_w{self.window}_l{self.level:g}_x{self.boost:g}"

    def initial_state(self, n_trajectories: int) -> dict[str, Any]:
        return {"buffer": np.zeros((n_trajectories, self.window)), "count": 0}

    def __call__(
        self, k: int, base_beta: np.ndarray, prior: np.ndarray, loglik: np.ndarray, state: dict[str, Any]
    ) -> tuple[np.ndarray, dict[str, Any]]:
        buffer, count = state["buffer"], state["count"]
        filled = min(count, self.window)
        if filled == 0:
            beta = np.array(base_beta, dtype=float, copy=True)
        else:
            mean = buffer[:, :filled].mean(axis=1)
            beta = np.where(mean < self.level, base_beta * self.boost, base_beta)
        buffer = buffer.copy()
        buffer[:, count % self.window] = evidence(loglik)
        return beta, {"buffer": buffer, "count": count + 1}


@dataclass(frozen=True)
class EntropyBeta:
    """β_k = base·(boost − (boost − 1)·H(π⁻)/log M): high gain when the belief is confident.

    Parameters
    ----------
    boost : float
        β multiplier ≥ 1 at a certain belief (H = 0); the multiplier falls linearly in H to 1
        at the uniform belief.
    """

    boost: float = 6.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.boost) or self.boost < 1:
            raise DcgameError(f"boost: expected a finite value >= 1, got {self.boost}")

    @property
    def name(self) -> str:
        """A short label for tables."""
        return f"entropy_x{self.boost:g}"

    def initial_state(self, n_trajectories: int) -> None:
        return None

    def __call__(
        self, k: int, base_beta: np.ndarray, prior: np.ndarray, loglik: np.ndarray, state: None
    ) -> tuple[np.ndarray, None]:
        M = prior.shape[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            entropy = -np.sum(np.where(prior > 0, prior * np.log(prior), 0.0), axis=1)
        fraction = np.clip(entropy / np.log(M), 0.0, 1.0)
        return base_beta * (self.boost - (self.boost - 1.0) * fraction), None


def policy_from_name(name: str) -> WeakEvidenceBeta | EntropyBeta:
    """``"weak_evidence"`` or ``"entropy"`` with default parameters (for the CLI)."""
    if name == "weak_evidence":
        return WeakEvidenceBeta()
    if name == "entropy":
        return EntropyBeta()
    raise DcgameError(f"policy: unknown policy {name!r}; expected 'weak_evidence' or 'entropy'")
