"""Theorem 1 over dwell intervals of engine trajectories: reconstruction, bounds, delays, floor."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame import DcgameError, SwitchedLinearModel, paper_model
from dcgame.detector import DetectorConfig, GaussianLikelihood
from dcgame.engine import simulate
from dcgame.schedules import PeriodicSchedule, SwitchTimesSchedule
from dcgame.studies.sweep import Scenario, Sweep
from dcgame.theory.bestresponse import log_odds_identity
from dcgame.theory.dwell import dwell_steps, dwell_study, dwell_table, reconstruct_bank


def paper_run(betas=(1.0,), r_s=(0.25, 4.0), seeds=(1018,), horizon=400, H=100):
    model, det = paper_model(), DetectorConfig()
    scenarios = tuple(Scenario(f"b{b:g}", PeriodicSchedule(H), b) for b in betas)
    batch, labels = Sweep(model, scenarios, r_s, seeds, horizon, r_s[0], det).batch()
    return model, det, batch, labels, simulate(model, batch, detector=det, traces=True)


def test_bank_reconstruction_reproduces_the_engine_likelihoods():
    model, det, batch, _, result = paper_run()
    _, innovations = reconstruct_bank(model, batch, result.traces)
    N, T, M, p = innovations.shape
    loglik = GaussianLikelihood(model.likelihood_cov)(innovations.reshape(-1, M, p)).reshape(N, T, M)
    np.testing.assert_allclose(loglik, result.traces["loglik"], rtol=1e-10, atol=1e-9)


def test_state_and_margin_bounds_hold_on_every_dwell_step_and_bound_the_delay():
    model, det, batch, labels, result = paper_run(betas=(1.0, 6.0), r_s=(0.25, 1.0, 16.0), seeds=(1018, 1019))
    steps = dwell_steps(model, batch, result, detector=det)
    assert len(steps) > 1000
    assert steps["holds_state"].all()
    defined = steps["holds_margin"].dropna()
    assert len(defined) > 500 and defined.all()
    # The margin bound replaces the realised ‖x_{t-1}‖ by an upper bound: it is never smaller.
    both = steps.dropna(subset=["bound_margin"])
    assert np.all(both["bound_margin"] >= both["bound_state"] * (1 - 1e-12))
    table = dwell_table(steps, threshold=det.threshold, labels=labels)
    detected = table.dropna(subset=["delay", "delay_bound_state"])
    assert len(detected) > 5
    assert np.all(detected["delay"] >= detected["delay_bound_state"])
    # Evidence + floor reach what detection needs by the detection step (Proposition 1 on the pair).
    assert np.all(
        detected["evidence_to_detection"] + detected["floor_to_detection"] >= detected["needed"] - 1e-9
    )


def test_floor_contribution_is_zero_exactly_where_the_floor_does_not_act():
    model, det, batch, _, result = paper_run(betas=(4.0,))
    steps = dwell_steps(model, batch, result, detector=det)
    tr = result.traces
    from dcgame.detector import initial_belief

    init = initial_belief(batch.initial_modes(), model.n_modes, det)
    diag = log_odds_identity(tr["belief"], tr["loglik"], batch.beta, init, det.floor)
    active = diag.floor_active[steps["traj"].to_numpy(), steps["t"].to_numpy()]
    assert np.all(np.abs(steps.loc[~active, "floor_step"]) <= 1e-8)
    assert np.any(np.abs(steps.loc[active, "floor_step"]) > 1e-3)


def three_mode_model() -> SwitchedLinearModel:
    A = np.array([[[0.95, 0.1], [0.0, 0.9]], [[0.95, 0.1], [0.0, 0.9]], [[1.05, 0.1], [0.0, 0.9]]])
    B = np.array([[[0.0], [1.0]], [[0.0], [0.4]], [[0.0], [1.0]]])
    C = np.array([[[1.0, 0.0]], [[1.0, 0.0]], [[-0.5, 0.0]]])
    return SwitchedLinearModel(
        A=A, B=B, C=C, W=0.01 * np.eye(2), V=[[0.01]], likelihood_cov=np.tile([[0.04]], (3, 1, 1)),
        Q=np.tile(np.eye(2), (3, 1, 1)), x0=[1.0, 0.0],
    )  # fmt: skip


def test_three_modes_use_the_switch_pair_and_a_confidence_radius_reports_coverage():
    model, det = three_mode_model(), DetectorConfig()
    schedule = SwitchTimesSchedule((100, 200), (2, 1), initial=0)
    batch, labels = Sweep(model, (Scenario("s", schedule, 1.0),), (0.5, 4.0), (1, 2), 300, 0.5, det).batch()
    table, steps = dwell_study(model, batch, labels, detector=det)
    assert set(zip(table["mode_from"], table["mode_to"])) == {(0, 2), (2, 1)}
    assert steps["holds_state"].all()
    table_c, steps_c = dwell_study(model, batch, labels, detector=det, confidence=0.95)
    assert (steps_c["e_bar"] > 0).all() and table_c["a2_coverage"].between(0, 1).all()
    ok = steps_c[steps_c["a2_ok"]]
    assert ok["holds_state"].all()  # on the (A2) event the bound is sure


def test_dwell_needs_traces_and_the_paper_detector():
    model, det, batch, _, _ = paper_run()
    plain = simulate(model, batch, detector=det)
    with pytest.raises(DcgameError, match="result: expected traces"):
        dwell_steps(model, batch, plain, detector=det)
    prior = DetectorConfig(transition=np.array([[0.99, 0.01], [0.01, 0.99]]))
    traced = simulate(model, batch, detector=prior, traces=True)
    with pytest.raises(DcgameError, match="detector.transition: the dwell decomposition"):
        dwell_steps(model, batch, traced, detector=prior)
