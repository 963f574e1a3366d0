"""Statistics for large paired Monte Carlo campaigns (issue 3): bootstrap and Wilson intervals.

- :func:`bootstrap_medians` / :func:`median_ci`: the percentile bootstrap of a sample median,
  from an explicit, seeded :class:`numpy.random.Generator`, vectorised over the B resamples and
  over groups of different sizes.
- :func:`wilson_interval`: the Wilson score interval of a binomial proportion.
- :func:`reversal_table`: the per-seed version of the paper's cost-ordering reversal
  (Section IV, Part II; :func:`dcgame.studies.paper.reversal_report` is the median version).
- :func:`summarise_part2_ci`: ``part2_summary`` with confidence intervals and reversal shares.

The bootstrap of a median needs no B×n resample matrix. Resampling n values with replacement
draws indices J_1..J_n iid uniform on {0..n-1}; with the values sorted, x_(1) ≤ … ≤ x_(n), the
j-th smallest resampled value is x_sorted[J_(j)], and J_(j) = ⌊n·U_(j)⌋ for the j-th order
statistic U_(j) ~ Beta(j, n−j+1) of n uniforms. For odd n = 2m−1 the resample median is
x_sorted[⌊n·U_(m)⌋]; for even n = 2m it is the mean of the m-th and (m+1)-th, and given
U_(m) = u, U_(m+1) = u + (1−u)·Beta(1, n−m). So each bootstrap median costs two Beta draws
(``method="order_statistic"``, the default) and has *exactly* the distribution of the median of
a resample drawn with replacement (``method="resample"``, the textbook O(B·n) form, kept for
checking). Ties need no special care (the map from indices to sorted values is monotone).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pandas as pd
from scipy.special import ndtri

from ..errors import DcgameError

__all__ = [
    "DEFAULT_RESAMPLES",
    "DEFAULT_CONFIDENCE",
    "PART2_BOOTSTRAP_SEED",
    "CI_COLUMNS",
    "bootstrap_medians",
    "median_ci",
    "wilson_interval",
    "reversal_table",
    "summarise_part2_ci",
]

DEFAULT_RESAMPLES = 2000
DEFAULT_CONFIDENCE = 0.95
#: The seed of the Generator behind the bootstrap intervals of ``dcgame reproduce`` (documented,
#: so that ``part2_summary.csv`` is reproducible; pass your own to :func:`summarise_part2_ci`).
PART2_BOOTSTRAP_SEED = 20240613

#: The columns :func:`summarise_part2_ci` appends to :func:`dcgame.studies.paper.summarise_part2`.
CI_COLUMNS = [
    "cost_median_ci_low",
    "cost_median_ci_high",
    "delay_median_ci_low",
    "delay_median_ci_high",
    "reversal_seeds",
    "reversal_share",
    "reversal_share_ci_low",
    "reversal_share_ci_high",
]

Method = Literal["order_statistic", "resample"]


def _check_common(n_resamples: int, confidence: float) -> None:
    if int(n_resamples) != n_resamples or n_resamples < 1:
        raise DcgameError(f"n_resamples: expected a positive integer, got {n_resamples}")
    if not (0.0 < confidence < 1.0):
        raise DcgameError(f"confidence: expected a value in (0, 1), got {confidence}")


def _as_groups(values: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    if isinstance(values, np.ndarray) and values.ndim == 1:
        groups = [values]
    elif isinstance(values, np.ndarray) and values.ndim == 2:
        groups = list(values)
    else:
        groups = [np.asarray(g, dtype=float).ravel() for g in values]
    groups = [np.asarray(g, dtype=float) for g in groups]
    for i, g in enumerate(groups):
        if not np.all(np.isfinite(g)):
            raise DcgameError(f"values[{i}]: contains non-finite values (drop failures before the bootstrap)")
    return groups


def bootstrap_medians(
    values: np.ndarray | Sequence[np.ndarray],
    *,
    n_resamples: int,
    rng: np.random.Generator,
    method: Method = "order_statistic",
) -> np.ndarray:
    """Bootstrap replicates of the sample median, for one or several groups of values.

    Parameters
    ----------
    values : array (n,), array (G, n) or sequence of G arrays of any lengths n_g
        The samples, finite. A group of length 0 gives NaN replicates.
    n_resamples : int
        B, the number of resamples per group.
    rng : numpy.random.Generator
        The only source of randomness.
    method : {"order_statistic", "resample"}
        ``"order_statistic"`` (default): two Beta draws per replicate (see the module notes);
        ``"resample"``: draw n indices with replacement and take :func:`numpy.median`, O(B·n).
        Both have exactly the same distribution; they use the Generator differently.

    Returns
    -------
    array (G, B)
        Row g holds the B bootstrap medians of group g (G = 1 for a 1-D input).
    """
    if not isinstance(rng, np.random.Generator):
        raise DcgameError("rng: expected a numpy.random.Generator (no hidden default seed)")
    _check_common(n_resamples, 0.5)
    groups = _as_groups(values)
    B = int(n_resamples)
    G = len(groups)
    out = np.full((G, B), np.nan)
    if method == "resample":
        for g, x in enumerate(groups):
            if x.size:
                out[g] = np.median(x[rng.integers(0, x.size, size=(B, x.size))], axis=1)
        return out
    if method != "order_statistic":
        raise DcgameError(f"method: expected 'order_statistic' or 'resample', got {method!r}")
    n = np.array([x.size for x in groups], dtype=np.int64)
    live = np.flatnonzero(n > 0)
    if live.size == 0:
        return out
    nl = n[live]
    sorted_all = np.concatenate([np.sort(groups[g]) for g in live])
    offset = np.concatenate([[0], np.cumsum(nl)[:-1]])[:, None]
    m = np.where(nl % 2 == 1, (nl + 1) // 2, nl // 2)[:, None]
    u1 = rng.beta(m, nl[:, None] - m + 1, size=(live.size, B))
    i1 = np.minimum(np.floor(nl[:, None] * u1).astype(np.int64), nl[:, None] - 1)
    low = sorted_all[offset + i1]
    even = (nl % 2 == 0)[:, None]
    # Given U_(m) = u, U_(m+1) = u + (1 − u)·Beta(1, n − m); drawn for every group (n − m ≥ 1
    # always) so the Generator's use does not depend on which groups are even.
    u2 = u1 + (1.0 - u1) * rng.beta(1.0, np.maximum(nl[:, None] - m, 1), size=(live.size, B))
    i2 = np.minimum(np.floor(nl[:, None] * u2).astype(np.int64), nl[:, None] - 1)
    high = sorted_all[offset + i2]
    out[live] = np.where(even, 0.5 * (low + high), low)
    return out


def median_ci(
    values: np.ndarray | Sequence[np.ndarray],
    *,
    rng: np.random.Generator,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    method: Method = "order_statistic",
) -> np.ndarray:
    """Percentile-bootstrap confidence interval of the median, per group.

    The interval is the (α/2, 1 − α/2) quantiles (linear interpolation) of the B bootstrap
    medians, α = 1 − ``confidence``.

    Parameters
    ----------
    values, rng, n_resamples, method
        As :func:`bootstrap_medians`.
    confidence : float
        In (0, 1); default 0.95.

    Returns
    -------
    array (G, 2)
        Columns (low, high); NaN for an empty group. G = 1 for a 1-D input.
    """
    _check_common(n_resamples, confidence)
    reps = bootstrap_medians(values, n_resamples=n_resamples, rng=rng, method=method)
    alpha = 1.0 - confidence
    out = np.full((reps.shape[0], 2), np.nan)
    live = ~np.isnan(reps[:, 0])
    if live.any():
        out[live] = np.quantile(reps[live], [alpha / 2.0, 1.0 - alpha / 2.0], axis=1).T
    return out


def wilson_interval(
    successes: np.ndarray | int, trials: np.ndarray | int, confidence: float = DEFAULT_CONFIDENCE
) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion k/n (Wilson 1927; Newcombe 1998, method 3).

        centre = (p̂ + z²/2n) / (1 + z²/n),  half = z/(1 + z²/n) · √(p̂(1−p̂)/n + z²/4n²)

    with p̂ = k/n and z the (1 − α/2) standard normal quantile.

    Parameters
    ----------
    successes, trials : int or array of int
        k and n, 0 ≤ k ≤ n; n = 0 gives NaN.
    confidence : float
        In (0, 1).

    Returns
    -------
    (low, high) : arrays of the broadcast shape
    """
    if not (0.0 < confidence < 1.0):
        raise DcgameError(f"confidence: expected a value in (0, 1), got {confidence}")
    k = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    if np.any(k < 0) or np.any(k > n):
        raise DcgameError("successes: expected 0 <= successes <= trials")
    z = float(ndtri(1.0 - (1.0 - confidence) / 2.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        denom = 1.0 + z * z / n
        centre = (p + z * z / (2.0 * n)) / denom
        half = z / denom * np.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n))
        # The ends are exactly 0 at k = 0 and exactly 1 at k = n (rounding would miss them).
        low = np.where(n > 0, np.where(k == 0, 0.0, np.maximum(centre - half, 0.0)), np.nan)
        high = np.where(n > 0, np.where(k == n, 1.0, np.minimum(centre + half, 1.0)), np.nan)
    return low, high


