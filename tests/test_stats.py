"""Bootstrap and Wilson intervals (dcgame.experiment.stats) against exact distributions, published values."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from dcgame.errors import DcgameError
from dcgame.experiment.stats import (
    CI_COLUMNS,
    bootstrap_medians,
    median_ci,
    reversal_table,
    summarise_part2_ci,
    wilson_interval,
)
from dcgame.experiment.tables import summarise_part2


def _dkw(n_draws: int, alpha: float = 1e-6) -> float:
    """Dvoretzky–Kiefer–Wolfowitz bound: P(sup|F_B − F| > ε) ≤ α for B draws."""
    return float(np.sqrt(np.log(2.0 / alpha) / (2.0 * n_draws)))


def _exact_median_distribution(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every one of the n^n equally likely resamples, enumerated: support and probabilities."""
    n = x.size
    idx = np.array(list(itertools.product(range(n), repeat=n)))
    medians = np.median(x[idx], axis=1)
    support, counts = np.unique(medians, return_counts=True)
    return support, counts / counts.sum()


def _max_cdf_gap(draws: np.ndarray, support: np.ndarray, prob: np.ndarray) -> float:
    exact = np.cumsum(prob)
    empirical = np.searchsorted(np.sort(draws), support, side="right") / draws.size
    return float(np.max(np.abs(empirical - exact)))


# --------------------------------------------------------------------------- Wilson


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [  # Newcombe (1998), Stat. Med. 17:857, Table II, method 3 (Wilson score, no correction)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0000, 0.1611),
        (1, 29, 0.0061, 0.1718),
    ],
)
def test_wilson_matches_newcombe_table(k: int, n: int, low: float, high: float) -> None:
    lo, hi = wilson_interval(k, n, 0.95)
    assert float(lo) == pytest.approx(low, abs=5e-5)
    assert float(hi) == pytest.approx(high, abs=5e-5)


def test_wilson_hand_values_and_edges() -> None:
    z2 = 1.959963984540054**2
    # k = n: the lower end is n/(n + z²); k = 0: the upper end is z²/(n + z²).
    lo, hi = wilson_interval(np.array([10, 0]), np.array([10, 10]))
    assert lo[0] == pytest.approx(10 / (10 + z2), rel=1e-12)
    assert hi[0] == 1.0
    assert lo[1] == 0.0
    assert hi[1] == pytest.approx(z2 / (10 + z2), rel=1e-12)
    # Symmetric about 1/2 for k = n/2.
    lo, hi = wilson_interval(5, 10)
    assert float(lo + hi) == pytest.approx(1.0, abs=1e-15)
    lo, hi = wilson_interval(0, 0)
    assert np.isnan(lo) and np.isnan(hi)
    with pytest.raises(DcgameError, match="successes: expected 0 <= successes <= trials"):
        wilson_interval(3, 2)
    with pytest.raises(DcgameError, match=r"confidence: expected a value in \(0, 1\), got 1.5"):
        wilson_interval(1, 2, 1.5)


# --------------------------------------------------------------------------- bootstrap


@pytest.mark.parametrize("method", ["order_statistic", "resample"])
@pytest.mark.parametrize(
    "x",
    [
        np.array([3.0, -1.0, 7.5, 0.2, 2.0]),  # odd n, distinct
        np.array([1.0, 4.0, 4.0, -2.0, 9.0, 1.0]),
    ],  # even n, with ties  # fmt: skip
    ids=["odd", "even-ties"],
)
def test_bootstrap_median_has_the_exact_bootstrap_distribution(x: np.ndarray, method: str) -> None:
    support, prob = _exact_median_distribution(x)
    B = 200_000
    draws = bootstrap_medians(x, n_resamples=B, rng=np.random.default_rng(7), method=method)[0]
    assert set(np.unique(draws)) <= set(support)
    assert _max_cdf_gap(draws, support, prob) < _dkw(B)


