"""dcgame.metrics: detection delays and failures on hand-made belief sequences; cost metrics."""

from __future__ import annotations

import numpy as np

from dcgame.metrics import (
    DETECTED,
    DIVERGED,
    MISSED,
    PREHELD,
    aggregate_delay,
    belief_error_step,
    detection_delays,
    outcome_names,
    relative_cost,
    switch_outcomes,
)

THR = 0.99


def _modes(*segments):
    return np.concatenate([np.full(length, mode) for mode, length in segments])


def test_delay_zero_when_threshold_met_at_the_switch_step():
    modes = _modes((0, 5), (1, 5))
    pi_true = np.full(10, 0.995)
    times, delays = detection_delays(modes, pi_true, THR)
    np.testing.assert_array_equal(times, [5])
    np.testing.assert_array_equal(delays, [0.0])


def test_delay_counts_from_the_switch_and_equality_counts():
    modes = _modes((0, 4), (1, 6), (0, 5))
    pi_true = np.array([0.6, 0.7, 0.999, 0.999,  # before any switch: ignored
                        0.01, 0.2, 0.5, THR, 0.995, 0.999,  # switch at 4, threshold met exactly at 7
                        0.3, 0.98, 0.9899999, 0.99, 1.0])  # switch at 10, first >= 0.99 at 13  # fmt: skip
    times, delays = detection_delays(modes, pi_true, THR)
    np.testing.assert_array_equal(times, [4, 10])
    np.testing.assert_array_equal(delays, [3.0, 3.0])
    assert aggregate_delay(delays[None])[0] == 6.0


def test_failure_when_threshold_not_met_before_the_next_switch():
    modes = _modes((0, 3), (1, 3), (0, 4))
    # belief in the active mode reaches 0.99 only after the second switch has already happened
    pi_true = np.array([0.9, 0.9, 0.9, 0.5, 0.8, 0.98, 0.995, 0.1, 0.1, 0.1])
    times, delays = detection_delays(modes, pi_true, THR)
    np.testing.assert_array_equal(times, [3, 6])
    assert np.isnan(delays[0])  # never ≥ 0.99 within [3, 6)
    assert delays[1] == 0.0  # 0.995 at step 6 counts for the switch at 6, not the one at 3
    assert np.isnan(aggregate_delay(delays[None])[0])


def test_failure_of_the_last_switch_at_the_horizon():
    modes = _modes((0, 4), (1, 4))
    pi_true = np.array([1, 1, 1, 1, 0.2, 0.5, 0.9, 0.989])
    _, delays = detection_delays(modes, pi_true, THR)
    assert np.isnan(delays[0])


def test_no_switch_gives_no_delays_and_no_aggregate():
    times, delays = detection_delays(np.zeros(6, dtype=int), np.full(6, 0.5), THR)
    assert times.shape == (0,) and delays.shape == (0,)
    # a trajectory without a switch has no delay: NaN, never 0
    assert np.all(np.isnan(aggregate_delay(np.empty((3, 0)))))


def test_batched_delays_pad_and_aggregate_respects_switch_counts():
    modes = np.stack([_modes((0, 3), (1, 3), (0, 3)), np.zeros(9, dtype=int)])
    pi_true = np.stack([np.array([0.6, 0.6, 0.6, 0.1, 0.995, 0.995, 0.2, 0.3, 0.999]), np.full(9, 0.5)])
    times, delays = detection_delays(modes, pi_true, THR)
    np.testing.assert_array_equal(times, [[3, 6], [-1, -1]])
    np.testing.assert_array_equal(delays[0], [1.0, 2.0])
    assert np.all(np.isnan(delays[1]))  # padding
    np.testing.assert_array_equal(aggregate_delay(delays, np.array([2, 0])), [3.0, np.nan])
    # without the switch counts, padding would be read as failures
    assert np.isnan(aggregate_delay(delays)[1])


def test_relative_cost_is_percent_of_baseline():
    np.testing.assert_allclose(relative_cost([50.0, 150.0, 200.0], [100.0, 100.0, 50.0]), [50, 150, 400])


def test_belief_error_two_modes_and_total_variation_for_three():
    b2 = np.array([[0.7, 0.3], [0.7, 0.3]])
    np.testing.assert_allclose(belief_error_step(b2, np.array([0, 1])), [0.3, 0.7], rtol=1e-15)
    b3 = np.array([[0.2, 0.3, 0.5]])
    np.testing.assert_allclose(belief_error_step(b3, np.array([2])), [0.5], rtol=1e-15)


