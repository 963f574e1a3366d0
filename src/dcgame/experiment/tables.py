"""Tables of an experiment: engine output → tidy pandas frames, summaries and the paper's column sets.

:func:`tabulate` turns one engine batch into ``runs`` (one row per trajectory) and ``delays``
(one row per switch); :func:`summarise_part2` gives the per (scenario, r_s) quartiles, bootstrap
intervals and reversal shares; :func:`table_columns` picks the columns of each output table;
:class:`PartResult` holds the raw tables of one part.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ..engine import SimulationResult
from ..errors import DcgameError
from ..metrics import MISSED, PREHELD, outcome_names, relative_cost
from .stats import CI_COLUMNS, DEFAULT_RESAMPLES, PART2_BOOTSTRAP_SEED, summarise_part2_ci

if TYPE_CHECKING:
    from .spec import PartConfig

__all__ = [
    "SweepResult",
    "tabulate",
    "PART1_COST_COLUMNS",
    "PART1_DELAY_COLUMNS",
    "SUMMARY_COLUMNS",
    "PART2_SUMMARY_COLUMNS",
    "PART2_RUN_COLUMNS",
    "EXTRA_COLUMNS",
    "DIVERGENCE_COLUMNS",
    "part1_tables",
    "part2_tables",
    "summarise_part2",
    "summarise_runs",
    "table_columns",
    "reversal_report",
    "PaperTables",
    "PartResult",
    "SWITCH_COLUMNS",
    "DETECTOR_TABLE_COLUMNS",
    "split_detector_labels",
    "switch_pooled",
    "switch_summary",
    "SUMMARY_DETECTION_COLUMNS",
    "UNDETECTED_FLAG_SHARE",
    "summarise_detectors",
    "detector_table",
]

PAPER_BASELINE_R_S = 0.25

PART1_COST_COLUMNS = ["scenario", "schedule", "H", "beta", "r_s", "J_total", "relative_cost_pct",
                      "aggregate_delay", "E_pi", "E_K"]  # fmt: skip
PART1_DELAY_COLUMNS = ["scenario", "beta", "H", "r_s", "switch_time", "direction", "delay", "failed",
                       "outcome"]  # fmt: skip
SUMMARY_COLUMNS = ["scenario", "r_s", "n_seeds", "cost_q25", "cost_median", "cost_q75",
                   "delay_q25", "delay_median", "delay_q75", "delay_failures"]  # fmt: skip
PART2_SUMMARY_COLUMNS = [*SUMMARY_COLUMNS, *CI_COLUMNS]
#: Switch-pooled detection columns of every summary (:func:`switch_summary`; the outcome of a
#: switch as :mod:`dcgame.metrics` defines it), pooled over the switches of a (scenario, r_s).
SWITCH_COLUMNS = ["switches", "runs_without_switch", "detected_share", "preheld_share", "missed_share",
                  "switch_delay_q25", "switch_delay_median", "switch_delay_q75",
                  "false_alarms_per_1000", "arl0"]  # fmt: skip
#: What every summary appends to the paper's columns: the switch-pooled columns and the
#: noise-only reference of the reversal share (:func:`~dcgame.experiment.stats.reversal_table`).
SUMMARY_DETECTION_COLUMNS = [*SWITCH_COLUMNS, "reversal_share_noise"]
PART2_RUN_COLUMNS = ["seed", "scenario", "beta", "H", "r_s", "J_total", "relative_cost_pct",
                     "aggregate_delay", "failed_switches"]  # fmt: skip


@dataclass
class SweepResult:
    """Tidy tables of a sweep.

    Attributes
    ----------
    runs : DataFrame
        One row per (seed, scenario, r_s): seed, scenario, schedule, H, beta, r_s, J_total,
        relative_cost_pct, aggregate_delay, failed_switches, E_pi, E_K.
    delays : DataFrame
        One row per (seed, scenario, r_s, switch): seed, scenario, beta, H, r_s, switch_time,
        direction, delay, failed.
    """

    runs: pd.DataFrame
    delays: pd.DataFrame


def baseline_rows(seed: np.ndarray, scenario: np.ndarray, is_baseline: np.ndarray) -> np.ndarray:
    """For each row, the position of the row of its (seed, scenario) where ``is_baseline``, or −1.

    Raises
    ------
    DcgameError
        If a (seed, scenario) has two baseline rows.
    """
    seed_code, seeds = pd.factorize(seed)
    scenario_code, scenarios = pd.factorize(scenario)
    key = seed_code.astype(np.int64) * len(scenarios) + scenario_code  # one integer per pair
    where = np.flatnonzero(is_baseline)
    if len(np.unique(key[where])) != len(where):
        raise DcgameError("runs: two baseline rows for one (seed, scenario)")
    position = np.full(len(seeds) * len(scenarios), -1, dtype=np.int64)
    position[key[where]] = where
    return position[key]


def _direction_labels(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """``"i->j"`` per switch, from a table of the (i, j) pairs that occur (formatting each row's
    integers in Python took ~4 ms a chunk of 50 paper seeds)."""
    if before.size == 0:
        return np.array([], dtype=object)
    width = int(after.max()) + 1
    codes, which = np.unique(np.asarray(before, dtype=np.int64) * width + after, return_inverse=True)
    table = np.array([f"{a}->{b}" for a, b in zip(codes // width, codes % width)], dtype=object)
    return table[which.reshape(-1)]


def tabulate(labels: pd.DataFrame, result: SimulationResult, baseline_r_s: float) -> SweepResult:
    """Turn engine output into the tidy tables of :class:`SweepResult`.

    Parameters
    ----------
    labels : DataFrame
        One row per trajectory of the batch (seed, scenario, schedule, H, beta, r_s), as
        :meth:`Sweep.batch` returns it.
    result : SimulationResult
        The engine's output for that batch (it carries the modes before and after each switch).
    baseline_r_s : float
        The r_s each relative cost is normalised by, within its seed and scenario.

    ``runs`` gets ``baseline_diverged``: True where the baseline run of the row's seed and
    scenario diverged (the baseline row itself included). Its relative cost is then NaN (there
    is nothing to normalise by), and the summaries leave it out and count it.
    """
    runs = labels.copy()
    runs["J_total"] = result.J_total
    base = baseline_rows(labels["seed"].to_numpy(), labels["scenario"].to_numpy(),
                         labels["r_s"].to_numpy() == baseline_r_s)  # fmt: skip
    found = base >= 0
    J_base = np.where(found, np.asarray(result.J_total, dtype=float)[base], np.nan)
    # A row without a baseline counts as one whose baseline diverged: nothing to normalise by.
    base_diverged = ~found | np.asarray(result.diverged, dtype=bool)[base]
    runs["relative_cost_pct"] = np.where(base_diverged, np.nan, relative_cost(result.J_total, J_base))
    runs["baseline_diverged"] = base_diverged
    runs["aggregate_delay"] = result.aggregate_delay
    runs["failed_switches"] = result.failed_switches
    runs["preheld_switches"] = result.preheld_switches
    runs["n_switches"] = np.asarray(result.n_switches, dtype=np.int64)
    runs["E_pi"] = result.E_pi
    runs["E_K"] = result.E_K

    row, col = np.nonzero(np.arange(result.delays.shape[1])[None, :] < result.n_switches[:, None])
    times = result.switch_times[row, col]
    before = result.switch_from[row, col]
    after = result.switch_to[row, col]
    outcome = result.outcomes[row, col]
    # a pre-held switch is not a detection: no delay (dcgame.metrics)
    delay_values = np.where(outcome == PREHELD, np.nan, result.delays[row, col])
    delays = pd.DataFrame({
        "seed": labels["seed"].to_numpy()[row],
        "scenario": labels["scenario"].to_numpy()[row],
        "beta": labels["beta"].to_numpy()[row],
        "H": labels["H"].array[row],
        "r_s": labels["r_s"].to_numpy()[row],
        "switch_time": times,
        "direction": list(_direction_labels(before, after)),
        "delay": delay_values,
        # a diverged run's delays are NaN because it stopped: not a failed detection
        "failed": outcome == MISSED,
        "outcome": list(outcome_names(outcome)),
    })  # fmt: skip
    return SweepResult(runs=runs, delays=delays)


def part1_tables(result: SweepResult) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``part1_costs`` and ``part1_delays`` tables from a Part I sweep result."""
    costs = result.runs[PART1_COST_COLUMNS].reset_index(drop=True)
    delays = result.delays[PART1_DELAY_COLUMNS].reset_index(drop=True)
    return costs, delays


