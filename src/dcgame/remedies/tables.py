"""Tables of the remedies study: the runs, the summary with bootstrap intervals, and the verdict.

Pure functions over pandas frames (no I/O):

- :func:`remedies_runs`: the one runner's runs and delays tables of the study's scenarios →
  ``remedies_runs`` (one row per seed × remedy × parameters × schedule × r_s), with the relative
  costs normalised by the same seed's remedy-free run at the baseline r_s (paper: 0.25) on the
  same schedule;
- :func:`remedies_summary`: per (remedy, params, schedule, r_s), medians with percentile-bootstrap
  intervals (:func:`dcgame.experiment.stats.median_ci`), the missed share, false alarms per 1,000
  steps, and the diverged runs counted (never a NaN in a median);
- :func:`verdict`: per r_s, which remedy restores the baseline loop's detection delay at the lowest
  extra LQ cost, with its interval, or that none does.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from ..errors import DcgameError
from ..experiment.stats import DEFAULT_RESAMPLES, median_ci
from .study import NONE

__all__ = [
    "remedy_delays",
    "RUN_COLUMNS",
    "SUMMARY_COLUMNS",
    "SUMMARY_EXTRA_COLUMNS",
    "REMEDIES_BOOTSTRAP_SEED",
    "remedies_runs",
    "remedies_summary",
    "restoring",
    "verdict",
]

#: Seed of the bootstrap Generator; every interval is drawn from a fresh Generator with this seed,
#: so an interval depends only on its own group's values (identical values, identical interval).
REMEDIES_BOOTSTRAP_SEED = 20261218

RUN_COLUMNS = [
    "seed", "remedy", "params", "schedule", "H", "beta", "r_s",
    "J_total", "lq_cost", "control_energy", "probe_energy",
    "state_cost_pct", "lq_cost_pct", "extra_lq_pct",
    "aggregate_delay", "n_switches", "failed_switches", "false_alarms", "steps",
    "diverged_at", "baseline_diverged", "preheld_switches",
]  # fmt: skip

#: The columns issue 11 specifies, in its order.
SUMMARY_COLUMNS = [
    "remedy", "params", "schedule", "r_s", "n_seeds",
    "state_cost_median", "state_cost_ci_low", "state_cost_ci_high",
    "lq_cost_median", "probe_energy_median",
    "delay_median", "delay_ci_low", "delay_ci_high",
    "missed_share", "false_alarms_per_1000",
]  # fmt: skip
#: Appended after them: diverged runs (left out of every statistic), runs whose baseline diverged
#: (no relative cost), the mean delay, and the paired extra LQ cost the verdict ranks by.
SUMMARY_EXTRA_COLUMNS = [
    "n_diverged", "n_baseline_diverged", "delay_mean",
    "extra_lq_median", "extra_lq_ci_low", "extra_lq_ci_high",
    "switches", "detected_share", "preheld_share",
    "switch_delay_q25", "switch_delay_median", "switch_delay_q75",
]  # fmt: skip
#: A remedy-free loop at the baseline r_s that leaves more of its switches undetected (missed or
#: pre-held) than this has no detection to restore: the verdict says so and ranks by missed share.
UNDETECTED_LEVEL = 0.5

_KEY = ["remedy", "params", "schedule", "r_s"]


def remedies_runs(
    runs: pd.DataFrame,
    delays: pd.DataFrame,
    design: pd.DataFrame,
    *,
    baseline_r_s: float,
    horizon: int,
) -> pd.DataFrame:
    """The study's runs table from the one runner's runs and delays.

    Relative costs (percent), per seed and schedule, against the remedy-free run (``remedy`` =
    ``none``) at ``baseline_r_s``:

    - ``state_cost_pct`` = 100·(J_total / J_total(none, baseline)), exactly 100 at the baseline;
    - ``lq_cost_pct`` = 100·LQ / LQ(none, baseline), LQ = Σ xᵀQ_θx + uᵀRu;
    - ``extra_lq_pct`` = 100·(LQ − LQ(none, same r_s)) / LQ(none, baseline): what the remedy adds
      to the LQ cost at the same control weight, in percent of the baseline's.

    A diverged run has NaN costs; ``baseline_diverged`` flags rows whose baseline diverged (their
    relative costs are NaN too). ``n_switches`` counts the run's switches, ``steps`` is T.

    Parameters
    ----------
    runs : DataFrame
        One row per (seed, scenario, r_s) with J_total, lq_cost, control_energy, probe_energy,
        n_false_alarms, aggregate_delay, failed_switches, diverged_at (the runner's runs table of
        scenarios carrying :class:`~dcgame.remedies.costs.CostMetrics`); ``false_alarms`` is
        ``n_false_alarms`` as a float, NaN for a diverged run.
    delays : DataFrame
        One row per switch (seed, scenario, r_s, …).
    design : DataFrame
        scenario → remedy, params, schedule (:func:`~dcgame.remedies.study.remedy_scenarios`).
    """
    for name in ("seed", "scenario", "r_s", "J_total", "lq_cost", "control_energy", "probe_energy",
                 "n_false_alarms", "aggregate_delay", "failed_switches", "diverged_at"):  # fmt: skip
        if name not in runs.columns:
            raise DcgameError(f"runs: missing column {name!r}")
    unknown = set(runs["scenario"]) - set(design["scenario"])
    if unknown:
        raise DcgameError(f"runs: scenario {sorted(unknown)[0]!r} is not in the design")
    # The runner's ``schedule`` is the schedule's kind; here it is the base scenario's name.
    frame = runs.drop(columns=["schedule"], errors="ignore").merge(
        design, on="scenario", how="left", validate="many_to_one"
    )
    if "n_switches" not in frame:  # runs of an older runner: counted from the delay rows
        counts = delays.groupby(["seed", "scenario", "r_s"], sort=False).size().rename("n_switches")
        frame = frame.join(counts, on=["seed", "scenario", "r_s"])
    frame["n_switches"] = frame["n_switches"].fillna(0).astype(np.int64)
    if "preheld_switches" not in frame:
        frame["preheld_switches"] = 0
    frame["preheld_switches"] = frame["preheld_switches"].fillna(0).astype(np.int64)
    frame["steps"] = np.int64(horizon)
    frame["false_alarms"] = frame["n_false_alarms"].to_numpy(dtype=float, na_value=np.nan)
    diverged = frame["diverged_at"].to_numpy(dtype=float) >= 0  # <NA> (not diverged) becomes NaN
    none = frame[frame["remedy"] == NONE]
    if none.empty:
        raise DcgameError("runs: no remedy-free rows (remedy 'none') to normalise by")
    base = none[none["r_s"] == baseline_r_s].set_index(["seed", "schedule"])
    same = none.set_index(["seed", "schedule", "r_s"])
    at_base = pd.MultiIndex.from_frame(frame[["seed", "schedule"]])
    at_same = pd.MultiIndex.from_frame(frame[["seed", "schedule", "r_s"]])
    J0 = base["J_total"].reindex(at_base).to_numpy(dtype=float)
    L0 = base["lq_cost"].reindex(at_base).to_numpy(dtype=float)
    L_same = same["lq_cost"].reindex(at_same).to_numpy(dtype=float)
    J = frame["J_total"].to_numpy(dtype=float)
    L = frame["lq_cost"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        frame["state_cost_pct"] = 100.0 * (J / J0)  # the baseline is exactly 100
        frame["lq_cost_pct"] = 100.0 * (L / L0)
        frame["extra_lq_pct"] = 100.0 * ((L - L_same) / L0)
    base_diverged = base["diverged_at"].reindex(at_base).to_numpy(dtype=float) >= 0
    frame["baseline_diverged"] = base_diverged | ~np.isfinite(J0)
    for name in ("J_total", "lq_cost", "control_energy", "probe_energy", "false_alarms", "aggregate_delay"):
        frame.loc[diverged, name] = np.nan
    return frame[RUN_COLUMNS].reset_index(drop=True)


def _ci(values: np.ndarray, seed: int, n_resamples: int) -> tuple[float, float, float]:
    """(median, low, high) over finite values; NaN for none. A fresh Generator per call."""
    values = values[np.isfinite(values)]
    if not values.size:
        return np.nan, np.nan, np.nan
    low, high = median_ci(values, rng=np.random.default_rng(seed), n_resamples=n_resamples)[0]
    return float(np.median(values)), float(low), float(high)


def remedy_delays(delays: pd.DataFrame, design: pd.DataFrame) -> pd.DataFrame:
    """The runner's delay rows (one per switch, with ``outcome``) labelled by remedy, params and
    schedule through the study's design (scenario → remedy, params, schedule)."""
    frame = delays.drop(columns=["schedule"], errors="ignore")
    return frame.merge(design, on="scenario", how="left", validate="many_to_one")


