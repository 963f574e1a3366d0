"""Detectors replayed on recorded log-likelihood traces (open loop), for operating curves.

A replay feeds the log-likelihoods recorded by :func:`dcgame.engine.simulate` (``traces=True``,
``loglik`` (N, T, M)) to another detector or another parameter value. It is exact for the
detector that produced the traces (the tempered-Bayes replay at the simulated β gives back the
simulated beliefs) and *open loop* for any other: the controller of the recorded run reacted to
the recorded detector, so a replayed detector sees the evidence that closed loop generated. For the
closed loop, pass the detector component to :func:`dcgame.engine.simulate`; its decisions then
equal this replay of its own recorded log-likelihoods.
"""

from __future__ import annotations

import numpy as np

from ..detector import predict_belief, tempered_update
from ..errors import DcgameError
from .components import ChangeDetector
from .metrics import decision_holds
from .statistics import RuleTrace, run_rule

__all__ = ["replay_tempered_bayes", "replay_rule", "replay_holds"]


def replay_tempered_bayes(
    loglik: np.ndarray,
    initial_belief: np.ndarray,
    beta: float | np.ndarray,
    floor: float = 1e-12,
    transition: np.ndarray | None = None,
) -> np.ndarray:
    """Beliefs (N, T, M) of the tempered Bayes detector (docs/protocol.md) on log-likelihoods (N, T, M).

    Parameters
    ----------
    loglik : array (N, T, M)
    initial_belief : array (N, M)
        π_{−1} (:func:`dcgame.detector.initial_belief`).
    beta : float or array (N,)
    floor : float
    transition : array (M, M), optional
        The optional transition prior of :class:`dcgame.detector.DetectorConfig`.
    """
    loglik = np.asarray(loglik, dtype=float)
    N, T, M = loglik.shape
    belief = np.asarray(initial_belief, dtype=float)
    beta = np.broadcast_to(np.asarray(beta, dtype=float), (N,))
    out = np.empty((N, T, M))
    for k in range(T):
        belief = tempered_update(predict_belief(belief, transition), loglik[:, k], beta, floor)
        out[:, k] = belief
    return out


def replay_rule(detector: ChangeDetector, loglik: np.ndarray, initial_modes: np.ndarray) -> RuleTrace:
    """Run a decision rule's step over recorded log-likelihoods (N, T, M), d_{−1} = ``initial_modes``."""
    loglik = np.asarray(loglik, dtype=float)
    if loglik.ndim != 3:
        raise DcgameError(f"loglik: expected shape (N, T, M), got {loglik.shape}")
    state = detector.init(np.asarray(initial_modes), loglik.shape[2])

    def step(state, ll):
        return detector.step(state, ll)

    return run_rule(step, state, loglik)


def replay_holds(detector: ChangeDetector, loglik: np.ndarray, initial_modes: np.ndarray) -> np.ndarray:
    """holds (N, T, M) of a decision rule replayed on ``loglik`` (see :func:`replay_rule`)."""
    return decision_holds(replay_rule(detector, loglik, initial_modes).decision, loglik.shape[2])
