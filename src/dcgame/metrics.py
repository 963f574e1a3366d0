"""Metrics of the paper's Section IV as pure array functions, plus their streaming form.

- J_total = Σ_k ‖x_k‖² (eq. J_total_empirical); relative cost 𝒥(r_s) = 100·J_total(r_s)/J_total(r_base)
  (eq. relative_cost), within one scenario and seed.
- Detection delay T_det(k_s): for each switch time k_s, k − k_s for the first k in
  [k_s, next switch) with π_{k,θ_k} ≥ threshold; none found is a failure (NaN).
  Aggregated delay T_det^agg = Σ_{k_s} T_det(k_s), NaN if any switch failed, 0 if there is none.
- E_π = Σ_k TV(π_k, e_{θ_k}) — for M = 2 exactly Σ_k |π_{k,0} − 1[θ_k = 0]|;
  E_K = Σ_k ‖K(π_k) − K_true(θ_k)‖_F.

The engine accumulates the same quantities step by step (:class:`DelayTracker`) so that a
campaign needs memory O(N), not O(N·T); the whole-array functions here serve traces and tests.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "relative_cost",
    "DelayTracker",
    "detection_delays",
    "aggregate_delay",
    "belief_error_step",
]


def relative_cost(J_total: np.ndarray, J_baseline: np.ndarray) -> np.ndarray:
    """100·J_total/J_baseline, elementwise (paper eq. relative_cost); exactly 100 at the baseline."""
    return 100.0 * (np.asarray(J_total, dtype=float) / np.asarray(J_baseline, dtype=float))


def belief_error_step(belief: np.ndarray, modes: np.ndarray) -> np.ndarray:
    """Per-step belief error TV(π_k, e_{θ_k}) = ½ Σ_i |π_{k,i} − 1[θ_k = i]| for (N, M), (N,)."""
    target = np.zeros_like(belief)
    target[np.arange(len(modes)), modes] = 1.0
    if belief.shape[1] == 2:  # the paper's |π_{k,0} − 1[θ_k = 0]|, free of cancellation
        return np.abs(belief[:, 0] - target[:, 0])
    return 0.5 * np.sum(np.abs(belief - target), axis=1)


class DelayTracker:
    """Streaming detection delays for a batch of N trajectories.

    Call :meth:`update` once per step k = 0, 1, … with θ_k and π_{k,θ_k}. Switch j of trajectory
    n is the j-th k ≥ 1 with θ_k ≠ θ_{k−1}; its delay is written when the threshold is first met
    within its segment.

    Parameters
    ----------
    n_trajectories : int
    max_switches : int
        Upper bound on the number of switches of any trajectory (columns of the outputs).
    threshold : float
        Detection threshold on π_{k,θ_k}.
    """

    def __init__(self, n_trajectories: int, max_switches: int, threshold: float) -> None:
        self.threshold = float(threshold)
        self.switch_times = np.full((n_trajectories, max_switches), -1, dtype=np.int64)
        self.switch_from = np.full((n_trajectories, max_switches), -1, dtype=np.int64)
        self.switch_to = np.full((n_trajectories, max_switches), -1, dtype=np.int64)
        self.delays = np.full((n_trajectories, max_switches), np.nan)
        self.n_switches = np.zeros(n_trajectories, dtype=np.int64)
        self._detected = np.ones(n_trajectories, dtype=bool)
        self._previous_mode: np.ndarray | None = None

    def update(self, k: int, modes: np.ndarray, pi_true: np.ndarray) -> None:
        """Advance by step k with θ_k (N,) and π_{k,θ_k} (N,)."""
        if self._previous_mode is not None:
            switched = np.flatnonzero(modes != self._previous_mode)
            if switched.size:
                column = self.n_switches[switched]
                self.switch_times[switched, column] = k
                self.switch_from[switched, column] = self._previous_mode[switched]
                self.switch_to[switched, column] = modes[switched]
                self.n_switches[switched] += 1
                self._detected[switched] = False
        self._previous_mode = np.array(modes, copy=True)
        hit = np.flatnonzero(~self._detected & (pi_true >= self.threshold))
        if hit.size:
            column = self.n_switches[hit] - 1
            self.delays[hit, column] = k - self.switch_times[hit, column]
            self._detected[hit] = True


def detection_delays(
    modes: np.ndarray, pi_true: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Switch times and detection delays of one or more trajectories.

    Parameters
    ----------
    modes : array (T,) or (N, T) of int
        θ_k.
    pi_true : array like ``modes``
        π_{k,θ_k}, the belief in the active mode.
    threshold : float

    Returns
    -------
    switch_times, delays : arrays (S,) or (N, S)
        −1 / NaN padded for trajectories with fewer switches; NaN delay within the switch count
        is a failed detection.
    """
    single = np.ndim(modes) == 1
    modes = np.atleast_2d(modes)
    pi_true = np.atleast_2d(pi_true)
    max_switches = int(np.max(np.sum(modes[:, 1:] != modes[:, :-1], axis=1), initial=0))
    tracker = DelayTracker(modes.shape[0], max_switches, threshold)
    for k in range(modes.shape[1]):
        tracker.update(k, modes[:, k], pi_true[:, k])
    if single:
        return tracker.switch_times[0], tracker.delays[0]
    return tracker.switch_times, tracker.delays


def aggregate_delay(delays: np.ndarray, n_switches: np.ndarray | None = None) -> np.ndarray:
    """Σ of the delays of each trajectory's switches; NaN if any of them failed; 0 if none.

    Parameters
    ----------
    delays : array (N, S)
        Per-switch delays, NaN for a failure or for padding beyond ``n_switches``.
    n_switches : array (N,), optional
        Number of real switches per row; default all S columns are real.
    """
    delays = np.atleast_2d(np.asarray(delays, dtype=float))
    if n_switches is None:
        n_switches = np.full(delays.shape[0], delays.shape[1])
    real = np.arange(delays.shape[1])[None, :] < np.asarray(n_switches)[:, None]
    failed = np.any(real & np.isnan(delays), axis=1)
    total = np.sum(np.where(real, np.nan_to_num(delays), 0.0), axis=1)
    return np.where(failed, np.nan, total)