def summarise_part2(
    runs: pd.DataFrame,
    *,
    delays: pd.DataFrame | None = None,
    horizon: int | None = None,
    bootstrap_seed: int | None = PART2_BOOTSTRAP_SEED,
    n_resamples: int = DEFAULT_RESAMPLES,
    fixed: str | None = None,
    baseline_r_s: float = PAPER_BASELINE_R_S,
) -> pd.DataFrame:
    """``part2_summary``: per (scenario, r_s), quartiles across seeds, intervals and reversals.

    - ``cost_q25, cost_median, cost_q75``: quartiles (linear interpolation) of the relative
      cost over the seeds whose run did not diverge;
    - ``delay_q25, delay_median, delay_q75``: quartiles of the aggregated delay (the paper's
      T_det^agg) over the seeds whose every switch was detected (and not diverged); empty for a
      (scenario, r_s) without any switch (a fixed schedule), never 0. ``delay_failures`` is the
      number of seeds with at least one switch missed or pre-held, ``n_diverged`` the number
      whose run diverged (``diverged_at`` ≥ 0, if that column is present). A quantile over no
      seeds is NaN.
    - with ``delays`` and ``horizon``: the switch-pooled :data:`SWITCH_COLUMNS`
      (:func:`switch_summary`) and ``reversal_share_noise`` (:func:`~dcgame.experiment.stats.
      reversal_table`) after the other columns.
    - ``n_baseline_diverged``: the seeds whose relative cost is undefined because the baseline
      run of their seed and scenario diverged (``baseline_diverged``, if that column is
      present; at the baseline r_s these are the diverged seeds themselves). They are left out
      of the cost quartiles and intervals, so a median is never taken over a NaN or an inf.
    - with ``bootstrap_seed`` (default :data:`~dcgame.stats.PART2_BOOTSTRAP_SEED`): the
      columns :data:`~dcgame.stats.CI_COLUMNS` of :func:`~dcgame.stats.summarise_part2_ci` —
      percentile-bootstrap intervals of both medians and the share of seeds whose fixed-mode
      ordering reverses. ``None`` leaves them out.

    Parameters
    ----------
    runs : DataFrame
        One row per (seed, scenario, r_s) with relative_cost_pct and aggregate_delay.
    fixed : str, optional
        The fixed-mode scenario the reversal share refers to; default the first scenario whose
        ``schedule`` is ``fixed`` (``fixed_beta1`` in the paper).
    """
    rows = []
    with_switch_count = "n_switches" in runs
    for (scenario, r_s), group in runs.groupby(["scenario", "r_s"], sort=False):
        diverged = (
            group["diverged_at"].to_numpy(dtype=float) >= 0
            if "diverged_at" in group
            else np.zeros(len(group), dtype=bool)
        )
        base_lost = (
            group["baseline_diverged"].to_numpy(dtype=bool)
            if "baseline_diverged" in group
            else np.zeros(len(group), dtype=bool)
        )
        cost = group["relative_cost_pct"].to_numpy(dtype=float)
        cost = cost[np.isfinite(cost) & ~diverged & ~base_lost]
        delay = group["aggregate_delay"].to_numpy(dtype=float)
        ok = delay[np.isfinite(delay) & ~diverged]
        # without the switch counts (tables of an older version), a NaN delay is a failure
        switched = group["n_switches"].to_numpy(dtype=float) > 0 if with_switch_count else True
        cq = np.quantile(cost, [0.25, 0.5, 0.75]) if cost.size else np.full(3, np.nan)
        dq = np.quantile(ok, [0.25, 0.5, 0.75]) if ok.size else np.full(3, np.nan)
        rows.append({
            "scenario": scenario, "r_s": r_s, "n_seeds": len(group),
            "cost_q25": cq[0], "cost_median": cq[1], "cost_q75": cq[2],
            "delay_q25": dq[0], "delay_median": dq[1], "delay_q75": dq[2],
            "delay_failures": int(np.sum(np.isnan(delay) & ~diverged & switched)),
            "n_diverged": int(np.sum(diverged)),
            "n_baseline_diverged": int(np.sum(base_lost)),
        })  # fmt: skip
    summary = pd.DataFrame(rows, columns=[*SUMMARY_COLUMNS, "n_diverged", "n_baseline_diverged"])
    if bootstrap_seed is not None:
        if fixed is None:
            fixed_rows = runs.loc[runs["schedule"] == "fixed", "scenario"] if "schedule" in runs else []
            fixed = next(iter(fixed_rows), "fixed_beta1")
        summary = summarise_part2_ci(
            runs, rng=np.random.default_rng(bootstrap_seed), n_resamples=n_resamples, fixed=fixed,
            baseline_r_s=baseline_r_s, summary=summary,
        )  # fmt: skip
    if delays is not None and horizon is not None:
        pooled = switch_summary(runs, delays, horizon)
        where = pd.MultiIndex.from_arrays([summary["scenario"], summary["r_s"]])
        pooled = pooled.reindex(where)
        for column in SWITCH_COLUMNS:
            summary[column] = pooled[column].to_numpy()
    return summary


