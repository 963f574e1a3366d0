"""The interval helpers of benchmarks/detectors_closed_loop_table.py against independent oracles:
the normal-theory interval of a mean (seeds i.i.d.), the paired difference, the delta method for
a ratio of means, and the defining tail probabilities of the exact (Garwood) Poisson interval."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from dcgame.changedetection import SwitchRecords

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from detectors_closed_loop_table import (  # noqa: E402
    _gap_share,
    _mean,
    _mean_difference,
    _mean_ratio,
    per_seed_delays,
    poisson_rate_ci,
    seed_bootstrap_ci,
)


def test_bootstrap_of_a_mean_matches_the_normal_interval():
    x = np.random.default_rng(1).exponential(3.0, size=4000)
    est, low, high = seed_bootstrap_ci(_mean, (x,), rng=np.random.default_rng(2), n_resamples=4000)
    half = 1.959964 * x.std(ddof=1) / np.sqrt(x.size)
    assert est == pytest.approx(x.mean(), rel=1e-12)
    # Percentile bootstrap vs x̄ ± z·s/√n: the ends agree to a few per cent of the half-width.
    assert low == pytest.approx(x.mean() - half, abs=0.08 * half)
    assert high == pytest.approx(x.mean() + half, abs=0.08 * half)


def test_paired_difference_uses_the_pairing():
    rng = np.random.default_rng(3)
    common = rng.normal(0.0, 10.0, size=3000)  # shared noise: large, cancels in the pair
    a, b = common + 1.0 + rng.normal(0, 1, 3000), common + rng.normal(0, 1, 3000)
    est, low, high = seed_bootstrap_ci(_mean_difference, (a, b), rng=np.random.default_rng(4))
    d = a - b
    half = 1.959964 * d.std(ddof=1) / np.sqrt(d.size)
    assert est == pytest.approx(d.mean(), rel=1e-12)
    assert high - low == pytest.approx(2 * half, rel=0.1)  # unpaired would be ~10x wider


def test_ratio_of_means_matches_the_delta_method():
    rng = np.random.default_rng(5)
    b = rng.gamma(4.0, 1.0, size=5000)
    a = 1.5 * b + rng.normal(0, 1, 5000)
    est, low, high = seed_bootstrap_ci(_mean_ratio, (a, b), rng=np.random.default_rng(6), n_resamples=4000)
    r = a.mean() / b.mean()
    # Delta method: var(r̂) ≈ var(a − r b) / (n b̄²)
    se = (a - r * b).std(ddof=1) / (np.sqrt(a.size) * b.mean())
    assert est == pytest.approx(r, rel=1e-12)
    assert low == pytest.approx(r - 1.959964 * se, abs=0.1 * se * 1.96)
    assert high == pytest.approx(r + 1.959964 * se, abs=0.1 * se * 1.96)


def test_gap_share_closed_form():
    bayes = np.array([[10.0, 12.0, 14.0]])
    det, oracle = bayes - np.array([[1.0, 2.0, 3.0]]), bayes - np.array([[4.0, 4.0, 4.0]])
    assert _gap_share(bayes, det, oracle)[0] == pytest.approx(0.5)


def test_poisson_interval_is_the_exact_garwood_one():
    for k in (0, 1, 4, 222):
        low, high = poisson_rate_ci(k, 6000.0)
        # Garwood ends satisfy P(X ≥ k | μ = low) = 0.025 and P(X ≤ k | μ = high) = 0.025.
        if k > 0:
            assert stats.poisson.sf(k - 1, low * 6000.0) == pytest.approx(0.025, rel=1e-9)
        else:
            assert low == 0.0
        assert stats.poisson.cdf(k, high * 6000.0) == pytest.approx(0.025, rel=1e-9)


def test_per_seed_delays_places_each_switch_on_its_run_and_refuses_other_schedules():
    sw = SwitchRecords(
        run=np.array([1, 0, 0, 1]),
        index=np.array([0, 0, 1, 1]),
        time=np.array([200, 200, 400, 400]),
        from_mode=np.array([0, 0, 1, 1]),
        to_mode=np.array([1, 1, 0, 0]),
        delay=np.array([7.0, 5.0, 2.0, 3.0]),
        missed=np.array([False, False, False, True]),
        preheld=np.zeros(4, dtype=bool),
        dwell=np.full(4, 200),
    )
    d = per_seed_delays(sw, 2)
    np.testing.assert_array_equal(d[(0, 1)], [5.0, 7.0])
    np.testing.assert_array_equal(d[(1, 0)], [2.0, np.nan])
    with pytest.raises(RuntimeError, match="exactly one 0->1 switch per run"):
        per_seed_delays(sw, 3)
