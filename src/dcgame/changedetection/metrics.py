"""Detection metrics per switch and per run, pooled over switches, from belief or decision traces.

The detector *holds* mode i at step k when its belief reaches the threshold, π_{k,i} ≥ c (a
decision rule holds exactly its decided mode). From the holds and the true modes θ_k:

- the **outcome** of a switch at k_s into mode b, as :mod:`dcgame.metrics` defines it for every
  table: **missed** when the detector holds b at no k in [k_s, next switch or T); else
  **pre-held** when it already held b at k_s − 1, before any measurement of the new mode (it
  missed or anticipated the previous switch): not a detection, no delay; else **detected**.
- **delay** of a detected switch: k − k_s for the first k in [k_s, next switch or T) at which the
  detector holds b — the paper's T_det(k_s), so the tempered-Bayes numbers equal
  :attr:`dcgame.engine.SimulationResult.detection_delays`. NaN for missed and pre-held switches.
- the **decided mode** d_k: the mode last held (d_k = d_{k−1} while no mode is held; if several
  are held, the previous decision if it is among them, else the lowest index), d_{−1} = θ_0.
- a **false alarm** at k: the detector leaves the true mode with no switch in between —
  d_{k−1} = θ_k, d_k ≠ θ_k, and no switch happened after the detector adopted d_{k−1} (a switch
  at the very step of adoption counts as before it). A late detection of a mode that was true
  before the last switch is therefore not a false alarm (it is that switch's miss), and neither is
  leaving a mode the detector adopted before it became true (anticipation). Rate per 1,000 steps
  of all simulated steps.
- **ARL₀**, the mean time to the first false alarm, is meant for runs without switches (a fixed
  schedule). A run without any false alarm in T steps is right-censored at T; the estimate is the
  maximum-likelihood one for a geometric run length, (total steps observed until the first alarm
  or censoring) / (number of runs with an alarm), with an exact chi-square interval under that
  model. Without censoring it is the plain mean run length.

Summaries pool **switches** (not per-run sums), report runs without a switch separately, and
never turn "no switch" into a delay.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import DcgameError

__all__ = [
    "SwitchRecords",
    "RunRecords",
    "DetectionSummary",
    "ARL0",
    "belief_holds",
    "decision_holds",
    "decided_modes",
    "detection_records",
    "summarise",
    "arl0",
    "operating_curve",
]


@dataclass(frozen=True)
class SwitchRecords:
    """One entry per switch of every run, pooled (S switches in all).

    Attributes
    ----------
    run : array (S,) of int
        The run (row of the traces) of the switch.
    index : array (S,) of int
        Its number within the run (0 for the first switch).
    time : array (S,) of int
        k_s, the first step in the new mode.
    from_mode, to_mode : arrays (S,) of int
    delay : array (S,)
        Steps until the detector first holds the new mode; NaN if missed or pre-held.
    missed : array (S,) of bool
        The new mode not held before the next switch or the end of the run.
    preheld : array (S,) of bool
        Not missed, and the detector held the new mode already at k_s − 1.
    dwell : array (S,) of int
        Steps from k_s to the next switch or the end of the run.
    """

    run: np.ndarray
    index: np.ndarray
    time: np.ndarray
    from_mode: np.ndarray
    to_mode: np.ndarray
    delay: np.ndarray
    missed: np.ndarray
    preheld: np.ndarray
    dwell: np.ndarray

    @property
    def detected(self) -> np.ndarray:
        """Neither missed nor pre-held (S,)."""
        return ~self.missed & ~self.preheld

    @property
    def size(self) -> int:
        return int(self.run.size)

    def delays_by_run(self, n_runs: int) -> np.ndarray:
        """Delays as (N, S_max), NaN padded, in the layout of ``SimulationResult.delays``."""
        width = int(self.index.max()) + 1 if self.size else 0
        out = np.full((n_runs, width), np.nan)
        out[self.run, self.index] = self.delay
        return out


@dataclass(frozen=True)
class RunRecords:
    """Per run: ``n_switches``, ``n_false_alarms``, ``first_false_alarm`` (step, −1 if none) and
    ``steps`` (T), all (N,)."""

    n_switches: np.ndarray
    n_false_alarms: np.ndarray
    first_false_alarm: np.ndarray
    steps: np.ndarray


@dataclass(frozen=True)
class ARL0:
    """Mean run length to the first false alarm, censoring handled (see the module docstring).

    ``estimate`` is inf when no run raised an alarm (then ``lower`` is still finite); ``lower`` and
    ``upper`` bound a two-sided ``level`` interval under the geometric model.
    """

    estimate: float
    lower: float
    upper: float
    n_runs: int
    n_alarms: int
    n_censored: int
    steps_observed: int
    level: float = 0.95


@dataclass(frozen=True)
class DetectionSummary:
    """Switch-pooled summary of one detector on one set of runs.

    Delay statistics are over detected switches only (percentiles with linear interpolation);
    the detected, pre-held and missed counts add up to ``n_switches``; ``by_direction`` maps
    (from, to) to a dict of n, detected, rate, delay_median.
    """

    n_runs: int
    n_runs_without_switch: int
    n_switches: int
    n_detected: int
    n_missed: int
    n_preheld: int
    delay_median: float
    delay_p25: float
    delay_p75: float
    delay_mean: float
    detection_rate: float
    n_false_alarms: int
    steps: int
    false_alarms_per_1000: float
    by_direction: dict[tuple[int, int], dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain values; directions keyed "a->b"."""
        out = {k: v for k, v in self.__dict__.items() if k != "by_direction"}
        out["by_direction"] = {f"{a}->{b}": dict(v) for (a, b), v in self.by_direction.items()}
        return out