def remedies_summary(
    runs: pd.DataFrame,
    *,
    delays: pd.DataFrame | None = None,
    bootstrap_seed: int = REMEDIES_BOOTSTRAP_SEED,
    n_resamples: int = DEFAULT_RESAMPLES,
) -> pd.DataFrame:
    """``remedies_summary``: one row per (remedy, params, schedule, r_s), in first-appearance order.

    Over the group's seeds (``n_seeds``), leaving out diverged runs (counted in ``n_diverged``)
    and, for relative costs, runs whose baseline diverged (``n_baseline_diverged``):

    - ``state_cost_*``: median of ``state_cost_pct`` with its 95 % percentile-bootstrap interval;
    - ``lq_cost_median``: median of ``lq_cost_pct``; ``probe_energy_median``: of Σ‖δ_k‖²;
    - ``delay_*``: median (and interval) of the aggregated delay over the runs whose every switch
      was detected (none missed or pre-held, :mod:`dcgame.metrics`); ``delay_mean`` its mean. NaN
      where the schedule has no switch or no run detected them all (never a delay of 0);
    - ``missed_share``, ``preheld_share``, ``detected_share``: missed, pre-held and detected
      switches / ``switches``, pooled over the runs (NaN without switches);
    - ``false_alarms_per_1000``: 1000·Σ false alarms / Σ steps;
    - ``switch_delay_q25/median/q75``: with ``delays`` (:func:`remedy_delays`), quartiles (linear
      interpolation) of the delays of the **detected** switches pooled over the group's runs
      (:mod:`dcgame.metrics`; empty when none was detected, or without ``delays``);
    - ``extra_lq_*``: median (and interval) of the paired ``extra_lq_pct``.

    Every interval comes from ``numpy.random.default_rng(bootstrap_seed)`` drawn afresh, so it is
    a function of its own values only.
    """
    detected: dict[tuple, np.ndarray] = {}
    if delays is not None and len(delays):
        hits = delays[delays["outcome"] == "detected"] if "outcome" in delays else delays[~delays["failed"]]
        for key, d in hits.groupby(_KEY, sort=False):
            detected[key] = d["delay"].to_numpy(dtype=float)
    rows = []
    for key, g in runs.groupby(_KEY, sort=False):
        diverged = g["diverged_at"].to_numpy(dtype=float) >= 0
        ok = ~diverged
        rel_ok = ok & ~g["baseline_diverged"].to_numpy(dtype=bool)
        switches = g["n_switches"].to_numpy()[ok]
        failed = g["failed_switches"].to_numpy(dtype=float)[ok]
        preheld = g["preheld_switches"].to_numpy(dtype=float)[ok]
        delay = g["aggregate_delay"].to_numpy(dtype=float)
        with_switch = switches.sum() > 0
        # the aggregate is NaN for a run with a switch missed or pre-held (and without a switch)
        delay_ok = delay[ok & np.isfinite(delay)] if with_switch else np.zeros(0)
        state = _ci(g["state_cost_pct"].to_numpy(dtype=float)[rel_ok], bootstrap_seed, n_resamples)
        lq = g["lq_cost_pct"].to_numpy(dtype=float)[rel_ok]
        extra = _ci(g["extra_lq_pct"].to_numpy(dtype=float)[rel_ok], bootstrap_seed, n_resamples)
        d = _ci(delay_ok, bootstrap_seed, n_resamples)
        probe = g["probe_energy"].to_numpy(dtype=float)[ok]
        steps = g["steps"].to_numpy(dtype=float)[ok].sum()
        alarms = g["false_alarms"].to_numpy(dtype=float)[ok].sum()
        lq = lq[np.isfinite(lq)]
        probe = probe[np.isfinite(probe)]
        rows.append({
            **dict(zip(_KEY, key)), "n_seeds": len(g),
            "state_cost_median": state[0], "state_cost_ci_low": state[1], "state_cost_ci_high": state[2],
            "lq_cost_median": float(np.median(lq)) if lq.size else np.nan,
            "probe_energy_median": float(np.median(probe)) if probe.size else np.nan,
            "delay_median": d[0], "delay_ci_low": d[1], "delay_ci_high": d[2],
            "missed_share": float(failed.sum() / switches.sum()) if with_switch else np.nan,
            "false_alarms_per_1000": 1000.0 * alarms / steps if steps else np.nan,
            "n_diverged": int(diverged.sum()), "n_baseline_diverged": int((ok & ~rel_ok).sum()),
            "delay_mean": float(np.mean(delay_ok)) if delay_ok.size else np.nan,
            "extra_lq_median": extra[0], "extra_lq_ci_low": extra[1], "extra_lq_ci_high": extra[2],
            "switches": int(switches.sum()),
            "detected_share": (float(1.0 - (failed.sum() + preheld.sum()) / switches.sum())
                               if with_switch else np.nan),
            "preheld_share": float(preheld.sum() / switches.sum()) if with_switch else np.nan,
            **_quartiles(detected.get(key, np.zeros(0))),
        })  # fmt: skip
    return pd.DataFrame(rows, columns=[*SUMMARY_COLUMNS, *SUMMARY_EXTRA_COLUMNS])


