"""The console summary's findings: per scenario, the reversal (median and per seed, with its
noise-only reference) and what the detector did with the switches.

Pure functions of a summary table (:func:`dcgame.experiment.tables.summarise_part2` with the
switch-pooled columns); the commands print the lines. The detection line is never left out: a
scenario whose switches were missed or pre-held says so, whatever its costs do, because a cost
comparison between loops that did not detect the switches is not evidence about detection.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["UNDETECTED_WARNING_SHARE", "detection_line", "seed_reversal_line", "scenario_findings"]

#: A scenario whose switches are missed or pre-held more often than this gets a warning line.
UNDETECTED_WARNING_SHARE = 0.5


def _pct(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{100.0 * value:.0f}%"


def _steps(value: float) -> str:
    return f"{value:g}" if float(value).is_integer() else f"{value:.1f}"


def detection_line(rows: pd.DataFrame) -> list[str]:
    """What the detector did with the switches of one scenario (rows: its summary rows over r_s),
    pooled over every r_s; plus a warning line when most switches were not detected."""
    switches = rows["switches"].to_numpy(dtype=float)
    total = float(np.nansum(switches))
    alarms = rows["false_alarms_per_1000"].to_numpy(dtype=float)
    alarm_text = (
        f"; {np.nanmedian(alarms):.2g} false alarms per 1,000 steps (median over r_s)"
        if np.isfinite(alarms).any() else ""
    )  # fmt: skip
    if total == 0:
        return [f"detection: no switch in the horizon{alarm_text}"]
    share = {
        name: float(np.nansum(rows[f"{name}_share"].to_numpy(dtype=float) * switches) / total)
        for name in ("detected", "preheld", "missed")
    }
    delays = rows["switch_delay_median"].to_numpy(dtype=float)
    if np.isfinite(delays).any():
        lo, hi = np.nanmin(delays), np.nanmax(delays)
        span = _steps(lo) if lo == hi else f"{_steps(lo)}-{_steps(hi)}"
        delay_text = f"median delay {span} steps over detected switches"
    else:
        delay_text = "no switch detected, so no delay"
    lines = [
        f"detection: {int(total)} switches, {_pct(share['detected'])} detected, "
        f"{_pct(share['preheld'])} pre-held, {_pct(share['missed'])} missed; {delay_text}{alarm_text}"
    ]
    undetected = share["preheld"] + share["missed"]
    if undetected > UNDETECTED_WARNING_SHARE:
        lines.append(
            f"warning: {_pct(undetected)} of the switches were not detected (missed or pre-held): "
            "the detector did not see them, so these costs say nothing about detection"
        )
    return lines


def seed_reversal_line(rows: pd.DataFrame, baseline_r_s: float) -> str | None:
    """The per-seed reversal share where it peaks, with its interval and the noise-only reference
    (:func:`dcgame.experiment.stats.reversal_table`); ``None`` without the columns."""
    if "reversal_share" not in rows or "reversal_share_noise" not in rows:
        return None
    if "n_seeds" in rows and not (rows["n_seeds"].to_numpy(dtype=float) > 1).any():
        return None  # one seed: a share of one is no statistic
    rows = rows[rows["r_s"] != baseline_r_s]
    share = rows["reversal_share"].to_numpy(dtype=float)
    if not np.isfinite(share).any():
        return None
    best = rows.iloc[int(np.nanargmax(share))]
    noise = float(best["reversal_share_noise"])
    if not np.nanmax(share) > 0:
        reference = _pct(np.nanmax(rows["reversal_share_noise"].to_numpy(dtype=float)))
        return f"per seed: no seed reverses at any r_s (noise-only reference up to {reference})"
    verdict = (
        "above" if share.max() > noise and best["reversal_share_ci_low"] > noise
        else "not clearly above"
    )  # fmt: skip
    return (
        f"per seed: reversal share peaks at r_s = {best['r_s']:g}: {_pct(best['reversal_share'])} "
        f"(95% CI {_pct(best['reversal_share_ci_low'])}-{_pct(best['reversal_share_ci_high'])}), "
        f"{verdict} the noise-only reference {_pct(noise)}"
    )


def scenario_findings(
    summary: pd.DataFrame,
    median_lines: Sequence[str],
    scenarios: Sequence[str],
    *,
    baseline_r_s: float,
    fixed: str | None = None,
) -> list[str]:
    """The console lines of one part: for each scenario its median-reversal line (from
    :func:`dcgame.experiment.tables.reversal_report`, in ``median_lines`` by scenario order),
    the per-seed reversal share and the detection line; the fixed scenario's detection line
    (false alarms) first. Indented two spaces (scenario) and four (details)."""
    lines: list[str] = []
    by_name = {line.split(":", 1)[0]: line for line in median_lines}
    names = ([fixed] if fixed is not None and fixed in set(summary["scenario"]) else []) + list(scenarios)
    for name in names:
        rows = summary[summary["scenario"] == name]
        if rows.empty:
            continue
        head = by_name.get(name, f"{name}: fixed-mode reference" if name == fixed else f"{name}:")
        lines.append(f"  {head}")
        if name != fixed:
            seed_line = seed_reversal_line(rows, baseline_r_s)
            if seed_line is not None:
                lines.append(f"    {seed_line}")
        if "switches" in rows:
            lines += [f"    {line}" for line in detection_line(rows)]
    return lines
