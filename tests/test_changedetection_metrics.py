"""Per-switch delays, misses, anticipation, false alarms, ARL₀ and switch-pooled summaries."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection.metrics import (
    RunRecords,
    arl0,
    belief_holds,
    decision_holds,
    detection_records,
    operating_curve,
    summarise,
)
from dcgame.changedetection.replay import replay_tempered_bayes
from dcgame.controller import weight_matrices
from dcgame.detector import DetectorConfig, initial_belief
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.errors import DcgameError
from dcgame.noise import noise_for_seeds
from dcgame.schedules import MarkovSchedule, PeriodicSchedule

MODES = [
    [0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 1, 1],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
]
DECISIONS = [
    [0, 0, 1, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1],
    [0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0],
]


def test_records_by_hand():
    switches, runs = detection_records(decision_holds(np.array(DECISIONS), 2), np.array(MODES))
    # Run 0: switch at 4 (0->1) detected at 6; at 8 (1->0) never held 0 before 11: missed;
    # at 11 (0->1) already held 1 at step 10: pre-held, not a detection, no delay (never 0).
    # Run 1 never switches.
    assert switches.run.tolist() == [0, 0, 0]
    assert switches.time.tolist() == [4, 8, 11]
    assert switches.from_mode.tolist() == [0, 1, 0]
    assert switches.to_mode.tolist() == [1, 0, 1]
    np.testing.assert_array_equal(switches.delay, [2.0, np.nan, np.nan])
    assert switches.missed.tolist() == [False, True, False]
    assert switches.preheld.tolist() == [False, False, True]
    assert switches.detected.tolist() == [True, False, False]
    assert switches.dwell.tolist() == [4, 3, 2]
    # False alarms: run 0 leaves the true mode 0 at k=2 (k=8 is the missed switch, not an alarm);
    # run 1 leaves mode 0 at k=5 and k=10.
    assert runs.n_false_alarms.tolist() == [1, 2]
    assert runs.first_false_alarm.tolist() == [2, 5]
    assert runs.n_switches.tolist() == [3, 0]

    summary = summarise(switches, runs)
    assert (summary.n_runs, summary.n_runs_without_switch, summary.n_switches) == (2, 1, 3)
    assert (summary.n_detected, summary.n_missed, summary.n_preheld) == (1, 1, 1)
    assert summary.delay_median == 2.0  # the one detected switch; the pre-held one has no delay
    assert summary.false_alarms_per_1000 == pytest.approx(1000 * 3 / 26)
    assert summary.by_direction[(0, 1)] == {"n": 2, "detected": 1, "rate": 0.5, "delay_median": 2.0}
    assert summary.by_direction[(1, 0)]["rate"] == 0.0


def test_a_late_detection_of_the_previous_mode_is_a_miss_not_a_false_alarm():
    modes = np.array([[0, 0, 1, 1, 0, 0, 0]])
    decisions = np.array([[0, 0, 0, 0, 1, 1, 0]])  # mode 1 held only after it ended
    switches, runs = detection_records(decision_holds(decisions, 2), modes)
    assert switches.missed.tolist() == [True, False]
    # back to 0 at k = 4 while the detector still held 0 at k = 3: pre-held, so no delay
    assert switches.preheld.tolist() == [False, True] and np.isnan(switches.delay[1])
    assert runs.n_false_alarms.tolist() == [0]


def test_arl0_censored_geometric_run_lengths_recover_the_mean():
    rng = np.random.default_rng(11)
    mean, T, N = 50.0, 100, 4000
    first = rng.geometric(1.0 / mean, size=N) - 1  # alarm step k, run length k + 1
    first = np.where(first < T, first, -1)  # censored at T
    runs = RunRecords(np.zeros(N, int), (first >= 0).astype(int), first, np.full(N, T))
    result = arl0(runs)
    assert result.n_censored == int(np.sum(first < 0)) > 0
    assert result.lower < mean < result.upper
    assert result.estimate == pytest.approx(mean, rel=0.05)
    # The naive mean over alarmed runs only is biased low by the censoring.
    assert np.mean(first[first >= 0] + 1) < 0.8 * mean


def test_arl0_refuses_runs_with_switches():
    runs = RunRecords(np.array([1]), np.array([0]), np.array([-1]), np.array([10]))
    with pytest.raises(DcgameError, match="runs: ARL0 needs runs without switches"):
        arl0(runs)


def _paper_batch(model, schedules, seeds, r_s, beta):
    w, v = noise_for_seeds(seeds, model.W, model.V, schedules.shape[1])
    cases = [
        (s, z, r, b) for s in range(len(schedules)) for z in range(len(seeds)) for r in r_s for b in beta
    ]
    arr = np.array(cases, dtype=float)
    return TrajectoryBatch(
        schedules=schedules, schedule_index=arr[:, 0].astype(np.int64), w=w, v=v,
        noise_index=arr[:, 1].astype(np.int64), R=weight_matrices(arr[:, 2], model.n_inputs),
        beta=arr[:, 3].copy(),
    )  # fmt: skip


def test_tempered_bayes_delays_equal_the_engine_on_the_periodic_schedule(model):
    schedules = PeriodicSchedule(200).modes(600)[None]
    batch = _paper_batch(model, schedules, [1018, 1019, 1020], [0.25, 2.0, 16.0], [1.0, 8.0])
    result = simulate(model, batch, traces=True)
    modes = result.traces["mode"]
    switches, runs = detection_records(belief_holds(result.traces["belief"], 0.99), modes)
    np.testing.assert_array_equal(switches.delays_by_run(batch.size), result.detection_delays)
    assert np.array_equal(runs.n_switches, result.n_switches)
    assert switches.missed.sum() == result.failed_switches.sum()
    # The replay of the recorded log-likelihoods gives back the engine's beliefs.
    start = initial_belief(batch.initial_modes(), 2, DetectorConfig())
    replay = replay_tempered_bayes(result.traces["loglik"], start, batch.beta)
    np.testing.assert_allclose(replay, result.traces["belief"], rtol=0, atol=1e-9)


def test_markov_runs_are_summarised_over_switches(model):
    transition = np.array([[0.999, 0.001], [0.05, 0.95]])  # short compromised episodes: misses
    T = 600
    schedules = np.stack([MarkovSchedule(transition, seed).modes(T) for seed in range(10)])
    batch = _paper_batch(model, schedules, [1018], [16.0], [1.0])
    result = simulate(model, batch, traces=True)
    switches, runs = detection_records(belief_holds(result.traces["belief"], 0.99), result.traces["mode"])
    summary = summarise(switches, runs)
    no_switch = int(np.sum(result.n_switches == 0))
    assert summary.n_runs_without_switch == no_switch > 0
    assert summary.n_switches == int(result.n_switches.sum())
    assert summary.n_missed == int(result.failed_switches.sum()) > 0
    # The engine's step-by-step outcomes equal the ones recomputed from the recorded beliefs.
    assert summary.n_preheld == int(result.preheld_switches.sum()) > 0
    np.testing.assert_array_equal(switches.preheld, result.outcomes[switches.run, switches.index] == 1)
    pooled = result.detection_delays[~np.isnan(result.detection_delays)]
    assert summary.n_detected == pooled.size > 0
    assert summary.n_detected + summary.n_missed + summary.n_preheld == summary.n_switches
    assert summary.delay_median == float(np.median(pooled))
    # A run without a switch has no aggregated delay (NaN, never 0); nor has one with a switch
    # missed or pre-held.
    aggregate = result.aggregate_delay
    assert np.all(np.isnan(aggregate[result.n_switches == 0]))
    undetected = (result.failed_switches > 0) | (result.preheld_switches > 0) | (result.n_switches == 0)
    np.testing.assert_array_equal(np.isnan(aggregate), undetected)
    # the numpy reference path records the same outcomes and false alarms
    reference = simulate(model, batch, backend="numpy")
    np.testing.assert_array_equal(reference.outcomes, result.outcomes)
    np.testing.assert_array_equal(reference.extra["n_false_alarms"], result.extra["n_false_alarms"])
    np.testing.assert_array_equal(runs.n_false_alarms, result.extra["n_false_alarms"])


def test_operating_curve_over_the_threshold_is_monotone(model):
    schedules = PeriodicSchedule(200).modes(600)[None]
    batch = _paper_batch(model, schedules, [1018, 1019], [0.25], [1.0])
    result = simulate(model, batch, traces=True)
    belief, modes = result.traces["belief"], result.traces["mode"]
    curve = operating_curve(lambda c: belief_holds(belief, c), [0.6, 0.9, 0.99, 0.999], modes)
    # A higher threshold can only delay the first holding of the new mode.
    assert np.all(np.diff(curve["delay_mean"]) >= 0)
    assert curve["value"].tolist() == [0.6, 0.9, 0.99, 0.999]