def _quartiles(values: np.ndarray) -> dict[str, float]:
    values = values[np.isfinite(values)]
    q = np.quantile(values, [0.25, 0.5, 0.75]) if values.size else np.full(3, np.nan)
    return {"switch_delay_q25": q[0], "switch_delay_median": q[1], "switch_delay_q75": q[2]}


def restoring(
    summary: pd.DataFrame, schedule: str, r_s: float, baseline_r_s: float, *, exclude: Sequence[str] = ()
) -> pd.DataFrame:
    """The summary rows of ``schedule`` at ``r_s`` that *restore detection*: a median delay at
    most the remedy-free loop's at ``baseline_r_s`` (and that have one) **and** a share of
    undetected switches (missed or pre-held) at most that loop's; cheapest extra LQ cost first
    (stable). Rows of the remedies named in ``exclude`` (bounds such as the MJLS oracle) are
    left out."""
    rows = summary[summary["schedule"] == schedule]
    target = rows[(rows["remedy"] == NONE) & (rows["r_s"] == baseline_r_s)]
    if target.empty or not np.isfinite(target["delay_median"].iloc[0]):
        return rows.iloc[0:0]
    at = rows[(rows["r_s"] == r_s) & np.isfinite(rows["delay_median"]) & ~rows["remedy"].isin(list(exclude))]
    ok = at[(at["delay_median"] <= target["delay_median"].iloc[0])
            & (_undetected(at) <= _undetected(target).iloc[0])]  # fmt: skip
    return ok.sort_values("extra_lq_median", kind="stable")