def belief_holds(belief: np.ndarray, threshold: float) -> np.ndarray:
    """holds[n, k, i] = π_{k,i} ≥ c for beliefs (N, T, M) and a threshold c ∈ (0, 1)."""
    if not 0.0 < threshold < 1.0:
        raise DcgameError(f"threshold: expected a value in (0, 1), got {threshold}")
    return np.asarray(belief) >= threshold


def decision_holds(decision: np.ndarray, n_modes: int) -> np.ndarray:
    """holds[n, k, i] = (d_k = i) for decisions (N, T) of a decision rule."""
    decision = np.asarray(decision, dtype=np.int64)
    return decision[..., None] == np.arange(n_modes)


def _check(holds: np.ndarray, modes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    holds = np.asarray(holds, dtype=bool)
    modes = np.asarray(modes, dtype=np.int64)
    if holds.ndim != 3 or modes.shape != holds.shape[:2]:
        raise DcgameError(
            f"modes: expected shape {holds.shape[:2]} to match holds (N, T, M), got {modes.shape}"
        )
    if holds.shape[0] < 1 or holds.shape[1] < 1:
        raise DcgameError(f"holds: expected at least one run and one step, got shape {holds.shape}")
    if modes.min() < 0 or modes.max() >= holds.shape[2]:
        raise DcgameError(f"modes: expected mode indices in 0..{holds.shape[2] - 1}")
    return holds, modes


def decided_modes(holds: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """d_k from the holds (N, T, M): the mode last held, starting from ``initial`` (N,) = d_{−1}."""
    N, T, _ = holds.shape
    rows = np.arange(N)
    d = np.asarray(initial, dtype=np.int64).copy()
    out = np.empty((N, T), dtype=np.int64)
    for k in range(T):
        h = holds[:, k]
        keep = h[rows, d]
        d = np.where(keep, d, np.where(h.any(axis=1), np.argmax(h, axis=1), d))
        out[:, k] = d
    return out


def _false_alarms(holds: np.ndarray, modes: np.ndarray) -> np.ndarray:
    """false_alarm (N, T): d_{k−1} = θ_k ≠ d_k with the last switch not after d_{k−1}'s adoption."""
    N, T, _ = holds.shape
    rows = np.arange(N)
    d = modes[:, 0].copy()
    adopted = np.full(N, -1)  # d_{−1} = θ_0 is adopted before step 0
    last_switch = np.full(N, -1)
    out = np.zeros((N, T), dtype=bool)
    for k in range(T):
        if k:
            last_switch = np.where(modes[:, k] != modes[:, k - 1], k, last_switch)
        h = holds[:, k]
        new = np.where(h[rows, d], d, np.where(h.any(axis=1), np.argmax(h, axis=1), d))
        out[:, k] = (d == modes[:, k]) & (new != modes[:, k]) & (last_switch <= adopted)
        adopted = np.where(new != d, k, adopted)
        d = new
    return out


def detection_records(holds: np.ndarray, modes: np.ndarray) -> tuple[SwitchRecords, RunRecords]:
    """Per-switch and per-run detection records (definitions in the module docstring).

    Parameters
    ----------
    holds : array (N, T, M) of bool
        From :func:`belief_holds` or :func:`decision_holds`.
    modes : array (N, T) of int
        θ_k.

    Returns
    -------
    SwitchRecords, RunRecords
    """
    holds, modes = _check(holds, modes)
    N, T, _ = holds.shape
    n_idx, k_idx = np.nonzero(modes[:, 1:] != modes[:, :-1])
    k_idx = k_idx + 1
    # Segments are contiguous in the flattened (N, T) array: the first hit of the true mode in
    # each segment is one minimum.reduceat over "k where held, else T".
    starts_flat = np.sort(np.concatenate([np.arange(N) * T, n_idx * T + k_idx]))
    k_grid = np.broadcast_to(np.arange(T), (N, T))
    true_held = np.take_along_axis(holds, modes[..., None], axis=2)[..., 0]
    first = np.minimum.reduceat(np.where(true_held, k_grid, T).ravel(), starts_flat)
    seg_run, seg_start = np.divmod(starts_flat, T)
    seg_end = np.where(np.r_[seg_run[1:] == seg_run[:-1], False], np.r_[seg_start[1:], 0], T)
    is_switch = seg_start > 0
    first = first[is_switch]
    run, time, end = seg_run[is_switch], seg_start[is_switch], seg_end[is_switch]
    missed = first >= end
    to_mode = modes[run, time]
    preheld = ~missed & holds[run, time - 1, to_mode]
    n_switches = np.bincount(run, minlength=N)
    index = np.arange(run.size) - np.r_[0, np.cumsum(n_switches)][run]
    switches = SwitchRecords(
        run=run,
        index=index,
        time=time,
        from_mode=modes[run, time - 1],
        to_mode=to_mode,
        delay=np.where(missed | preheld, np.nan, first - time).astype(float),
        missed=missed,
        preheld=preheld,
        dwell=end - time,
    )
    false_alarm = _false_alarms(holds, modes)
    any_alarm = false_alarm.any(axis=1)
    runs = RunRecords(
        n_switches=n_switches,
        n_false_alarms=false_alarm.sum(axis=1),
        first_false_alarm=np.where(any_alarm, np.argmax(false_alarm, axis=1), -1),
        steps=np.full(N, T, dtype=np.int64),
    )
    return switches, runs


def _quantiles(values: np.ndarray) -> tuple[float, float, float, float]:
    if values.size == 0:
        return (np.nan,) * 4
    p25, p50, p75 = np.percentile(values, [25, 50, 75])
    return float(p50), float(p25), float(p75), float(np.mean(values))


def summarise(switches: SwitchRecords, runs: RunRecords) -> DetectionSummary:
    """Pool the switches of all runs (runs without a switch counted apart, never as delay 0)."""
    detected = switches.detected
    median, p25, p75, mean = _quantiles(switches.delay[detected])
    directions: dict[tuple[int, int], dict[str, float]] = {}
    for a, b in sorted(set(zip(switches.from_mode.tolist(), switches.to_mode.tolist()))):
        sel = (switches.from_mode == a) & (switches.to_mode == b)
        hit = sel & detected
        directions[(a, b)] = {
            "n": int(sel.sum()),
            "detected": int(hit.sum()),
            "rate": float(hit.sum() / sel.sum()),
            "delay_median": _quantiles(switches.delay[hit])[0],
        }
    steps = int(runs.steps.sum())
    n_fa = int(runs.n_false_alarms.sum())
    return DetectionSummary(
        n_runs=int(runs.steps.size),
        n_runs_without_switch=int(np.sum(runs.n_switches == 0)),
        n_switches=switches.size,
        n_detected=int(detected.sum()),
        n_missed=int(switches.missed.sum()),
        n_preheld=int(switches.preheld.sum()),
        delay_median=median,
        delay_p25=p25,
        delay_p75=p75,
        delay_mean=mean,
        detection_rate=float(detected.mean()) if switches.size else np.nan,
        n_false_alarms=n_fa,
        steps=steps,
        false_alarms_per_1000=1000.0 * n_fa / steps if steps else np.nan,
        by_direction=directions,
    )


def arl0(runs: RunRecords, *, level: float = 0.95) -> ARL0:
    """ARL₀ from the first false alarms of runs under a fixed schedule (censored at T).

    Run length to the first false alarm at step k is k + 1; a run without one contributes its T
    steps as a censored observation. Under a geometric run length with mean L the total observed
    time divided by L is (asymptotically exactly) Gamma(n_alarms) distributed, which gives the
    chi-square interval [2τ/χ²_{1−α/2}(2n+2), 2τ/χ²_{α/2}(2n)].
    """
    import scipy.stats  # here: scipy.stats alone costs ~0.4 s at CLI start-up

    if np.any(runs.n_switches > 0):
        raise DcgameError("runs: ARL0 needs runs without switches (a fixed schedule)")
    alarmed = runs.first_false_alarm >= 0
    observed = int(np.sum(np.where(alarmed, runs.first_false_alarm + 1, runs.steps)))
    n = int(alarmed.sum())
    alpha = 1.0 - level
    lower = 2.0 * observed / scipy.stats.chi2.ppf(1.0 - alpha / 2.0, 2 * n + 2)
    upper = 2.0 * observed / scipy.stats.chi2.ppf(alpha / 2.0, 2 * n) if n else np.inf
    return ARL0(
        estimate=observed / n if n else np.inf,
        lower=float(lower),
        upper=float(upper),
        n_runs=int(alarmed.size),
        n_alarms=n,
        n_censored=int(alarmed.size - n),
        steps_observed=observed,
        level=level,
    )


def operating_curve(
    holds_for: Callable[[Any], np.ndarray], values: Iterable[Any], modes: np.ndarray
) -> dict[str, np.ndarray]:
    """Delay against false-alarm rate as one detector parameter varies, on the same traces.

    Parameters
    ----------
    holds_for : callable
        ``holds_for(value)`` gives the holds (N, T, M) of the detector with the parameter at
        ``value`` — e.g. ``lambda c: belief_holds(belief, c)`` for the threshold, or a replay of
        recorded log-likelihoods by :func:`dcgame.changedetection.replay.replay_holds`.
    values : iterable
    modes : array (N, T)

    Returns
    -------
    dict of arrays, one entry per value
        ``value``, ``delay_median``, ``delay_mean`` (over detected switches),
        ``missed_fraction``, ``preheld_fraction``, ``false_alarms_per_1000``.
    """
    rows: list[tuple[float, ...]] = []
    values = list(values)
    for value in values:
        summary = summarise(*detection_records(holds_for(value), modes))
        n = summary.n_switches
        missed = summary.n_missed / n if n else np.nan
        preheld = summary.n_preheld / n if n else np.nan
        rows.append(
            (summary.delay_median, summary.delay_mean, missed, preheld, summary.false_alarms_per_1000)
        )
    table = np.array(rows, dtype=float).reshape(len(values), 5)
    return {
        "value": np.asarray(values),
        "delay_median": table[:, 0],
        "delay_mean": table[:, 1],
        "missed_fraction": table[:, 2],
        "preheld_fraction": table[:, 3],
        "false_alarms_per_1000": table[:, 4],
    }