def test_order_statistic_bootstrap_matches_binomial_closed_form() -> None:
    # odd n = 2m − 1, distinct values: P(median* ≤ x_(k)) = P(Binomial(n, k/n) ≥ m).
    n, m = 21, 11
    x = np.random.default_rng(3).normal(size=n)
    xs = np.sort(x)
    k = np.arange(1, n + 1)
    exact_cdf = sps.binom.sf(m - 1, n, k / n)
    B = 100_000
    draws = bootstrap_medians(x, n_resamples=B, rng=np.random.default_rng(11))[0]
    empirical = np.searchsorted(np.sort(draws), xs, side="right") / B
    assert np.max(np.abs(empirical - exact_cdf)) < _dkw(B)


def test_ragged_groups_are_independent_of_their_neighbours_in_distribution() -> None:
    x = np.array([3.0, -1.0, 7.5, 0.2, 2.0])
    support, prob = _exact_median_distribution(x)
    B = 100_000
    groups = [np.arange(12.0), x, np.array([]), np.array([4.25])]
    reps = bootstrap_medians(groups, n_resamples=B, rng=np.random.default_rng(5))
    assert reps.shape == (4, B)
    assert _max_cdf_gap(reps[1], support, prob) < _dkw(B)
    assert np.all(np.isnan(reps[2]))
    assert np.all(reps[3] == 4.25)


def test_median_ci_contains_the_sample_median_and_is_deterministic() -> None:
    for seed in range(5):
        x = np.random.default_rng(seed).lognormal(size=51 + 10 * seed)
        ci = median_ci(x, rng=np.random.default_rng(100 + seed))[0]
        assert ci[0] <= np.median(x) <= ci[1]
        again = median_ci(x, rng=np.random.default_rng(100 + seed))[0]
        np.testing.assert_array_equal(ci, again)
    other = median_ci(x, rng=np.random.default_rng(999))[0]
    assert not np.array_equal(ci, other)


def test_median_ci_shrinks_with_n_at_the_asymptotic_rate() -> None:
    # Median of N(0, 1): standard error √(π/2)/√n, so the 95% width → 2·1.96·1.2533/√n.
    widths = {}
    for n in (401, 10_001):
        w = []
        for s in range(8):
            x = np.random.default_rng(s).normal(size=n)
            lo, hi = median_ci(x, rng=np.random.default_rng(50 + s), n_resamples=4000)[0]
            w.append(hi - lo)
        widths[n] = np.mean(w)
    assert widths[10_001] < widths[401] / 3.0
    theory = 2 * 1.959963984540054 * np.sqrt(np.pi / 2) / np.sqrt(10_001)
    assert widths[10_001] == pytest.approx(theory, rel=0.15)


def test_bootstrap_input_errors() -> None:
    with pytest.raises(DcgameError, match="rng: expected a numpy.random.Generator"):
        median_ci(np.ones(3), rng=1)  # type: ignore[arg-type]
    with pytest.raises(DcgameError, match=r"values\[0\]: contains non-finite values"):
        median_ci(np.array([1.0, np.nan]), rng=np.random.default_rng(0))
    with pytest.raises(DcgameError, match="n_resamples: expected a positive integer, got 0"):
        median_ci(np.ones(3), rng=np.random.default_rng(0), n_resamples=0)
    with pytest.raises(DcgameError, match="method: expected 'order_statistic' or 'resample'"):
        bootstrap_medians(np.ones(3), n_resamples=2, rng=np.random.default_rng(0), method="x")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- reversal and summary


def _runs(fixed: list[float], switching: list[float], delays: list[float] | None = None) -> pd.DataFrame:
    rows = []
    for i, (f, s) in enumerate(zip(fixed, switching)):
        seed = 1018 + i
        d = np.nan if delays is None else delays[i]
        rows += [
            {"seed": seed, "scenario": "fixed_beta1", "r_s": 0.25, "relative_cost_pct": 100.0,
             "aggregate_delay": 0.0},
            {"seed": seed, "scenario": "fixed_beta1", "r_s": 1.0, "relative_cost_pct": f,
             "aggregate_delay": 0.0},
            {"seed": seed, "scenario": "H200_beta1", "r_s": 0.25, "relative_cost_pct": 100.0,
             "aggregate_delay": d},
            {"seed": seed, "scenario": "H200_beta1", "r_s": 1.0, "relative_cost_pct": s,
             "aggregate_delay": d},
        ]  # fmt: skip
    return pd.DataFrame(rows)


