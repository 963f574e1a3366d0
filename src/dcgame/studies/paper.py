"""The paper's numerical study (Section IV) as presets: Part I (one seed) and Part II (paired MC).

Every setting of DESIGN §2 is a parameter here with the paper's value as its default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..detector import DetectorConfig
from ..model import SwitchedLinearModel, paper_model
from ..schedules import FixedSchedule, PeriodicSchedule
from ..stats import CI_COLUMNS, DEFAULT_RESAMPLES, PART2_BOOTSTRAP_SEED, summarise_part2_ci
from .sweep import Scenario, Sweep, SweepResult, run_sweep

__all__ = [
    "PAPER_R_S",
    "PAPER_BASELINE_R_S",
    "PAPER_HORIZON",
    "PART1_SEED",
    "PART2_SEED_START",
    "part1_scenarios",
    "part2_scenarios",
    "part1_sweep",
    "part2_sweep",
    "part1_tables",
    "part2_tables",
    "summarise_part2",
    "reversal_report",
    "PaperTables",
]

PAPER_R_S = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
PAPER_BASELINE_R_S = 0.25
PAPER_HORIZON = 600
PART1_SEED = 1
PART2_SEED_START = 1018

PART1_COST_COLUMNS = ["scenario", "schedule", "H", "beta", "r_s", "J_total", "relative_cost_pct",
                      "aggregate_delay", "E_pi", "E_K"]  # fmt: skip
PART1_DELAY_COLUMNS = ["scenario", "beta", "H", "r_s", "switch_time", "direction", "delay", "failed"]
SUMMARY_COLUMNS = ["scenario", "r_s", "n_seeds", "cost_q25", "cost_median", "cost_q75",
                   "delay_q25", "delay_median", "delay_q75", "delay_failures"]  # fmt: skip
PART2_SUMMARY_COLUMNS = [*SUMMARY_COLUMNS, *CI_COLUMNS]
PART2_RUN_COLUMNS = ["seed", "scenario", "beta", "H", "r_s", "J_total", "relative_cost_pct",
                     "aggregate_delay", "failed_switches"]  # fmt: skip


def _scenario(H: int | None, beta: float) -> Scenario:
    beta_text = f"{beta:g}"
    if H is None:
        return Scenario(f"fixed_beta{beta_text}", FixedSchedule(0), beta)
    return Scenario(f"H{H}_beta{beta_text}", PeriodicSchedule(H), beta)


def part1_scenarios() -> tuple[Scenario, ...]:
    """fixed β=1; periodic H=200 with β ∈ {1, 4, 6, 8}; periodic H ∈ {260, 300} with β = 1."""
    return (
        _scenario(None, 1.0),
        *(_scenario(200, b) for b in (1.0, 4.0, 6.0, 8.0)),
        _scenario(260, 1.0),
        _scenario(300, 1.0),
    )


def part2_scenarios() -> tuple[Scenario, ...]:
    """fixed β=1 and periodic H=200 with β ∈ {1, 4, 6, 8}."""
    return (_scenario(None, 1.0), *(_scenario(200, b) for b in (1.0, 4.0, 6.0, 8.0)))


def part1_sweep(
    model: SwitchedLinearModel | None = None,
    *,
    seed: int = PART1_SEED,
    detector: DetectorConfig | None = None,
    gain_table: tuple[int, int] | None = None,
) -> Sweep:
    """Part I: the representative realisation (seed 1); ``gain_table`` as in :class:`Sweep`."""
    return Sweep(model or paper_model(), part1_scenarios(), PAPER_R_S, (seed,), PAPER_HORIZON,
                 PAPER_BASELINE_R_S, detector or DetectorConfig(), gain_table=gain_table)  # fmt: skip


def part2_sweep(
    n_seeds: int = 20,
    *,
    seed_start: int = PART2_SEED_START,
    model: SwitchedLinearModel | None = None,
    detector: DetectorConfig | None = None,
    gain_table: tuple[int, int] | None = None,
) -> Sweep:
    """Part II: paired Monte Carlo over seeds seed_start, seed_start+1, …"""
    seeds = tuple(range(seed_start, seed_start + n_seeds))
    return Sweep(model or paper_model(), part2_scenarios(), PAPER_R_S, seeds, PAPER_HORIZON,
                 PAPER_BASELINE_R_S, detector or DetectorConfig(), gain_table=gain_table)  # fmt: skip


def part1_tables(result: SweepResult) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``part1_costs`` and ``part1_delays`` tables from a Part I sweep result."""
    costs = result.runs[PART1_COST_COLUMNS].reset_index(drop=True)
    delays = result.delays[PART1_DELAY_COLUMNS].reset_index(drop=True)
    return costs, delays


