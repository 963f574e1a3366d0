"""dcgame.engine: equals the per-step oracle (tests/oracle.py); batch slices equal single runs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import make_batch
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.schedules import FixedSchedule, PeriodicSchedule

T = 200
SCHEDULES = np.stack([
    FixedSchedule(0).modes(T),
    PeriodicSchedule(70).modes(T),
    PeriodicSchedule(45).modes(T),
])  # fmt: skip
SEEDS = [1, 1018, 1019, 3]
# (schedule row, seed row, r_s, beta); cases 1 and 2 share a seed (common random numbers)
CASES = [(0, 0, 0.25, 1.0), (1, 1, 4.0, 1.0), (1, 1, 0.25, 1.0), (1, 2, 16.0, 6.0), (2, 3, 1.0, 8.0)]
BACKENDS = ["numpy", "numba"]


@pytest.fixture(scope="module")
def oracle_runs(model, oracle):
    return [oracle.simulate_one(model, SCHEDULES[s], r, b, SEEDS[z]) for s, z, r, b in CASES]


@pytest.mark.parametrize("backend", BACKENDS)
def test_engine_equals_the_per_step_oracle(model, oracle_runs, backend):
    batch = make_batch(model, SCHEDULES, SEEDS, CASES)
    result = simulate(model, batch, backend=backend, traces=True)
    for j, ref in enumerate(oracle_runs):
        np.testing.assert_allclose(result.J_total[j], ref["J_total"], rtol=1e-9)
        np.testing.assert_allclose(result.E_pi[j], ref["E_pi"], rtol=1e-9)
        np.testing.assert_allclose(result.E_K[j], ref["E_K"], rtol=1e-9)
        n_sw = result.n_switches[j]
        assert n_sw == len(ref["switch_times"])
        np.testing.assert_array_equal(result.switch_times[j, :n_sw], ref["switch_times"])
        np.testing.assert_array_equal(result.delays[j, :n_sw], ref["delays"])
        np.testing.assert_allclose(result.traces["belief"][j], ref["belief"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(result.traces["state"][j], ref["states"], rtol=1e-9, atol=1e-12)
    # the cases cover detected switches (the protocol's delay path), not only the fixed mode
    assert np.sum(result.n_switches) >= 8 and np.sum(np.isfinite(result.delays)) >= 8
    # cases 1 and 2 (same seed, r_s 4 and 0.25) each match an oracle that drew its own noise from
    # the seed: the engine gave both that seed's (w, v) (common random numbers)
    assert batch.noise_index[1] == batch.noise_index[2] and result.J_total[1] != result.J_total[2]


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_slice_of_a_batch_equals_the_trajectory_alone(model, backend):
    batch = make_batch(model, SCHEDULES, SEEDS, CASES)
    together = simulate(model, batch, backend=backend)
    for j in range(batch.size):
        alone = simulate(model, dataclasses.replace(
            batch,
            schedule_index=batch.schedule_index[[j]],
            noise_index=batch.noise_index[[j]],
            R=batch.R[[j]],
            beta=batch.beta[[j]],
        ), backend=backend)  # fmt: skip
        for name in ("J_total", "E_pi", "E_K"):
            np.testing.assert_allclose(getattr(alone, name)[0], getattr(together, name)[j], rtol=1e-12)
        n_sw = together.n_switches[j]
        np.testing.assert_array_equal(alone.delays[0, :n_sw], together.delays[j, :n_sw])
        np.testing.assert_array_equal(alone.switch_times[0, :n_sw], together.switch_times[j, :n_sw])


def test_backends_agree(model):
    batch = make_batch(model, SCHEDULES, SEEDS, CASES)
    a, b = (simulate(model, batch, backend=name) for name in BACKENDS)
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-10)
    np.testing.assert_array_equal(a.delays, b.delays)


def test_divergence_is_marked_and_metrics_are_nan(model):
    huge = dataclasses.replace(model, x0=np.array([1e9, 0.0, 0.0]))
    result = simulate(huge, make_batch(huge, SCHEDULES, [1], [(1, 0, 1.0, 1.0)]))
    assert result.diverged_at[0] == 0
    assert np.isnan(result.J_total[0]) and np.isnan(result.aggregate_delay[0])


def test_bad_batch_is_refused_with_the_field_name(model):
    batch = make_batch(model, SCHEDULES, SEEDS, CASES)
    with pytest.raises(DcgameError, match="batch.beta: expected finite values > 0"):
        simulate(model, dataclasses.replace(batch, beta=np.zeros(batch.size)))
    with pytest.raises(DcgameError, match=r"batch.R: expected shape \(5, 1, 1\)"):
        simulate(model, dataclasses.replace(batch, R=batch.R[:2]))
    with pytest.raises(DcgameError, match="backend: expected 'auto', 'numba' or 'numpy'"):
        simulate(model, batch, backend="fortran")
