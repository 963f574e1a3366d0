"""Proposition 1 on engine traces; detector best response vs a numerical minimiser; controller."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame import paper_model
from dcgame.detector import DetectorConfig, initial_belief
from dcgame.engine import simulate
from dcgame.schedules import PeriodicSchedule
from dcgame.studies.sweep import Scenario, Sweep
from dcgame.theory.bestresponse import (
    controller_perturbation_check,
    detector_best_response,
    detector_stage_costs,
    log_odds_identity,
    minimise_stagewise,
    stagewise_objective,
)


def traces(betas, floor, horizon=100, H=40, r_s=(0.25, 4.0)):
    scenarios = tuple(Scenario(f"b{b:g}", PeriodicSchedule(H), b) for b in betas)
    sweep = Sweep(paper_model(), scenarios, r_s, (1018, 1019), horizon, r_s[0], DetectorConfig(floor=floor))
    batch, _ = sweep.batch()
    result = simulate(sweep.model, batch, detector=sweep.detector, traces=True)
    init = initial_belief(batch.schedules[batch.schedule_index, 0], 2, sweep.detector)
    return batch, result.traces, init


def test_log_odds_identity_exact_without_floor():
    batch, tr, init = traces((1.0, 4.0), floor=0.0, horizon=60)
    d = log_odds_identity(tr["belief"], tr["loglik"], batch.beta, init, 0.0)
    assert not d.floor_active.any()
    scale = np.maximum(1.0, np.abs(d.z))
    assert np.all(d.residual / scale <= 1e-9)
    assert np.all(d.first_floor_step == -1)


def test_log_odds_identity_until_the_floor_acts():
    batch, tr, init = traces((1.0, 8.0), floor=1e-12)
    d = log_odds_identity(tr["belief"], tr["loglik"], batch.beta, init, 1e-12)
    first = d.first_floor_step
    assert np.all(first > 0)  # with beta = 8 and T = 100 the floor acts in every trajectory
    assert np.all(d.max_residual_before_floor <= 1e-9 * np.maximum(1.0, np.abs(d.z).max(axis=(1, 2))))
    # Once the floor has acted, the unanchored identity fails: the floor bounds |z| by log(1/ε).
    assert np.any(d.residual[~d.floor_active] > 1.0)
    assert np.abs(d.z).max() <= np.log(1 / 1e-12) + 1e-6
    seg = d.segment_residual[~np.isnan(d.segment_residual)]
    assert seg.max() <= 1e-9 * max(1.0, np.abs(d.z).max())


@pytest.mark.parametrize("seed", range(6))
def test_simplex_minimiser_agrees_with_tempered_update(seed):
    rng = np.random.default_rng(seed)
    for _ in range(12):
        M = int(rng.integers(2, 6))
        prior = rng.dirichlet(np.ones(M))
        loglik = rng.normal(0.0, 4.0, M)
        beta = float(rng.uniform(0.1, 8.0))
        closed = detector_best_response(prior, loglik, beta)[0]
        numeric = minimise_stagewise(prior, loglik, beta)
        np.testing.assert_allclose(numeric, closed, rtol=0, atol=1e-8)
        raw = minimise_stagewise(prior, loglik, beta, polish=False)
        assert raw.sum() == pytest.approx(1.0)
        # The closed form is at least as good as whatever SLSQP found on its own.
        assert (
            stagewise_objective(closed, prior, loglik, beta)
            <= stagewise_objective(raw, prior, loglik, beta) + 1e-12
        )


def test_detector_cost_zero_for_best_response_positive_for_deviation():
    batch, tr, init = traces((1.0, 4.0), floor=0.0, horizon=60)
    costs = detector_stage_costs(tr["belief"], tr["loglik"], batch.beta, init)
    assert np.all(costs > -1e-9) and np.all(costs < 1e-9)
    # Judge the beta = 4 trajectories by the beta = 1 objective: a unilateral deviation costs J_D > 0.
    wrong = detector_stage_costs(tr["belief"], tr["loglik"], np.ones_like(batch.beta), init).sum(axis=1)
    assert np.all(wrong[batch.beta == 4.0] > 1e-3)
    assert np.all(np.abs(wrong[batch.beta == 1.0]) < 1e-8)


@pytest.mark.parametrize("pi0,r_s", [(0.5, 1.0), (0.9, 0.25), (0.1, 16.0)])
def test_belief_gain_is_the_subjective_lqr_best_response(pi0, r_s):
    model = paper_model()
    belief = np.array([pi0, 1 - pi0])
    table = controller_perturbation_check(
        model, belief, r_s, n_perturbations=25, scale=0.05, rng=np.random.default_rng(7)
    )
    assert table["stable"].all()
    assert (table["cost_gap"] >= -1e-9 * table["cost_K"]).all()
    assert (table["min_eig_gap"] >= -1e-9).all()
    # Optimality is second order: the same directions at a tenth of the size cost ~1/100 as much.
    small = controller_perturbation_check(
        model, belief, r_s, n_perturbations=25, scale=0.005, rng=np.random.default_rng(7)
    )
    ratio = small["cost_gap"] / table["cost_gap"]
    assert ratio.between(0.005, 0.02).all()
