"""CostMetrics (which extends the ``detection`` metrics) counts false alarms exactly as
dcgame.changedetection.metrics defines them, with an excitation in the loop.

Oracle: :func:`dcgame.changedetection.metrics.detection_records` on the belief and mode traces of
the same run (no shared code with the step's counter), for the numpy reference and the compiled
kernel, at a low threshold where false alarms are frequent, on Markov schedules with switches.
"""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection.metrics import belief_holds, detection_records
from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.model import SwitchedLinearModel
from dcgame.noise import noise_for_seeds
from dcgame.remedies import CostMetrics, Dither
from dcgame.schedules import MarkovSchedule


def _close_modes(model) -> SwitchedLinearModel:
    """The paper plant with mode 1 moved close to mode 0, so the belief wanders and false alarms
    happen."""
    A = model.A.copy()
    A[1] = A[0] + 0.15 * (model.A[1] - model.A[0])
    return SwitchedLinearModel(A, model.B, model.C, model.W, model.V, model.likelihood_cov, model.Q, model.x0)


def _batch(model, seeds, T, r_s):
    chain = MarkovSchedule(np.array([[0.95, 0.05], [0.08, 0.92]]), seed=11)
    modes = np.stack([chain.for_noise_seed(s).modes(T) for s in seeds])
    seed_i, r_i = (a.ravel() for a in np.meshgrid(np.arange(len(seeds)), np.arange(len(r_s)), indexing="ij"))
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    return TrajectoryBatch(
        schedules=modes.astype(np.int64), schedule_index=seed_i, w=w, v=v, noise_index=seed_i,
        R=weight_matrices(np.asarray(r_s)[r_i], model.n_inputs), beta=np.full(len(seed_i), 1.0),
        seeds=tuple(seeds),
    )  # fmt: skip


@pytest.mark.parametrize("threshold", [0.51, 0.55])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_false_alarms_equal_the_trace_definition(model, backend, threshold):
    model = _close_modes(model)
    batch = _batch(model, list(range(2000, 2012)), 200, [0.25, 16.0])
    options = {"kernel": "scalar"} if backend == "numba" else {}
    out = simulate(model, batch, backend=backend, traces=True, excitation=Dither(sigma=0.3),
                   metrics=CostMetrics(threshold=threshold), **options)  # fmt: skip
    _, runs = detection_records(belief_holds(out.traces["belief"], threshold), out.traces["mode"])
    assert runs.n_false_alarms.sum() > 3  # the case is not vacuous
    np.testing.assert_array_equal(out.extra["n_false_alarms"], runs.n_false_alarms)
