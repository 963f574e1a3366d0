"""CUSUM, Shiryaev–Roberts and window-limited GLR on hand-made log-likelihood sequences."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection.statistics import (
    cusum_init,
    cusum_step,
    decision_belief,
    run_rule,
    shiryaev_init,
    shiryaev_step,
    window_glr_init,
    window_glr_step,
)
from dcgame.errors import DcgameError


def two_mode(llr):
    """Log-likelihoods (1, T, 2) whose ratio log 𝓛(1) − log 𝓛(0) is ``llr``; log 𝓛(0) is arbitrary."""
    llr = np.asarray(llr, dtype=float)
    base = -3.0 + np.arange(llr.size) % 3  # different at each step: only differences may matter
    return np.stack([base, base + llr], axis=-1)[None]


def test_cusum_alarm_times_and_reset_by_hand():
    # Against mode 0: S = 1, max(0, 1-2)=0, 1.5, 3.5 >= 3 -> alarm at k=3, decide 1, reset.
    # Against mode 1 the ratio is -llr: 0.5 -> max(0,-0.5)=0; llr=-4 -> S=4 >= 3 -> alarm at k=5.
    llr = [1.0, -2.0, 1.5, 2.0, 0.5, -4.0, 0.0]
    trace = run_rule(cusum_step, cusum_init([0], 2), two_mode(llr), h=3.0)
    assert trace.alarm[0].tolist() == [False, False, False, True, False, True, False]
    assert trace.decision[0].tolist() == [0, 0, 0, 1, 1, 0, 0]
    np.testing.assert_allclose(trace.stat[0, :, 1], [1.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(trace.stat[0, :, 0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # Without reset the statistic would have stayed above h: check the reset made k=4 quiet.
    assert not trace.alarm[0, 4]


def test_cusum_one_statistic_per_alternative_for_three_modes():
    # Against mode 0: S1 = 1, 2 and S2 = 2, 4 >= 3.5 -> alarm at k=1 on mode 2, reset.
    # Against mode 2: k=2 ratios (1, 2) -> S = (1, 2); k=3 ratios (1, 4) -> S = (2, 6): alarm on the
    # largest, mode 1, although mode 0 is also positive.
    loglik = np.array([[[0.0, 1.0, 2.0], [0.0, 1.0, 2.0], [0.0, 1.0, -1.0], [0.0, 3.0, -1.0]]])
    trace = run_rule(cusum_step, cusum_init([0], 3), loglik, h=3.5)
    assert trace.alarm[0].tolist() == [False, True, False, True]
    assert trace.decision[0].tolist() == [0, 2, 2, 1]
    np.testing.assert_allclose(trace.stat[0, 0], [0.0, 1.0, 2.0])
    np.testing.assert_allclose(trace.stat[0, 2], [1.0, 2.0, 0.0])
    np.testing.assert_allclose(trace.stat[0, 3], [0.0, 0.0, 0.0])


def test_cusum_batch_rows_are_independent_and_h_per_row():
    # h = 2: alarm at k=1, then against mode 1 the ratios are +1, +1 -> alarm at k=3.
    # h = 3: S = 1, 2, 1, 0 -> never.
    llr = np.array([1.0, 1.0, -1.0, -1.0])
    loglik = np.concatenate([two_mode(llr), two_mode(llr)])
    trace = run_rule(cusum_step, cusum_init([0, 0], 2), loglik, h=np.array([2.0, 3.0]))
    assert np.flatnonzero(trace.alarm[0]).tolist() == [1, 3]
    assert np.flatnonzero(trace.alarm[1]).tolist() == []
    single = run_rule(cusum_step, cusum_init([0], 2), loglik[1:], h=3.0)
    np.testing.assert_array_equal(single.stat[0], trace.stat[1])


def test_shiryaev_roberts_recursion_by_hand():
    # R_k = (1 + R_{k-1}) e^{llr}: 1, 2*2 = 4, 5*0.5 = 2.5, 3.5*4 = 14 >= 10 -> alarm at k=3.
    llr = np.log([1.0, 2.0, 0.5, 4.0, 1.0])
    trace = run_rule(shiryaev_step, shiryaev_init([0], 2), two_mode(llr), h=np.log(10.0))
    np.testing.assert_allclose(np.exp(trace.stat[0, :3, 1]), [1.0, 4.0, 2.5])
    assert trace.alarm[0].tolist() == [False, False, False, True, False]
    assert trace.decision[0, 3] == 1
    # After the alarm, against mode 1: R = (1 + 0) * e^{-0} = 1 at k=4, on mode 0.
    np.testing.assert_allclose(np.exp(trace.stat[0, 4, 0]), 1.0)


def test_bayesian_shiryaev_is_the_posterior_odds_of_a_geometric_change_over_rho():
    rng = np.random.default_rng(3)
    rho, T = 0.05, 12
    llr = rng.normal(0.0, 1.0, T)
    trace = run_rule(shiryaev_step, shiryaev_init([0], 2), two_mode(llr), h=1e6, rho=rho)
    lam = np.exp(llr)
    for k in range(T):
        # P(ν = j) = ρ(1-ρ)^j for a change at step j; the data likelihood ratio is Π_{t=j..k} Λ_t.
        changed = sum(rho * (1 - rho) ** j * np.prod(lam[j : k + 1]) for j in range(k + 1))
        not_changed = (1 - rho) ** (k + 1)
        np.testing.assert_allclose(np.exp(trace.stat[0, k, 1]), changed / not_changed / rho, rtol=1e-12)


def test_window_glr_and_sliding_sum_by_hand():
    llr = [1.0, -2.0, 3.0, -1.0, 0.5]
    glr = run_rule(window_glr_step, window_glr_init([0], 2, 3), two_mode(llr), h=100.0)
    # k=3 covers steps 1..3 (-2, 3, -1): suffix sums -1, 2, 0 -> 2; k=4 covers 3, -1, 0.5 -> 2.5.
    np.testing.assert_allclose(glr.stat[0, :, 1], [1.0, -1.0, 3.0, 2.0, 2.5])
    total = run_rule(window_glr_step, window_glr_init([0], 2, 3), two_mode(llr), h=100.0, statistic="sum")
    np.testing.assert_allclose(total.stat[0, :, 1], [1.0, -1.0, 2.0, 0.0, 2.5])
    assert not glr.alarm.any()


def test_window_glr_alarm_empties_the_window():
    llr = [1.0, -2.0, 3.0, -1.0, 0.5]
    trace = run_rule(window_glr_step, window_glr_init([0], 2, 3), two_mode(llr), h=2.5)
    assert trace.alarm[0].tolist() == [False, False, True, False, False]
    assert trace.decision[0].tolist() == [0, 0, 1, 1, 1]
    # Against mode 1 from k=3 on, only steps after the alarm: ratio 1 at k=3; -0.5 at k=4 -> max(-0.5, 0.5).
    np.testing.assert_allclose(trace.stat[0, 3:, 0], [1.0, 0.5])


def test_decision_belief_floors_like_the_bayes_detector():
    belief = decision_belief(np.array([[0, 2]]), 3, 1e-3)
    np.testing.assert_allclose(belief[0, 0], np.array([1.0, 1e-3, 1e-3]) / 1.002)
    np.testing.assert_allclose(belief[0, 1], np.array([1e-3, 1e-3, 1.0]) / 1.002)
    np.testing.assert_allclose(belief.sum(axis=-1), 1.0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: cusum_step(cusum_init([0], 2), np.zeros((1, 2)), -1.0),
            "h: expected a positive number, got -1.0",
        ),
        (lambda: cusum_init([0], 1), "n_modes: a change detector needs at least two modes, got 1"),
        (lambda: window_glr_init([0], 2, 0), "window: expected a positive integer, got 0"),
        (
            lambda: shiryaev_step(shiryaev_init([0], 2), np.zeros((1, 2)), 1.0, rho=1.0),
            "rho: expected a probability in [0, 1), got 1.0",
        ),
    ],
)
def test_bad_parameters_name_the_field(call, message):
    with pytest.raises(DcgameError) as info:
        call()
    assert str(info.value) == message


@pytest.mark.parametrize("statistic", ["glr", "sum"])
def test_window_glr_equals_a_plain_loop_with_alarms(statistic):
    rng = np.random.default_rng(7)
    N, T, M, W, h = 5, 120, 3, 6, 2.5
    loglik = rng.normal(0.0, 1.0, (N, T, M))
    trace = run_rule(
        window_glr_step, window_glr_init(np.zeros(N, int), M, W), loglik, h=h, statistic=statistic
    )
    for n in range(N):
        decided, since = 0, []  # log-likelihood vectors since the last alarm
        for k in range(T):
            since.append(loglik[n, k])
            recent = np.array(since[-W:])
            llr = recent - recent[:, [decided]]
            suffix = np.cumsum(llr[::-1], axis=0)  # sums over the 1, 2, … newest steps
            stat = suffix.max(axis=0) if statistic == "glr" else suffix[-1]
            stat[decided] = -np.inf
            best = int(np.argmax(stat))
            if stat[best] >= h:
                decided, since = best, []
                assert trace.alarm[n, k]
            else:
                assert not trace.alarm[n, k]
                np.testing.assert_allclose(trace.stat[n, k], stat, rtol=1e-12, atol=1e-12)
            assert trace.decision[n, k] == decided
    assert trace.alarm.sum() > 5
