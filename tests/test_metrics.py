"""dcgame.metrics: detection delays and failures on hand-made belief sequences; cost metrics."""

from __future__ import annotations

import numpy as np

from dcgame.metrics import aggregate_delay, belief_error_step, detection_delays, relative_cost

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


def test_no_switch_gives_no_delays_and_zero_aggregate():
    times, delays = detection_delays(np.zeros(6, dtype=int), np.full(6, 0.5), THR)
    assert times.shape == (0,) and delays.shape == (0,)
    np.testing.assert_array_equal(aggregate_delay(np.empty((3, 0))), [0.0, 0.0, 0.0])


def test_batched_delays_pad_and_aggregate_respects_switch_counts():
    modes = np.stack([_modes((0, 3), (1, 3), (0, 3)), np.zeros(9, dtype=int)])
    pi_true = np.stack([np.array([0.6, 0.6, 0.6, 0.1, 0.995, 0.995, 0.2, 0.3, 0.999]), np.full(9, 0.5)])
    times, delays = detection_delays(modes, pi_true, THR)
    np.testing.assert_array_equal(times, [[3, 6], [-1, -1]])
    np.testing.assert_array_equal(delays[0], [1.0, 2.0])
    assert np.all(np.isnan(delays[1]))  # padding
    np.testing.assert_array_equal(aggregate_delay(delays, np.array([2, 0])), [3.0, 0.0])
    # without the switch counts, padding would be read as failures
    assert np.isnan(aggregate_delay(delays)[1])


def test_relative_cost_is_percent_of_baseline():
    np.testing.assert_allclose(relative_cost([50.0, 150.0, 200.0], [100.0, 100.0, 50.0]), [50, 150, 400])


def test_belief_error_two_modes_and_total_variation_for_three():
    b2 = np.array([[0.7, 0.3], [0.7, 0.3]])
    np.testing.assert_allclose(belief_error_step(b2, np.array([0, 1])), [0.3, 0.7], rtol=1e-15)
    b3 = np.array([[0.2, 0.3, 0.5]])
    np.testing.assert_allclose(belief_error_step(b3, np.array([2])), [0.5], rtol=1e-15)