def _two_mode_belief(held: list[int]) -> np.ndarray:
    """A belief (T, 2) that holds mode held[k] at step k with 0.995 (−1: holds neither, 0.5)."""
    belief = np.full((len(held), 2), 0.5)
    for k, mode in enumerate(held):
        if mode >= 0:
            belief[k, mode], belief[k, 1 - mode] = 0.995, 0.005
    return belief


def _outcomes_of(modes, held):
    modes = np.asarray(modes)
    belief = _two_mode_belief(held)
    pi_true = belief[np.arange(len(modes)), modes]
    times, delays, preheld = detection_delays(modes, pi_true, THR, belief=belief)
    codes = switch_outcomes(delays[None], preheld[None], np.array([len(times)]))[0]
    return times, delays, preheld, codes


def test_every_outcome_on_a_decision_sequence_with_a_known_answer():
    # switch 0->1 at 3: held 1 from 5 on: detected, delay 2;
    # switch 1->0 at 7: the detector never holds 0 in [7, 10): missed;
    # switch 0->1 at 10: held 1 already at 9 (it never left 1): pre-held, not a delay of 0.
    modes = [0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 1, 1]
    held = [0, 0, 0, 0, -1, 1, 1, 1, 1, 1, 1, 1]
    times, delays, preheld, codes = _outcomes_of(modes, held)
    np.testing.assert_array_equal(times, [3, 7, 10])
    np.testing.assert_array_equal(codes, [DETECTED, MISSED, PREHELD])
    np.testing.assert_array_equal(preheld, [False, False, True])
    assert delays[0] == 2.0 and np.isnan(delays[1])
    assert outcome_names(codes).tolist() == ["detected", "missed", "pre-held"]
    # the aggregate is NaN as soon as one switch was not detected (missed or pre-held)
    assert np.isnan(aggregate_delay(delays[None], np.array([3]), preheld[None])[0])
    assert aggregate_delay(delays[None, :1], np.array([1]), preheld[None, :1])[0] == 2.0


def test_a_detection_from_the_switch_steps_own_measurement_is_a_delay_of_zero():
    # not held at k_s − 1 = 2, held at k_s = 3 (y_3 already comes from mode 1): detected, delay 0
    modes = [0, 0, 0, 1, 1]
    held = [0, 0, -1, 1, 1]
    _, delays, preheld, codes = _outcomes_of(modes, held)
    assert codes.tolist() == [DETECTED] and delays.tolist() == [0.0] and not preheld[0]


def test_pre_held_then_lost_for_the_whole_segment_is_a_miss():
    # held 1 at k_s − 1 but never within [k_s, T): missed takes precedence over pre-held
    modes = [0, 0, 1, 1, 1]
    held = [0, 1, 0, 0, 0]
    _, delays, preheld, codes = _outcomes_of(modes, held)
    assert preheld[0] and np.isnan(delays[0]) and codes.tolist() == [MISSED]


def test_outcome_codes_pad_and_mark_diverged_runs():
    delays = np.array([[1.0, np.nan], [0.0, 2.0], [3.0, np.nan]])
    preheld = np.array([[False, False], [True, False], [False, False]])
    codes = switch_outcomes(delays, preheld, np.array([1, 2, 2]), diverged=np.array([False, False, True]))
    np.testing.assert_array_equal(codes, [[DETECTED, -1], [PREHELD, DETECTED], [DIVERGED, DIVERGED]])


def test_every_schedule_kind_gives_the_categories_of_a_per_step_count():
    """Fixed, periodic and Markov mode sequences against a plain per-step loop written here."""
    from dcgame.schedules import FixedSchedule, MarkovSchedule, PeriodicSchedule

    rng = np.random.default_rng(3)
    T = 300
    schedules = [FixedSchedule(0), PeriodicSchedule(40),
                 MarkovSchedule(np.array([[0.97, 0.03], [0.05, 0.95]]), initial=0, seed=5)]  # fmt: skip
    for schedule in schedules:
        modes = np.asarray(schedule.modes(T), dtype=np.int64)
        held = rng.choice([-1, 0, 1], size=T, p=[0.2, 0.4, 0.4]).tolist()
        times, delays, preheld, codes = _outcomes_of(modes, held)
        expected = []
        for k in range(1, T):
            if modes[k] == modes[k - 1]:
                continue
            j = modes[k]
            end = next((e for e in range(k + 1, T) if modes[e] != j), T)
            hits = [e for e in range(k, end) if held[e] == j]
            expected.append("missed" if not hits else "pre-held" if held[k - 1] == j else "detected")
        assert outcome_names(codes).tolist() == expected
        if not expected:
            assert np.isnan(aggregate_delay(delays[None], np.array([0]), preheld[None])[0])
