"""What a simulation returns: the metrics' raw material per trajectory, traces on request."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..metrics import MISSED, PREHELD, aggregate_delay, switch_outcomes

__all__ = ["SimulationResult", "TRACE_NAMES", "allocate_traces", "assemble_result"]

TRACE_NAMES = ("state", "input", "estimate", "belief", "loglik", "gain", "mode")


@dataclass
class SimulationResult:
    """What the metrics need, per trajectory; traces only if requested.

    Attributes
    ----------
    J_total : array (N,)
        Σ_k ‖x_k‖².
    E_pi : array (N,)
        Σ_k TV(π_k, e_{θ_k}).
    E_K : array (N,)
        Σ_k ‖K(π_k) − K_true(θ_k)‖_F.
    switch_times : array (N, S) of int
        Switch times k_s, −1 padded.
    delays : array (N, S)
        T_det per switch as the paper defines it (the first k in the segment with
        π_{k,θ_k} ≥ c, minus k_s), NaN for a miss or padding. A pre-held switch (``switch_preheld``)
        has a value here (usually 0) but is not a detection: use :attr:`detection_delays`,
        :attr:`outcomes` and :attr:`aggregate_delay`, which follow :mod:`dcgame.metrics`.
    n_switches : array (N,) of int
    switch_from, switch_to : arrays (N, S) of int
        The modes before and after each switch, −1 padded.
    diverged_at : array (N,) of int
        First step k at which x_k was non-finite or ‖x_k‖ exceeded the divergence bound, −1 if
        never. A diverged trajectory is frozen there; its J_total, E_π, E_K and delays are NaN.
    switch_preheld : array (N, S) of bool
        The detector already held the new mode at k_s − 1 (False for padding).
    traces : dict of arrays, or None
        ``state`` (N,T,n), ``input`` (N,T,m), ``estimate`` (N,T,n) the belief-weighted x̂,
        ``belief`` (N,T,M), ``loglik`` (N,T,M), ``gain`` (N,T,m,n), ``mode`` (N,T).
    dare_stats : array (N, 3) of int, or None
        Compiled backend only, per trajectory: Newton–Kleinman iterations, doubling fallbacks, and
        steps whose P was reused without any iteration (belief unchanged; ``BeliefLQR.warm_start``).
    extra : dict
        Further fields reported by components (e.g. a new metric's accumulators), by name.
    """

    J_total: np.ndarray
    E_pi: np.ndarray
    E_K: np.ndarray
    switch_times: np.ndarray
    delays: np.ndarray
    n_switches: np.ndarray
    diverged_at: np.ndarray
    switch_from: np.ndarray
    switch_to: np.ndarray
    switch_preheld: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    traces: dict[str, np.ndarray] | None = field(default=None)
    dare_stats: np.ndarray | None = field(default=None)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def diverged(self) -> np.ndarray:
        """True where the trajectory diverged (its metrics are NaN)."""
        return self.diverged_at >= 0

    @property
    def preheld(self) -> np.ndarray:
        """``switch_preheld`` shaped like ``delays`` (all False if the metrics did not record it)."""
        if self.switch_preheld.shape == self.delays.shape:
            return self.switch_preheld
        return np.zeros(self.delays.shape, dtype=bool)

    @property
    def outcomes(self) -> np.ndarray:
        """Outcome code per switch (N, S): detected, pre-held, missed or diverged
        (:func:`dcgame.metrics.switch_outcomes`), −1 padded."""
        return switch_outcomes(self.delays, self.preheld, self.n_switches, self.diverged)

    @property
    def detection_delays(self) -> np.ndarray:
        """Delays of detected switches only (N, S): NaN for missed, pre-held and padding."""
        return np.where(self.outcomes == 0, self.delays, np.nan)

    @property
    def aggregate_delay(self) -> np.ndarray:
        """T_det^agg per trajectory: Σ of delays when every switch was detected; NaN if one was
        missed or pre-held, and NaN (no delay) for a trajectory without a switch."""
        return aggregate_delay(self.delays, self.n_switches, self.preheld)

    @property
    def failed_switches(self) -> np.ndarray:
        """Number of missed switches, per trajectory (0 for a diverged trajectory, whose
        delays are NaN because it stopped, not because a detection failed)."""
        return np.sum(self.outcomes == MISSED, axis=1)

    @property
    def preheld_switches(self) -> np.ndarray:
        """Number of pre-held switches, per trajectory (0 for a diverged trajectory)."""
        return np.sum(self.outcomes == PREHELD, axis=1)


_STANDARD = ("J_total", "E_pi", "E_K", "switch_times", "delays", "n_switches", "switch_from", "switch_to",
             "switch_preheld")  # fmt: skip


def assemble_result(
    n_trajectories: int, fields: dict[str, Any], diverged_at: np.ndarray, traces: dict | None
) -> SimulationResult:
    """The :class:`SimulationResult` from the components' reported fields: metrics of diverged
    trajectories are blanked (NaN); standard fields a component did not report are NaN / empty."""
    N = n_trajectories
    defaults = {
        "J_total": np.full(N, np.nan), "E_pi": np.full(N, np.nan), "E_K": np.full(N, np.nan),
        "switch_times": np.full((N, 0), -1, dtype=np.int64), "delays": np.full((N, 0), np.nan),
        "n_switches": np.zeros(N, dtype=np.int64), "switch_from": np.full((N, 0), -1, dtype=np.int64),
        "switch_to": np.full((N, 0), -1, dtype=np.int64), "switch_preheld": np.zeros((N, 0), dtype=bool),
    }  # fmt: skip
    standard = {name: fields.get(name, defaults[name]) for name in _STANDARD}
    extra = {name: value for name, value in fields.items() if name not in _STANDARD and name != "dare_stats"}
    gone = diverged_at >= 0
    for name in ("J_total", "E_pi", "E_K"):
        standard[name][gone] = np.nan
    standard["delays"][gone] = np.nan
    return SimulationResult(
        **standard, diverged_at=diverged_at, traces=traces, dare_stats=fields.get("dare_stats"), extra=extra
    )


def allocate_traces(N: int, T: int, model: Any, with_beta: bool) -> dict[str, np.ndarray]:
    """Empty trace arrays (N, T, …) for :data:`TRACE_NAMES` (and ``beta`` (N, T) if asked)."""
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    extra = {"beta": np.empty((N, T))} if with_beta else {}
    return extra | {
        "state": np.empty((N, T, n)),
        "input": np.empty((N, T, m)),
        "estimate": np.empty((N, T, n)),
        "belief": np.empty((N, T, M)),
        "loglik": np.empty((N, T, M)),
        "gain": np.empty((N, T, m, n)),
        "mode": np.empty((N, T), dtype=np.int64),
    }