def reversal_table(
    runs: pd.DataFrame,
    *,
    fixed: str = "fixed_beta1",
    baseline_r_s: float = 0.25,
    value: str = "relative_cost_pct",
    level: float = 100.0,
    confidence: float = DEFAULT_CONFIDENCE,
) -> pd.DataFrame:
    """Per (switching scenario, r_s): the share of seeds in which switching reverses the ordering.

    Definition. For a scenario s other than ``fixed`` and a control weight r_s ≠ baseline, seed
    ω *reverses* when, with the common random numbers of ω,

        𝒥_fixed(r_s; ω) ≥ level   and   𝒥_s(r_s; ω) < level        (level = 100 %),

    i.e. in the fixed-mode plant a less aggressive controller (r_s above the baseline) costs at
    least as much as the baseline, while under switching it costs less. This is the per-seed form
    of :func:`dcgame.studies.paper.reversal_report` (which applies the same test to medians).
    Seeds where either value is missing are not counted. The share k/n has a Wilson interval.

    Noise-only reference (``reversal_share_noise``). Were switching to leave each seed's relative
    cost distributed as the fixed mode's, the two sides of the test would be two draws of one
    distribution, and with p = P(𝒥_fixed ≥ level) a reversal would have probability p(1 − p) if
    they were independent, and at most p(1 − p) if they are positively dependent (positive
    quadrant dependence, as common random numbers make them: P(X ≥ c, Y < c) ≤ P(X ≥ c)P(Y < c)).
    The column is that level, estimated without bias as the share of ordered pairs of distinct
    counted seeds (ω, ω′) in which the fixed scenario "reverses" against itself,
    a·b / (n(n − 1)) with a seeds at ≥ level and b = n − a below. A reversal share well above it
    is more than noise; one at or below it is not evidence of the phenomenon.

    Parameters
    ----------
    runs : DataFrame
        One row per (seed, scenario, r_s) with columns seed, scenario, r_s and ``value``.
    fixed : str
        The fixed-mode scenario.
    baseline_r_s : float
        Rows at this r_s are left out (the relative cost is 100 % there by construction).
    value : str
        The relative-cost column (percent).
    level : float
        The 100 % line.
    confidence : float
        Of the Wilson interval.

    Returns
    -------
    DataFrame
        Columns scenario, r_s, reversal_seeds (k), reversal_n (n), reversal_share,
        reversal_share_ci_low, reversal_share_ci_high, reversal_share_noise; scenarios in
        first-appearance order.
        Empty if ``fixed`` is not among the scenarios.
    """
    columns = ["scenario", "r_s", "reversal_seeds", "reversal_n", "reversal_share",
               "reversal_share_ci_low", "reversal_share_ci_high", "reversal_share_noise"]  # fmt: skip
    for name in ("seed", "scenario", "r_s", value):
        if name not in runs.columns:
            raise DcgameError(f"runs: missing column {name!r}")
    # Scenarios and r_s in first-appearance order via pandas' unique: iterating an Arrow string
    # column element by element in Python took half of this function's time at 35,000 rows.
    scenarios = list(runs["scenario"].unique())
    if fixed not in scenarios:
        return pd.DataFrame(columns=columns)
    if runs.duplicated(["seed", "scenario", "r_s"]).any():
        raise DcgameError("runs: duplicate (seed, scenario, r_s) rows; a seed would be counted twice")
    wide = runs.pivot(index=["seed", "r_s"], columns="scenario", values=value)
    fixed_ok = wide[fixed] >= level
    rows = []
    for name in (s for s in scenarios if s != fixed):
        both = wide[[fixed, name]].notna().all(axis=1)
        reverses = (fixed_ok & (wide[name] < level) & both).groupby(level="r_s", sort=False).sum()
        counted = both.groupby(level="r_s", sort=False).sum()
        at_or_above = (fixed_ok & both).groupby(level="r_s", sort=False).sum()
        for r in runs.loc[runs["scenario"] == name, "r_s"].unique().tolist():
            if r == baseline_r_s:
                continue
            rows.append({"scenario": name, "r_s": r, "reversal_seeds": int(reverses.get(r, 0)),
                         "reversal_n": int(counted.get(r, 0)),
                         "above": int(at_or_above.get(r, 0))})  # fmt: skip
    table = pd.DataFrame(rows, columns=[*columns[:4], "above"])
    k = table["reversal_seeds"].to_numpy(dtype=float)
    n = table["reversal_n"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        table["reversal_share"] = np.where(n > 0, k / n, np.nan)
    table["reversal_share_ci_low"], table["reversal_share_ci_high"] = wilson_interval(k, n, confidence)
    a = table["above"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        table["reversal_share_noise"] = np.where(n > 1, a * (n - a) / (n * (n - 1)), np.nan)
    return table[columns]


def _not_diverged(group: pd.DataFrame, *, baseline: bool) -> np.ndarray:
    """Rows of ``group`` whose run did not diverge (``diverged_at`` missing or NA) and, with
    ``baseline``, whose baseline run did not either (``baseline_diverged``), where present."""
    ok = np.ones(len(group), dtype=bool)
    if "diverged_at" in group:
        ok &= ~(group["diverged_at"].to_numpy(dtype=float, na_value=np.nan) >= 0)
    if baseline and "baseline_diverged" in group:
        ok &= ~group["baseline_diverged"].to_numpy(dtype=bool)
    return ok


def summarise_part2_ci(
    runs: pd.DataFrame,
    *,
    rng: np.random.Generator,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    fixed: str = "fixed_beta1",
    baseline_r_s: float = 0.25,
    summary: pd.DataFrame,
) -> pd.DataFrame:
    """A quartile summary with bootstrap intervals of the medians and the reversal share.

    Appends :data:`CI_COLUMNS` to ``summary`` (the quartiles per (scenario, r_s) that
    :func:`dcgame.studies.paper.summarise_part2` computes and then extends with this):

    - ``cost_median_ci_low/high``: percentile-bootstrap interval of the median relative cost
      over all seeds of the (scenario, r_s);
    - ``delay_median_ci_low/high``: the same for the median aggregated delay over the seeds
      without a failed switch (NaN when every seed failed);
    - ``reversal_seeds``, ``reversal_share``, ``reversal_share_ci_low/high``: see
      :func:`reversal_table` (empty/NaN for the fixed scenario and at the baseline r_s).

    The intervals are drawn in row order from ``rng`` (first every cost group, then every delay
    group), so the table is a deterministic function of ``runs`` and the Generator's seed.

    Parameters
    ----------
    runs : DataFrame
        Part II runs (seed, scenario, r_s, relative_cost_pct, aggregate_delay).
    rng : numpy.random.Generator
        For example ``numpy.random.default_rng(PART2_BOOTSTRAP_SEED)``.
    n_resamples, confidence
        B and the confidence level of every interval.
    fixed, baseline_r_s
        As :func:`reversal_table`.
    summary : DataFrame
        One row per (scenario, r_s) of ``runs``, in the order the columns are appended to.
    """
    _check_common(n_resamples, confidence)
    base = summary.copy()
    groups = {key: g for key, g in runs.groupby(["scenario", "r_s"], sort=False)}
    keys = list(zip(base["scenario"], base["r_s"]))
    # Costs of diverged runs (or of runs whose baseline diverged) are NaN, delays of failed runs
    # too; diverged runs are left out of both (a diverged run without a switch has delay 0).
    costs, delays, switchless = [], [], []
    for key in keys:
        group = groups[key]
        cost = group["relative_cost_pct"].to_numpy(dtype=float)
        costs.append(cost[np.isfinite(cost) & _not_diverged(group, baseline=True)])
        delay = group["aggregate_delay"].to_numpy(dtype=float)
        alive = _not_diverged(group, baseline=False)
        none = "n_switches" in group and not np.any(group["n_switches"].to_numpy(dtype=float) > 0)
        switchless.append(none)
        # A group without any switch has no delay; it draws from the Generator as a group of its
        # live seeds all the same, so that the other groups' intervals do not depend on it.
        delays.append(np.zeros(int(alive.sum())) if none else delay[np.isfinite(delay) & alive])
    cost_ci = median_ci(costs, rng=rng, n_resamples=n_resamples, confidence=confidence)
    delay_ci = median_ci(delays, rng=rng, n_resamples=n_resamples, confidence=confidence)
    delay_ci[np.asarray(switchless, dtype=bool)] = np.nan
    base["cost_median_ci_low"], base["cost_median_ci_high"] = cost_ci[:, 0], cost_ci[:, 1]
    base["delay_median_ci_low"], base["delay_median_ci_high"] = delay_ci[:, 0], delay_ci[:, 1]
    rev = reversal_table(runs, fixed=fixed, baseline_r_s=baseline_r_s, confidence=confidence)
    rev = rev.drop(columns="reversal_n").set_index(["scenario", "r_s"])
    joined = rev.reindex(pd.MultiIndex.from_arrays([base["scenario"], base["r_s"]]))
    base["reversal_seeds"] = pd.array(joined["reversal_seeds"].to_numpy(), dtype="Int64")
    for col in ("reversal_share", "reversal_share_ci_low", "reversal_share_ci_high", "reversal_share_noise"):
        base[col] = joined[col].to_numpy(dtype=float)
    return base
