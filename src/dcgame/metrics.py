"""Metrics of the paper's Section IV as pure array functions, plus their streaming form.

- J_total = Σ_k ‖x_k‖² (eq. J_total_empirical); relative cost 𝒥(r_s) = 100·J_total(r_s)/J_total(r_base)
  (eq. relative_cost), within one scenario and seed.
- Detection delay T_det(k_s): for each switch time k_s, k − k_s for the first k in
  [k_s, next switch) with π_{k,θ_k} ≥ threshold; none found is a failure (NaN).
- The **outcome** of a switch into mode j at k_s (one definition for every table, figure and
  command; docs/detectors.md): **missed** when the detector does not hold j (π_{k,j} ≥ c) at any
  k in [k_s, next switch or T); otherwise **pre-held** when it already held j at k_s − 1, before
  the first measurement of the new mode (it missed or anticipated the previous switch: not a
  detection, and no delay); otherwise **detected**, with delay T_det(k_s). The three are
  exclusive, so their shares of a set of switches sum to one.
- Aggregated delay T_det^agg = Σ_{k_s} T_det(k_s) over a trajectory's switches when every one of
  them was detected; NaN if any was missed or pre-held, and NaN (no delay, never 0) for a
  trajectory without a switch.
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
    "DETECTED",
    "PREHELD",
    "MISSED",
    "DIVERGED",
    "OUTCOME_NAMES",
    "switch_outcomes",
    "outcome_names",
]

#: Switch outcome codes (:func:`switch_outcomes`); −1 pads rows with fewer switches.
DETECTED, PREHELD, MISSED, DIVERGED = 0, 1, 2, 3
#: The names of the outcome codes, as the delay tables write them.
OUTCOME_NAMES = ("detected", "pre-held", "missed", "diverged")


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

    Call :meth:`update` once per step k = 0, 1, … with θ_k, π_{k,θ_k} and, for the pre-held test,
    whether the detector held θ_k at step k − 1. Switch j of trajectory n is the j-th k ≥ 1 with
    θ_k ≠ θ_{k−1}; its delay is written when the threshold is first met within its segment, and
    ``preheld[n, j]`` records whether the new mode was already held at k_s − 1.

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
        self.preheld = np.zeros((n_trajectories, max_switches), dtype=bool)
        self.n_switches = np.zeros(n_trajectories, dtype=np.int64)
        self._detected = np.ones(n_trajectories, dtype=bool)
        self._previous_mode: np.ndarray | None = None

    def update(
        self, k: int, modes: np.ndarray, pi_true: np.ndarray, held_before: np.ndarray | None = None
    ) -> None:
        """Advance by step k with θ_k (N,), π_{k,θ_k} (N,) and ``held_before`` (N,) of bool:
        π_{k−1,θ_k} ≥ threshold (``None``: not held)."""
        if self._previous_mode is not None:
            switched = np.flatnonzero(modes != self._previous_mode)
            if switched.size:
                column = self.n_switches[switched]
                if held_before is not None:
                    self.preheld[switched, column] = np.asarray(held_before, dtype=bool)[switched]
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
    modes: np.ndarray, pi_true: np.ndarray, threshold: float, *, belief: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Switch times and detection delays T_det(k_s) of one or more trajectories.

    Parameters
    ----------
    modes : array (T,) or (N, T) of int
        θ_k.
    pi_true : array like ``modes``
        π_{k,θ_k}, the belief in the active mode.
    threshold : float
    belief : array (T, M) or (N, T, M), optional
        The whole belief π_k; with it the pre-held flags are returned too.

    Returns
    -------
    switch_times, delays : arrays (S,) or (N, S)
        −1 / NaN padded for trajectories with fewer switches; NaN delay within the switch count
        is a missed switch.
    preheld : array (S,) or (N, S) of bool
        Only with ``belief``: π_{k_s−1,θ_{k_s}} ≥ threshold.
    """
    single = np.ndim(modes) == 1
    modes = np.atleast_2d(modes)
    pi_true = np.atleast_2d(pi_true)
    if belief is not None:
        belief = np.asarray(belief, dtype=float)
        belief = belief[None] if belief.ndim == 2 else belief
    max_switches = int(np.max(np.sum(modes[:, 1:] != modes[:, :-1], axis=1), initial=0))
    tracker = DelayTracker(modes.shape[0], max_switches, threshold)
    rows = np.arange(modes.shape[0])
    for k in range(modes.shape[1]):
        held = None
        if belief is not None and k:
            held = belief[rows, k - 1, modes[:, k]] >= threshold
        tracker.update(k, modes[:, k], pi_true[:, k], held)
    out = (tracker.switch_times, tracker.delays) + ((tracker.preheld,) if belief is not None else ())
    return tuple(a[0] for a in out) if single else out


def switch_outcomes(
    delays: np.ndarray,
    preheld: np.ndarray,
    n_switches: np.ndarray,
    diverged: np.ndarray | None = None,
) -> np.ndarray:
    """The outcome code of every switch (module docstring): :data:`DETECTED`, :data:`PREHELD`,
    :data:`MISSED`, or :data:`DIVERGED` for a switch of a trajectory that diverged (its delays are
    blanked because it stopped); −1 beyond a row's ``n_switches``.

    Parameters
    ----------
    delays : array (N, S)
        T_det per switch (NaN: the new mode was not held within the segment).
    preheld : array (N, S) of bool
    n_switches : array (N,) of int
    diverged : array (N,) of bool, optional
    """
    delays = np.atleast_2d(np.asarray(delays, dtype=float))
    preheld = np.atleast_2d(np.asarray(preheld, dtype=bool))
    real = np.arange(delays.shape[1])[None, :] < np.asarray(n_switches)[:, None]
    codes = np.where(np.isnan(delays), MISSED, np.where(preheld, PREHELD, DETECTED)).astype(np.int8)
    if diverged is not None:
        codes[np.asarray(diverged, dtype=bool)] = DIVERGED
    return np.where(real, codes, np.int8(-1)).astype(np.int8)


def outcome_names(codes: np.ndarray) -> np.ndarray:
    """The names (:data:`OUTCOME_NAMES`) of outcome codes, as an object array."""
    return np.asarray(OUTCOME_NAMES, dtype=object)[np.asarray(codes, dtype=np.int64)]


def aggregate_delay(
    delays: np.ndarray, n_switches: np.ndarray | None = None, preheld: np.ndarray | None = None
) -> np.ndarray:
    """T_det^agg: Σ of the delays of each trajectory's switches when every one was detected.

    NaN if any switch was missed (NaN delay) or pre-held, and NaN for a trajectory without a
    switch: it has no delay (never 0).

    Parameters
    ----------
    delays : array (N, S)
        Per-switch delays, NaN for a miss or for padding beyond ``n_switches``.
    n_switches : array (N,), optional
        Number of real switches per row; default all S columns are real.
    preheld : array (N, S) of bool, optional
        Pre-held switches (default none).
    """
    delays = np.atleast_2d(np.asarray(delays, dtype=float))
    if n_switches is None:
        n_switches = np.full(delays.shape[0], delays.shape[1])
    n_switches = np.asarray(n_switches)
    real = np.arange(delays.shape[1])[None, :] < n_switches[:, None]
    failed = np.any(real & np.isnan(delays), axis=1)
    if preheld is not None:
        failed |= np.any(real & np.atleast_2d(np.asarray(preheld, dtype=bool)), axis=1)
    total = np.sum(np.where(real, np.nan_to_num(delays), 0.0), axis=1)
    return np.where(failed | (n_switches == 0), np.nan, total)