def summarise_part2(
    runs: pd.DataFrame,
    *,
    bootstrap_seed: int | None = PART2_BOOTSTRAP_SEED,
    n_resamples: int = DEFAULT_RESAMPLES,
    fixed: str | None = None,
    baseline_r_s: float = PAPER_BASELINE_R_S,
) -> pd.DataFrame:
    """``part2_summary``: per (scenario, r_s), quartiles across seeds, intervals and reversals.

    - ``cost_q25, cost_median, cost_q75``: quartiles (linear interpolation) of the relative
      cost over the seeds whose run did not diverge;
    - ``delay_q25, delay_median, delay_q75``: quartiles of the aggregated delay over the seeds
      without a failed switch (and not diverged); ``delay_failures`` is the number of seeds with
      at least one failed switch, ``n_diverged`` the number whose run diverged
      (``diverged_at`` ≥ 0, if that column is present). A quantile over no seeds is NaN.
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
    for (scenario, r_s), group in runs.groupby(["scenario", "r_s"], sort=False):
        diverged = (
            group["diverged_at"].to_numpy(dtype=float) >= 0
            if "diverged_at" in group
            else np.zeros(len(group), dtype=bool)
        )
        cost = group["relative_cost_pct"].to_numpy(dtype=float)
        cost = cost[np.isfinite(cost)]
        delay = group["aggregate_delay"].to_numpy(dtype=float)
        ok = delay[np.isfinite(delay) & ~diverged]
        cq = np.quantile(cost, [0.25, 0.5, 0.75]) if cost.size else np.full(3, np.nan)
        dq = np.quantile(ok, [0.25, 0.5, 0.75]) if ok.size else np.full(3, np.nan)
        rows.append({
            "scenario": scenario, "r_s": r_s, "n_seeds": len(group),
            "cost_q25": cq[0], "cost_median": cq[1], "cost_q75": cq[2],
            "delay_q25": dq[0], "delay_median": dq[1], "delay_q75": dq[2],
            "delay_failures": int(np.sum(np.isnan(delay) & ~diverged)), "n_diverged": int(np.sum(diverged)),
        })  # fmt: skip
    summary = pd.DataFrame(rows, columns=[*SUMMARY_COLUMNS, "n_diverged"])
    if bootstrap_seed is None:
        return summary
    if fixed is None:
        fixed_rows = runs.loc[runs["schedule"] == "fixed", "scenario"] if "schedule" in runs else []
        fixed = next(iter(fixed_rows), "fixed_beta1")
    return summarise_part2_ci(
        runs, rng=np.random.default_rng(bootstrap_seed), n_resamples=n_resamples, fixed=fixed,
        baseline_r_s=baseline_r_s, summary=summary,
    )  # fmt: skip


def part2_tables(result: SweepResult) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``part2_runs`` and ``part2_summary`` tables from a Part II sweep result."""
    runs = result.runs[PART2_RUN_COLUMNS].reset_index(drop=True)
    return runs, summarise_part2(result.runs)[PART2_SUMMARY_COLUMNS]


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


def reproduce_tables(n_seeds: int = 20, *, seed_start: int = PART2_SEED_START) -> PaperTables:
    """Run Parts I and II of the paper and return their tables."""
    part1 = run_sweep(part1_sweep())
    part2 = run_sweep(part2_sweep(n_seeds, seed_start=seed_start))
    return PaperTables(*part1_tables(part1), *part2_tables(part2), part2.runs, part2.delays)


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
    names = scenarios or [s for s in dict.fromkeys(costs["scenario"]) if s != fixed]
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