def test_reversal_table_counts_seeds_by_the_documented_rule() -> None:
    # seed:      1018   1019  1020   1021   (fixed ≥ 100 and switching < 100)
    runs = _runs([105.0, 99.0, 120.0, 100.0], [95.0, 90.0, 101.0, 99.9])
    table = reversal_table(runs)
    assert list(table["scenario"]) == ["H200_beta1"] and list(table["r_s"]) == [1.0]
    row = table.iloc[0]
    assert row["reversal_seeds"] == 2 and row["reversal_n"] == 4 and row["reversal_share"] == 0.5
    lo, hi = wilson_interval(2, 4)
    assert row["reversal_share_ci_low"] == lo and row["reversal_share_ci_high"] == hi
    # Noise-only reference: 3 of the 4 fixed-mode seeds are at >= 100 %, so 3·1 of the 4·3 ordered
    # pairs of distinct seeds "reverse" the fixed scenario against itself.
    assert row["reversal_share_noise"] == 3 * 1 / (4 * 3)
    with pytest.raises(DcgameError, match="duplicate"):
        reversal_table(pd.concat([runs, runs.iloc[:1]]))


def test_the_noise_reference_is_the_pair_share_of_a_brute_force_count() -> None:
    rng = np.random.default_rng(11)
    fixed = list(100 + rng.normal(0.5, 2.0, 30))
    runs = _runs(fixed, list(100 + rng.normal(0, 2.0, 30)))
    got = reversal_table(runs).iloc[0]["reversal_share_noise"]
    pairs = [(a, b) for i, a in enumerate(fixed) for j, b in enumerate(fixed) if i != j]
    assert got == pytest.approx(np.mean([a >= 100 and b < 100 for a, b in pairs]), rel=1e-15)
    # all seeds on one side: noise alone cannot reverse
    assert reversal_table(_runs([101.0] * 5, [90.0] * 5)).iloc[0]["reversal_share_noise"] == 0.0


def test_summarise_part2_ci_appends_intervals() -> None:
    rng = np.random.default_rng(2)
    n = 41
    runs = _runs(list(100 + rng.normal(5, 3, n)), list(100 + rng.normal(-2, 3, n)),
                 list(rng.integers(20, 60, n).astype(float)))  # fmt: skip
    runs.loc[runs["seed"] == 1018, "aggregate_delay"] = np.nan  # a failed seed
    quartiles = summarise_part2(runs, bootstrap_seed=None)
    table = summarise_part2_ci(runs, rng=np.random.default_rng(1), n_resamples=500, summary=quartiles)
    assert list(table.columns[-len(CI_COLUMNS) - 1 : -1]) == CI_COLUMNS
    assert table.columns[-1] == "reversal_share_noise"
    # the paper summary is exactly this extension with the documented seed
    with_seed = summarise_part2(runs, bootstrap_seed=1, n_resamples=500, fixed="fixed_beta1")
    pd.testing.assert_frame_equal(with_seed, table)
    assert np.all(table["cost_median_ci_low"] <= table["cost_median"])
    assert np.all(table["cost_median"] <= table["cost_median_ci_high"])
    sw = table[table["scenario"] == "H200_beta1"]
    assert np.all(sw["delay_median_ci_low"] <= sw["delay_median"])
    assert np.all(sw["delay_median"] <= sw["delay_median_ci_high"])
    # Only (switching scenario, r_s ≠ baseline) rows carry a reversal share.
    has = table["reversal_share"].notna()
    assert list(table.loc[has, ["scenario", "r_s"]].itertuples(index=False, name=None)) == [
        ("H200_beta1", 1.0)
    ]
    fixed = runs[(runs.scenario == "fixed_beta1") & (runs.r_s == 1.0)].set_index("seed")["relative_cost_pct"]
    sw1 = runs[(runs.scenario == "H200_beta1") & (runs.r_s == 1.0)].set_index("seed")["relative_cost_pct"]
    expected = int(((fixed >= 100) & (sw1 < 100)).sum())
    assert table.loc[has, "reversal_seeds"].iloc[0] == expected
    again = summarise_part2_ci(runs, rng=np.random.default_rng(1), n_resamples=500, summary=quartiles)
    pd.testing.assert_frame_equal(table, again)
