"""The ``detection`` metric component counts false alarms in the step exactly as
:func:`dcgame.changedetection.detection_records` counts them on recorded traces (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection import (
    CusumDetector,
    DetectionMetrics,
    belief_holds,
    detection_records,
)
from dcgame.components.metrics import PaperMetrics
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.model import paper_model
from dcgame.noise import noise_for_seeds
from dcgame.schedules import FixedSchedule, SwitchTimesSchedule


def _batch(horizon: int = 300):
    model = paper_model()
    schedules = [FixedSchedule(0), FixedSchedule(1), SwitchTimesSchedule((60, 150, 160), (1, 0, 1), 0)]
    seeds = (11, 12, 13)
    rows = np.stack([s.modes(horizon) for s in schedules])
    w, v = noise_for_seeds(seeds, model.W, model.V, horizon)
    n_s, n_seed = len(schedules), len(seeds)
    sched_i = np.repeat(np.arange(n_s), n_seed)
    noise_i = np.tile(np.arange(n_seed), n_s)
    N = len(sched_i)
    batch = TrajectoryBatch(schedules=rows, schedule_index=sched_i, w=w, v=v, noise_index=noise_i,
                            R=np.full((N, 1, 1), 2.0), beta=np.full(N, 1.0), seeds=seeds)  # fmt: skip
    return model, batch


@pytest.mark.parametrize("rule", [None, CusumDetector(h=1.0)], ids=["tempered_bayes", "cusum_h1"])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_false_alarms_counted_in_the_step_equal_the_trace_oracle(rule, backend) -> None:
    model, batch = _batch()
    metrics = DetectionMetrics(threshold=0.9)
    result = simulate(model, batch, detector=rule, metrics=metrics, traces=True, backend=backend,
                      kernel="scalar")  # fmt: skip
    holds = belief_holds(result.traces["belief"], 0.9)
    switches, runs = detection_records(holds, result.traces["mode"])
    np.testing.assert_array_equal(result.extra["n_false_alarms"], runs.n_false_alarms)
    np.testing.assert_array_equal(result.extra["first_false_alarm"], runs.first_false_alarm)
    np.testing.assert_array_equal(result.delays[~np.isnan(result.delays)],
                                  switches.delay[~switches.missed])  # fmt: skip
    if rule is not None:
        assert runs.n_false_alarms.sum() > 0  # the property is exercised, not vacuous


def test_the_detection_metrics_leave_the_paper_metrics_unchanged() -> None:
    model, batch = _batch(200)
    a = simulate(model, batch, metrics=PaperMetrics(threshold=0.99), kernel="scalar")
    b = simulate(model, batch, metrics=DetectionMetrics(threshold=0.99), kernel="scalar")
    for name in ("J_total", "E_pi", "E_K", "delays", "switch_times"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert set(b.extra) == {"n_false_alarms", "first_false_alarm"} and not a.extra
