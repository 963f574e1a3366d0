"""CUSUM on i.i.d. Gaussian LLRs: ARL₀ against Siegmund, mean delay against Siegmund and Wald (10⁴ runs)."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection.classical import (
    SIEGMUND_RHO,
    first_alarm_times,
    gaussian_overshoot,
    siegmund_arl,
    wald_delay,
)
from dcgame.changedetection.metrics import RunRecords, arl0
from dcgame.changedetection.statistics import cusum_init, cusum_step

RUNS = 10_000


def gaussian_llr(rng: np.random.Generator, mean: float, sd: float):
    """Two-mode log-likelihoods whose ratio log 𝓛(1) − log 𝓛(0) is N(mean, sd²), i.i.d. over steps."""

    def draw(k: int) -> np.ndarray:
        llr = rng.normal(mean, sd, RUNS)
        return np.stack([np.zeros(RUNS), llr], axis=1)

    return draw


def test_siegmund_constant():
    # ρ = −ζ(1/2)/√(2π), the 0.583 of "h + 1.166σ".
    assert SIEGMUND_RHO == pytest.approx(0.5826, abs=1e-4)
    assert siegmund_arl(2.0, 0.0, 1.0) == pytest.approx((2.0 + 2 * SIEGMUND_RHO) ** 2)


def test_cusum_arl0_agrees_with_siegmund():
    rng = np.random.default_rng(90)
    h, mean, sd, horizon = 4.0, -0.5, 1.0, 6000
    first = first_alarm_times(
        cusum_step, cusum_init(np.zeros(RUNS, int), 2), gaussian_llr(rng, mean, sd), horizon, h=h
    )
    runs = RunRecords(np.zeros(RUNS, int), (first >= 0).astype(int), first, np.full(RUNS, horizon))
    measured = arl0(runs)
    lengths = first[first >= 0] + 1.0
    se = lengths.std(ddof=1) / np.sqrt(lengths.size)
    predicted = siegmund_arl(h, mean, sd)
    assert abs(measured.estimate - predicted) < 3 * se
    assert measured.lower < predicted < measured.upper


def test_cusum_mean_delay_agrees_with_siegmund_and_wald():
    rng = np.random.default_rng(91)
    h, mean, sd = 5.0, 0.5, 1.0
    first = first_alarm_times(
        cusum_step, cusum_init(np.zeros(RUNS, int), 2), gaussian_llr(rng, mean, sd), 500, h=h
    )
    assert np.all(first >= 0)
    delay = first + 1.0  # an alarm at step k has used k + 1 post-change increments
    se = delay.std(ddof=1) / np.sqrt(RUNS)
    assert abs(delay.mean() - siegmund_arl(h, mean, sd)) < 3 * se
    assert abs(delay.mean() - wald_delay(h, mean, sd)) < 3 * se
    # Without the reflection term Wald's SPRT form overestimates the CUSUM delay by E[−min S]/μ.
    assert wald_delay(h, mean, sd, reflection=False) - delay.mean() > 10 * se


def test_lorden_overshoot_matches_a_random_walk():
    rng = np.random.default_rng(92)
    mean, sd, level = 0.5, 1.0, 40.0
    steps = rng.normal(mean, sd, (RUNS, 200))
    walk = np.cumsum(steps, axis=1)
    crossed = np.argmax(walk >= level, axis=1)
    assert np.all(walk[np.arange(RUNS), crossed] >= level)
    overshoot = walk[np.arange(RUNS), crossed] - level
    se = overshoot.std(ddof=1) / np.sqrt(RUNS)
    assert abs(overshoot.mean() - gaussian_overshoot(mean, sd)) < 3 * se