def part2_tables(result: SweepResult, horizon: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``part2_runs`` and ``part2_summary`` tables from a Part II sweep result over T = ``horizon``
    steps (the summary: the paper's columns, then the switch-pooled ones)."""
    runs = result.runs[PART2_RUN_COLUMNS].reset_index(drop=True)
    summary = summarise_part2(result.runs, delays=result.delays, horizon=horizon)
    return runs, summary[PART2_SUMMARY_COLUMNS + SUMMARY_DETECTION_COLUMNS]


@dataclass
class PaperTables:
    """The tables of ``dcgame reproduce``: four CSV tables, and the large Part II tables in full.

    ``part2_runs_full`` has every column of a sweep's runs (schedule, E_pi, E_K …) and
    ``part2_delays`` one row per (seed, scenario, r_s, switch); both go to Parquet.
    """

    part1_costs: pd.DataFrame
    part1_delays: pd.DataFrame
    part2_runs: pd.DataFrame
    part2_summary: pd.DataFrame
    part2_runs_full: pd.DataFrame | None = None
    part2_delays: pd.DataFrame | None = None


def reversal_report(
    costs: pd.DataFrame,
    value: str = "relative_cost_pct",
    fixed: str = "fixed_beta1",
    baseline_r_s: float = PAPER_BASELINE_R_S,
    scenarios: Sequence[str] | None = None,
) -> list[str]:
    """Lines saying, per switching scenario, at which r_s the fixed-mode cost ordering reverses.

    The ordering reverses at r_s when the fixed-mode relative cost is ≥ 100% there but the
    switching scenario's is < 100% (a less aggressive controller beats the baseline).
    """
    table = costs.set_index(["scenario", "r_s"])[value]
    lines = []
    names = scenarios or [s for s in costs["scenario"].unique() if s != fixed]
    for name in names:
        reversed_at = [
            r for r in sorted(set(costs["r_s"])) if r != baseline_r_s
            and table.get((fixed, r), np.nan) >= 100.0 and table.get((name, r), np.nan) < 100.0
        ]  # fmt: skip
        if reversed_at:
            lines.append(f"{name}: reverses at r_s = {', '.join(f'{r:g}' for r in reversed_at)}")
        else:
            lines.append(f"{name}: no reversal")
    return lines


EXTRA_COLUMNS = {
    "costs": ["diverged_at"],
    "runs": ["E_pi", "E_K", "diverged_at"],
    "summary": ["n_diverged"],
    "delays": [],
}
# Added to either column set as soon as some run diverged (a divergence is never hidden).
DIVERGENCE_COLUMNS = {
    "costs": ["diverged_at", "baseline_diverged"],
    "runs": ["diverged_at", "baseline_diverged"],
    "summary": ["n_diverged", "n_baseline_diverged"],
    "delays": [],
}


def summarise_runs(
    runs: pd.DataFrame, *, baseline_r_s: float, delays: pd.DataFrame | None = None, horizon: int | None = None
) -> pd.DataFrame:
    """Per (scenario, r_s): quartiles, bootstrap intervals, reversal shares, divergence counted.

    The paper's ``part2_summary`` (:func:`dcgame.studies.paper.summarise_part2`), which leaves
    diverged runs out of the quartiles and counts them in ``n_diverged``.

    Parameters
    ----------
    runs : DataFrame
        One row per (seed, scenario, r_s).
    baseline_r_s : float
        The study's r_base (``controller.baseline_r_s``): its rows get no reversal count
        (``<NA>``), since the relative cost is 100 % there by construction. Required: a default
        would silently count reversals at a baseline other than the paper's 0.25.
    delays, horizon : optional
        The part's delay rows and T: with them, the switch-pooled columns are appended.
    """
    return summarise_part2(runs, baseline_r_s=baseline_r_s, delays=delays, horizon=horizon)


def table_columns(kind: str, n_seeds: int, columns: str, any_diverged: bool) -> list[str]:
    """Column list of a table ``kind`` for a part with ``n_seeds`` seeds.

    ``paper`` gives exactly the columns of ``dcgame reproduce``; ``extended`` adds
    ``diverged_at`` (costs, runs), ``E_pi``/``E_K`` (runs) and ``n_diverged`` (summary). As
    soon as some run diverged, both sets also get :data:`DIVERGENCE_COLUMNS`: ``diverged_at``
    and ``baseline_diverged`` (costs, runs), ``n_diverged`` and ``n_baseline_diverged``
    (summary), so a divergence, or a relative cost lost to a diverged baseline, is never hidden.
    Both summary sets end with :data:`SUMMARY_DETECTION_COLUMNS` (switch outcomes, delays over
    detected switches, false alarms, the noise-only reversal reference).
    """
    base = {
        "costs": PART1_COST_COLUMNS,
        "delays": PART1_DELAY_COLUMNS,
        "runs": PART2_RUN_COLUMNS,
        "summary": PART2_SUMMARY_COLUMNS,
    }[kind]
    base = list(base)
    if kind in ("costs", "delays") and n_seeds > 1:
        base = ["seed", *base]
    if columns == "extended":
        base += [c for c in EXTRA_COLUMNS[kind] if c not in base]
    if any_diverged:
        base += [c for c in DIVERGENCE_COLUMNS[kind] if c not in base]
    if kind == "summary":  # appended last, so that the paper's columns keep their places
        base += SUMMARY_DETECTION_COLUMNS
    return base


# --------------------------------------------------------------------------- [[detectors]]

#: A detector that leaves more than this share of its switches undetected (missed or pre-held) is
#: flagged ``mostly_undetected`` in the detectors table and marked so in the operating curve: its
#: delay, over the few switches it detected, is not the delay of a fast detector.
UNDETECTED_FLAG_SHARE = 0.5
#: Columns of the ``detectors`` table (one row per listed detector, pooled over the part).
DETECTOR_TABLE_COLUMNS = ["detector", "rule", "runs", "switches", "runs_without_switch",
                          "detected_share", "preheld_share", "missed_share", "switch_delay_median",
                          "switch_delay_mean", "false_alarms_per_1000", "J_total_median",
                          "mostly_undetected", "curve", "h", "switch_delay_q25", "switch_delay_q75",
                          "false_alarms_low", "false_alarms_high", "arl0", "arl0_low",
                          "arl0_high"]  # fmt: skip
#: Level of the false-alarm and ARL₀ intervals of the detectors table.
INTERVAL_LEVEL = 0.95


def _poisson_interval(count: float, level: float = INTERVAL_LEVEL) -> tuple[float, float]:
    """Garwood's exact interval of a Poisson mean from one count (χ² quantiles)."""
    import scipy.stats

    alpha = 1.0 - level
    low = 0.0 if count == 0 else 0.5 * scipy.stats.chi2.ppf(alpha / 2, 2 * count)
    return low, 0.5 * scipy.stats.chi2.ppf(1 - alpha / 2, 2 * count + 2)


def _operating_point(runs: pd.DataFrame, horizon: int) -> dict[str, float]:
    """The false-alarm interval (per 1,000 steps of the runs that did not diverge) and ARL₀ with
    its interval over the runs without a switch (the no-fault runs), NaN where not counted."""
    from ..changedetection.metrics import RunRecords, arl0

    out = dict.fromkeys(("false_alarms_low", "false_alarms_high", "arl0", "arl0_low", "arl0_high"), np.nan)
    live = runs[_alive(runs)]
    if "n_false_alarms" not in live or not len(live):
        return out
    alarms = live["n_false_alarms"].to_numpy(dtype=float)
    if not np.all(np.isfinite(alarms)):
        return out
    low, high = _poisson_interval(float(alarms.sum()))
    scale = 1000.0 / (horizon * len(live))
    out["false_alarms_low"], out["false_alarms_high"] = low * scale, high * scale
    quiet = live[live["n_switches"].to_numpy() == 0] if "n_switches" in live else live.iloc[:0]
    if len(quiet) and "first_false_alarm" in quiet:
        first = quiet["first_false_alarm"].to_numpy(dtype=np.int64)
        records = RunRecords(n_switches=np.zeros(first.size, dtype=np.int64),
                             n_false_alarms=quiet["n_false_alarms"].to_numpy(dtype=np.int64),
                             first_false_alarm=first, steps=np.full(first.size, horizon))  # fmt: skip
        result = arl0(records, level=INTERVAL_LEVEL)
        out["arl0"], out["arl0_low"], out["arl0_high"] = result.estimate, result.lower, result.upper
    return out


def split_detector_labels(frame: pd.DataFrame, labels: dict[str, tuple[str, str]]) -> pd.DataFrame:
    """The run names ``<scenario>@<detector>`` of a study with ``[[detectors]]`` back to the
    scenario's name, with a ``detector`` column right after ``scenario``."""
    out = frame.copy()
    pairs = [labels[name] for name in out["scenario"]]
    out["scenario"] = pd.array([p[0] for p in pairs], dtype=frame["scenario"].dtype)
    out.insert(out.columns.get_loc("scenario") + 1, "detector", [p[1] for p in pairs])
    return out


def _alive(runs: pd.DataFrame) -> np.ndarray:
    if "diverged_at" not in runs:
        return np.ones(len(runs), dtype=bool)
    return ~(runs["diverged_at"].to_numpy(dtype=float) >= 0)


def _outcomes(delays: pd.DataFrame) -> np.ndarray:
    """The outcome names of delay rows (rows of an older table without them: missed or detected)."""
    if "outcome" in delays:
        return delays["outcome"].to_numpy(dtype=object)
    return np.where(delays["failed"].to_numpy(dtype=bool), "missed", "detected").astype(object)


def switch_summary(
    runs: pd.DataFrame, delays: pd.DataFrame, horizon: int, by: Sequence[str] = ("scenario", "r_s")
) -> pd.DataFrame:
    """Detection metrics pooled over the **switches** of each group of runs (one row per group).

    The outcome of a switch is :mod:`dcgame.metrics`' (detected, pre-held, missed); switches of
    runs that diverged are left out, and so are those runs.

    - ``runs``: runs that did not diverge; ``switches``: their switches; ``runs_without_switch``:
      such runs with no switch (counted apart, never as a delay of 0);
    - ``detected_share``, ``preheld_share``, ``missed_share``: shares of the switches (they sum
      to one; NaN without a switch);
    - ``switch_delay_q25/median/q75/mean``: over the **detected** switches only (linear
      interpolation; NaN when none was detected);
    - ``false_alarms_per_1000``: false alarms (``n_false_alarms``, counted by the ``detection``
      metrics, the default) per 1,000 steps of the runs that did not diverge; ``arl0``: the
      censored mean time to the first false alarm (:func:`dcgame.changedetection.arl0`) of a group
      without any switch, else NaN. NaN where the false alarms were not counted.

    Parameters
    ----------
    runs : DataFrame
        One row per run, with the columns ``by`` and seed; ``n_switches``, ``diverged_at``,
        ``n_false_alarms``, ``first_false_alarm`` where present.
    delays : DataFrame
        One row per switch, with the columns ``by``, seed and ``outcome`` (or ``failed``).
    horizon : int
        T, the steps of every run.
    by : sequence of str
        The grouping columns (runs and delays).
    """
    from ..changedetection.metrics import RunRecords, arl0

    by = list(by)
    alive = _alive(runs)
    keys = [*by, "seed"] if "seed" not in by else by
    outcome = _outcomes(delays)
    kept = delays.loc[outcome != "diverged", by].copy()
    kept["_outcome"] = outcome[outcome != "diverged"]
    rows = []
    delay_values = delays["delay"].to_numpy(dtype=float)[outcome != "diverged"]
    kept["_delay"] = delay_values
    def as_tuple(key: object) -> tuple:
        return key if isinstance(key, tuple) else (key,)

    switch_groups = {as_tuple(key): g for key, g in kept.groupby(by, sort=False)} if len(kept) else {}
    if "n_switches" in runs:
        n_switches_all = runs["n_switches"].to_numpy(dtype=np.int64)
    else:
        counts = delays.groupby(keys, sort=False).size()
        n_switches_all = counts.reindex(pd.MultiIndex.from_frame(runs[keys]), fill_value=0).to_numpy()
    run_groups = runs.groupby(by, sort=False).indices
    for key, index in run_groups.items():
        key = as_tuple(key)
        live = index[alive[index]]
        n_sw = n_switches_all[live]
        group = switch_groups.get(key)
        names = group["_outcome"].to_numpy(dtype=object) if group is not None else np.array([], dtype=object)
        values = group["_delay"].to_numpy(dtype=float) if group is not None else np.array([])
        total = names.size
        detected = values[names == "detected"]
        q = np.quantile(detected, [0.25, 0.5, 0.75]) if detected.size else np.full(3, np.nan)
        row = dict(zip(by, key))
        with np.errstate(invalid="ignore", divide="ignore"):
            row |= {
                "runs": int(live.size), "switches": int(total), "runs_without_switch": int(np.sum(n_sw == 0)),
                "detected_share": np.sum(names == "detected") / total if total else np.nan,
                "preheld_share": np.sum(names == "pre-held") / total if total else np.nan,
                "missed_share": np.sum(names == "missed") / total if total else np.nan,
                "switch_delay_q25": q[0], "switch_delay_median": q[1], "switch_delay_q75": q[2],
                "switch_delay_mean": float(np.mean(detected)) if detected.size else np.nan,
                "false_alarms_per_1000": np.nan, "arl0": np.nan,
            }  # fmt: skip
        if "n_false_alarms" in runs and live.size:
            alarms = runs["n_false_alarms"].to_numpy(dtype=float)[live]
            if np.all(np.isfinite(alarms)):
                row["false_alarms_per_1000"] = 1000.0 * float(alarms.sum()) / (horizon * live.size)
                if not np.any(n_sw) and "first_false_alarm" in runs:
                    first = runs["first_false_alarm"].to_numpy(dtype=np.int64)[live]
                    records = RunRecords(n_switches=n_sw, n_false_alarms=alarms.astype(np.int64),
                                         first_false_alarm=first,
                                         steps=np.full(first.size, horizon))  # fmt: skip
                    row["arl0"] = arl0(records).estimate
        rows.append(row)
    columns = [*by, "runs", *SWITCH_COLUMNS, "switch_delay_mean"]
    return pd.DataFrame(rows, columns=columns).set_index(by)


def switch_pooled(runs: pd.DataFrame, delays: pd.DataFrame, horizon: int) -> dict[str, float]:
    """:func:`switch_summary` of all the given runs as one group, as a dict."""
    runs = runs.assign(_all=0)
    delays = delays.assign(_all=0)
    return switch_summary(runs, delays, horizon, by=["_all"]).iloc[0].to_dict()


def summarise_detectors(runs: pd.DataFrame, delays: pd.DataFrame, detectors: Sequence[str],
                        horizon: int, baseline_r_s: float) -> pd.DataFrame:  # fmt: skip
    """The summary of a study with ``[[detectors]]``: for each detector (in the listed order) the
    summary a study with that detector alone gives (:func:`summarise_runs`, bootstrap, reversal
    shares and switch-pooled columns within the detector), a ``detector`` column after
    ``scenario``."""
    frames = []
    for name in detectors:
        mine = runs[runs["detector"] == name].drop(columns="detector")
        theirs = delays[delays["detector"] == name].drop(columns="detector")
        summary = summarise_runs(mine, baseline_r_s=baseline_r_s, delays=theirs, horizon=horizon)
        summary.insert(1, "detector", name)
        frames.append(summary.reset_index(drop=True))
    return pd.concat(frames, ignore_index=True)


def detector_table(runs: pd.DataFrame, delays: pd.DataFrame, detectors: Sequence[tuple[str, str]],
                   horizon: int, curves: Sequence[tuple[str, float]] = ()) -> pd.DataFrame:  # fmt: skip
    """One row per listed detector, pooled over every scenario and r_s of the part: the points
    of the operating-curve panel (switch-pooled delay over *detected* switches against false
    alarms per 1,000 steps, beside the detected / pre-held / missed shares), the median state cost
    J_total over the runs that did not diverge (the same noise for every detector, so the medians
    compare), and ``mostly_undetected``: more than :data:`UNDETECTED_FLAG_SHARE` of the switches
    missed or pre-held.

    The operating-curve columns: ``curve`` (the entry whose threshold grid the detector is a point
    of, ``""`` for one threshold) and ``h`` (its threshold; ``curves`` gives both per detector,
    NaN without ``h``), ``switch_delay_q25`` / ``_q75`` (over detected switches),
    ``false_alarms_low`` / ``_high`` (Garwood's exact 95% Poisson interval of the false-alarm
    count, per 1,000 steps) and ``arl0`` with its 95% interval ``arl0_low`` / ``_high`` over the
    runs without a switch (:func:`dcgame.changedetection.arl0`; NaN without such runs)."""
    rows = []
    curves = list(curves) or [("", np.nan)] * len(detectors)
    for (name, rule), (curve, h) in zip(detectors, curves, strict=True):
        mine = runs[runs["detector"] == name]
        pooled = switch_pooled(mine, delays[delays["detector"] == name], horizon)
        cost = mine["J_total"].to_numpy(dtype=float)
        cost = cost[np.isfinite(cost)]  # a diverged run's J_total is NaN: left out
        pooled["J_total_median"] = float(np.median(cost)) if cost.size else np.nan
        undetected = pooled["missed_share"] + pooled["preheld_share"]
        pooled["mostly_undetected"] = bool(undetected > UNDETECTED_FLAG_SHARE)  # False without a switch
        pooled |= _operating_point(mine, horizon)
        rows.append({"detector": name, "rule": rule, **pooled, "curve": curve, "h": h})
    return pd.DataFrame(rows)[DETECTOR_TABLE_COLUMNS]


@dataclass
class PartResult:
    """Raw results of one part: ``runs`` (one row per seed, scenario, r_s) and ``delays``;
    ``baseline_r_s`` is the study's r_base (the summary's reversal counts leave it out).

    With ``[[detectors]]`` (``detectors``: (name, rule) pairs in the listed order) both tables
    have a ``detector`` column after ``scenario`` (rows per seed, scenario, detector, r_s), every
    output table has it, the summary has the switch-pooled :data:`SWITCH_COLUMNS`, and the
    ``detectors`` table (:func:`detector_table`) is available; ``horizon`` is T.
    """

    part: PartConfig
    runs: pd.DataFrame
    delays: pd.DataFrame
    baseline_r_s: float
    detectors: tuple[tuple[str, str], ...] = ()
    horizon: int = 0
    curves: tuple[tuple[str, float], ...] = ()

    @property
    def n_diverged(self) -> int:
        """Number of diverged trajectories in the part."""
        return int(np.sum(self.runs["diverged_at"].to_numpy() >= 0))

    def table(self, kind: str, columns: str = "extended") -> pd.DataFrame:
        """The output table ``kind`` (costs, delays, runs, summary, or with ``[[detectors]]``
        detectors) with the chosen column set."""
        if kind == "detectors":
            return detector_table(self.runs, self.delays, self.detectors, self.horizon, self.curves)
        any_diverged = self.n_diverged > 0
        cols = table_columns(kind, len(self.part.seeds), columns, any_diverged)
        if kind == "summary":
            if self.detectors:
                names = [d for d, _ in self.detectors]
                frame = summarise_detectors(self.runs, self.delays, names, self.horizon, self.baseline_r_s)
            else:
                frame = summarise_runs(self.runs, baseline_r_s=self.baseline_r_s, delays=self.delays,
                                       horizon=self.horizon)  # fmt: skip
        elif kind == "delays":
            frame = self.delays
        else:
            frame = self.runs
        if self.detectors:
            cols = _with_detector(kind, cols, columns, frame)
        return frame[cols].reset_index(drop=True)


def _with_detector(kind: str, cols: list[str], columns: str, frame: pd.DataFrame) -> list[str]:
    """The column set of a study with ``[[detectors]]``: ``detector`` after ``scenario``; the
    false-alarm count in the extended runs table."""
    cols = list(cols)
    cols.insert(cols.index("scenario") + 1, "detector")
    if kind == "runs" and columns == "extended" and "n_false_alarms" in frame:
        cols.append("n_false_alarms")
    return cols
