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
    # The pre-detection loops of this plant have no stationary covariance: no radius covers them.
    none, _ = dwell_study(model, batch, labels, detector=det, confidence=0.95)
    assert none.empty
    table_c, steps_c = dwell_study(
        model, batch, labels, detector=det, confidence=0.95, configurations="post-detection"
    )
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


FIRST_INTERVAL_BOUND = [48623.90399134, 39452.12815591]  # r_s = 0.25, 4; seed 1018, H = 100
POST_DETECTION_E_BAR = 2.455241555909805  # r_s = 1, switch 1 -> 0, 600 steps, 99 %
EXCEEDED = [0, 0, 1, 0, 0, 0]  # steps above the 99 % radius per trajectory (seeds 1018-1020 x r_s 0.25, 4)


def _bank_by_hand(model, batch, traces):
    """Time-varying Kalman bank (x̂_{-1} = 0, P_{-1} = I, Joseph form) on y_k = C_θx_k + v_k, by hand."""
    x, u, modes = traces["state"], traces["input"], traces["mode"]
    N, T, n = x.shape
    M = model.n_modes
    v = batch.v[batch.noise_index]
    est = np.zeros((N, T, M, n))
    innov = np.zeros((N, T, M, model.n_outputs))
    for i in range(M):
        A, B, C = model.A[i], model.B[i], model.C[i]
        P = np.eye(n)
        xh = np.zeros((N, n))
        u_prev = np.zeros((N, model.n_inputs))
        for k in range(T):
            Pp = A @ P @ A.T + model.W
            Pp = 0.5 * (Pp + Pp.T)
            L = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + model.V)
            y = np.einsum("npq,nq->np", model.C[modes[:, k]], x[:, k]) + v[:, k]
            pred = xh @ A.T + u_prev @ B.T
            r = y - pred @ C.T
            xh = pred + r @ L.T
            IL = np.eye(n) - L @ C
            P = IL @ Pp @ IL.T + L @ model.V @ L.T
            P = 0.5 * (P + P.T)
            est[:, k, i], innov[:, k, i] = xh, r
            u_prev = u[:, k]
    return est, innov


def test_state_bound_values_equal_a_recomputation_by_hand():
    """Every step's state bound r̄κ_Σ(lead‖x_{t-1}‖ + Γ_eē) with Γ_e = 2‖C_bA_b‖ + lead, recomputed
    from the traces with a hand-written bank: a factor dropped from Γ_e (or lead) fails here."""
    model, det, batch, labels, result = paper_run(r_s=(0.25, 4.0), seeds=(1018,), horizon=300, H=100)
    steps = dwell_steps(model, batch, result, detector=det)
    est, innov = _bank_by_hand(model, batch, result.traces)
    x = result.traces["state"]
    norm = lambda X: np.linalg.norm(X, 2)  # noqa: E731
    kappa = 1 / np.sqrt(np.linalg.eigvalsh(model.likelihood_cov[0])[0])
    S_inv = np.linalg.inv(model.likelihood_cov[0])
    want = np.empty(len(steps))
    for k, row in enumerate(steps.itertuples()):
        j, t, a, b = row.traj, row.t, row.mode_from, row.mode_to
        K_bar = norm(result.traces["gain"][j, t - 1])
        CA, CB = model.C @ model.A, model.C @ model.B
        lead = norm(CA[b] - CA[a]) + K_bar * norm(CB[b] - CB[a])
        gamma = 2 * norm(CA[b]) + lead
        e = max(np.linalg.norm(x[j, t - 1] - est[j, t - 1, i]) for i in range(2))
        r_bar = max(np.sqrt(innov[j, t, i] @ S_inv @ innov[j, t, i]) for i in (a, b))
        want[k] = r_bar * kappa * (lead * np.linalg.norm(x[j, t - 1]) + gamma * e)
    np.testing.assert_allclose(steps["bound_state"].to_numpy(), want, rtol=1e-9)
    # Pinned: the summed state bound of the first dwell interval of each trajectory.
    first = steps[steps["switch"] == 0].groupby("traj")["bound_state"].sum().to_numpy()
    np.testing.assert_allclose(first, FIRST_INTERVAL_BOUND, rtol=1e-6)


def test_confidence_radius_coverage_and_the_pre_detection_loop():
    from dcgame.theory.dwell import dwell_e_bar
    from dcgame.theory.resilience import a2_radius, observer_error_covariances

    model = paper_model()
    # 1 → 0: the pre-detection loop (mode 0 active, belief on mode 1) diverges, so no radius covers it.
    assert np.isnan(dwell_e_bar(model, 1.0, [(1, 0)], steps=600, confidence=0.99))
    post = dwell_e_bar(model, 1.0, [(1, 0)], steps=600, confidence=0.99, configurations="post-detection")
    cov = observer_error_covariances(model, np.array([[1.0, 0.0]]), [1.0], 0)
    assert post == pytest.approx(a2_radius(cov, steps=600, confidence=0.99)[0][0], rel=1e-12)
    assert post == pytest.approx(POST_DETECTION_E_BAR, rel=1e-6)
    with pytest.raises(DcgameError, match="configurations"):
        dwell_e_bar(model, 1.0, [(1, 0)], steps=600, confidence=0.99, configurations="some")
    # Realised coverage over the whole horizon, against a count by hand.
    model, det, batch, labels, result = paper_run(r_s=(0.25, 4.0), seeds=(1018, 1019, 1020), horizon=400)
    table, steps = dwell_study(
        model, batch, labels, detector=det, confidence=0.99, result=result, configurations="post-detection"
    )
    est, _ = _bank_by_hand(model, batch, result.traces)
    err = np.linalg.norm(result.traces["state"][:, :, None, :] - est, axis=-1).max(axis=-1)
    for j, g in table.groupby("traj"):
        e_bar = steps.loc[steps["traj"] == j, "e_bar"].iloc[0]
        assert g["a2_trajectory_exceeded"].iloc[0] == int(np.sum(err[j] > e_bar * (1 + 1e-9)))
        assert g["a2_trajectory_held"].iloc[0] == (np.max(err[j]) <= e_bar * (1 + 1e-9))
    assert table.drop_duplicates("traj")["a2_trajectory_exceeded"].tolist() == EXCEEDED