def _undetected(rows: pd.DataFrame) -> pd.Series:
    """Missed plus pre-held share (a summary of an older version: the missed share alone)."""
    preheld = rows["preheld_share"] if "preheld_share" in rows else 0.0
    return rows["missed_share"] + preheld


def _interval(median: float, low: float, high: float, unit: str = "") -> str:
    return f"{median:.3g}{unit} [{low:.3g}, {high:.3g}]"


def _pct(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{100.0 * value:.0f}%"


def _detection(row: pd.Series) -> str:
    return f"missed {_pct(row.missed_share)}, pre-held {_pct(row.get('preheld_share', 0.0))}"


def _ranked_by_detection(summary: pd.DataFrame, schedule: str, exclude: Sequence[str]) -> list[str]:
    """Per r_s, the candidates ranked by undetected share (missed + pre-held), then extra LQ cost."""
    lines = []
    rows = summary[(summary["schedule"] == schedule) & ~summary["remedy"].isin(list(exclude))]
    for r_s in dict.fromkeys(rows["r_s"]):
        at = rows[rows["r_s"] == r_s].assign(_undetected=lambda f: _undetected(f))
        at = at.sort_values(["_undetected", "extra_lq_median"], kind="stable")
        best = at.iloc[0]
        none = at[at["remedy"] == NONE]
        free = f"remedy-free: {_detection(none.iloc[0])}" if len(none) else "no remedy-free row"
        delay = (
            f"delay {_interval(best.delay_median, best.delay_ci_low, best.delay_ci_high)} steps"
            if np.isfinite(best.delay_median) else "no run with every switch detected"
        )  # fmt: skip
        extra = _interval(best.extra_lq_median, best.extra_lq_ci_low, best.extra_lq_ci_high, " %")
        lines.append(f"  r_s = {r_s:g}: fewest undetected: {_name(best)} ({_detection(best)}; {delay}; "
                     f"extra LQ cost {extra}); {free}")  # fmt: skip
    return lines


def verdict(
    summary: pd.DataFrame,
    *,
    baseline_r_s: float,
    schedules: Sequence[str] | None = None,
    exclude: Sequence[str] = (),
) -> list[str]:
    """Stdout lines: for each schedule with switches and each r_s, which remedy restores the
    detection of the remedy-free loop at ``baseline_r_s`` at the lowest extra LQ cost — or that
    none does.

    "Restores" (:func:`restoring`) means a median aggregated delay at most the baseline loop's
    **and** no larger share of undetected (missed or pre-held) switches; among those, the lowest
    median paired extra LQ cost wins (the remedy-free row counts, at extra cost 0: then no remedy
    is needed). Each line also gives the winner's median relative state cost, against the 100 %
    of simply lowering r_s to the baseline. When the baseline loop itself leaves more than
    :data:`UNDETECTED_LEVEL` of its switches undetected, there is no detection to restore: the
    verdict says so first and ranks the remedies by undetected share, then extra LQ cost. A
    schedule without switches gets one line saying so. Remedies named in ``exclude`` are bounds,
    not candidates (the MJLS oracle reads the true mode).
    """
    lines = []
    names = schedules or list(dict.fromkeys(summary["schedule"]))
    for schedule in names:
        rows = summary[summary["schedule"] == schedule]
        base = rows[(rows["remedy"] == NONE) & (rows["r_s"] == baseline_r_s)]
        if base.empty:
            lines.append(f"{schedule}: no remedy-free run at r_s = {baseline_r_s:g}, no verdict")
            continue
        b = base.iloc[0]
        if not np.isfinite(b.missed_share):
            lines.append(f"{schedule}: no switch (fixed schedule), nothing to detect, no verdict")
            continue
        if _undetected(base).iloc[0] > UNDETECTED_LEVEL or not np.isfinite(b.delay_median):
            lines.append(
                f"{schedule}: the switches were not detected: the remedy-free loop at r_s = {baseline_r_s:g} "
                f"leaves {_pct(_undetected(base).iloc[0])} of them undetected ({_detection(b)}), so there "
                "is no detection delay to restore; remedies ranked by undetected share, then extra LQ cost"
            )
            lines += _ranked_by_detection(summary, schedule, exclude)
            continue
        target = _interval(b.delay_median, b.delay_ci_low, b.delay_ci_high)
        lines.append(
            f"{schedule}: target = the remedy-free delay at r_s = {baseline_r_s:g}, median {target} steps, "
            f"{_detection(b)}"
        )
        for r_s in dict.fromkeys(rows["r_s"]):
            if r_s == baseline_r_s:
                continue
            none = rows[(rows["remedy"] == NONE) & (rows["r_s"] == r_s)]
            if none.empty:
                free = "no remedy-free row"
            else:
                n = none.iloc[0]
                delay = _interval(n.delay_median, n.delay_ci_low, n.delay_ci_high)
                free = f"remedy-free {delay}, {_detection(n)}"
            ok = restoring(summary, schedule, r_s, baseline_r_s, exclude=exclude)
            if ok.empty:
                at = rows[(rows["r_s"] == r_s) & ~rows["remedy"].isin(list(exclude))]
                at = at.assign(_undetected=lambda f: _undetected(f))
                best = at.sort_values(["_undetected", "delay_median"], kind="stable").iloc[0]
                lines.append(
                    f"  r_s = {r_s:g}: no remedy restores it ({free}; best: {_name(best)} "
                    f"{_interval(best.delay_median, best.delay_ci_low, best.delay_ci_high)}, "
                    f"{_detection(best)}); lowering r_s to {baseline_r_s:g} does"
                )
                continue
            w = ok.iloc[0]
            extra = _interval(w.extra_lq_median, w.extra_lq_ci_low, w.extra_lq_ci_high, " %")
            state = _interval(w.state_cost_median, w.state_cost_ci_low, w.state_cost_ci_high, " %")
            cost = f"extra LQ cost {extra}, state cost {state}"
            if (ok["remedy"] == NONE).any():
                line = f"  r_s = {r_s:g}: no remedy needed, the remedy-free loop keeps it ({free})"
                if w.remedy != NONE:  # a remedy that keeps it too, and lowers the LQ cost
                    line += f"; {_name(w)} keeps it too at lower LQ cost ({cost})"
                lines.append(line)
                continue
            lines.append(
                f"  r_s = {r_s:g}: {_name(w)} restores it, delay "
                f"{_interval(w.delay_median, w.delay_ci_low, w.delay_ci_high)}, {_detection(w)} ({free}), "
                f"{cost} (lowering r_s to {baseline_r_s:g}: 100 %)"
            )
    return lines


def _name(row: pd.Series) -> str:
    return f"{row.remedy}({row.params})" if row.params else str(row.remedy)
