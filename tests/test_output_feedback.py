"""The output-feedback map (plant + observer bank + belief LQR) against a long plain simulation.

Oracle: a per-step numpy loop of the paper's closed loop at a fixed belief — the plant, the bank
of steady-state Kalman filters (predict, innovation, update) and u = −K(π)Σπ_ix̂^(i) with K(π)
from scipy.linalg.solve_discrete_are — written here, not taken from the package. Stationary
drifts are compared with the empirical mean of ℓ over many steps and seeds; spectral radii of
unstable loops with the noise-free growth rate ‖z_t‖^{1/t}.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from dcgame.changedetection.precheck import detectability
from dcgame.errors import DcgameError
from dcgame.model import paper_model
from dcgame.theory.loop import output_feedback_map

R_S = (0.25, 1.0, 16.0)


@pytest.fixture(scope="module")
def paper():
    return paper_model()


@pytest.fixture(scope="module")
def table(paper):
    return output_feedback_map(paper, R_S, transient_steps=20)


def _gains(model, pi, r_s):
    """K(π) by scipy's DARE on the belief-averaged model, and the steady-state Kalman gains."""
    A_bar = np.einsum("i,ijk->jk", pi, model.A)
    B_bar = np.einsum("i,ijk->jk", pi, model.B)
    Q = np.einsum("i,ijk->jk", pi, model.Q)
    R = r_s * np.eye(model.n_inputs)
    P = scipy.linalg.solve_discrete_are(A_bar, B_bar, Q, R)
    K = np.linalg.solve(R + B_bar.T @ P @ B_bar, B_bar.T @ P @ A_bar)
    L = []
    for i in range(model.n_modes):  # filter DARE: the dual problem
        Pp = scipy.linalg.solve_discrete_are(model.A[i].T, model.C[i].T, model.W, model.V)
        L.append(Pp @ model.C[i].T @ np.linalg.inv(model.C[i] @ Pp @ model.C[i].T + model.V))
    return K, np.stack(L)


def _simulate(model, theta, pi, r_s, *, seeds, steps, noise=True, x0=None):
    """Per-step loop, batched over seeds; returns ℓ_k = log 𝓛_k(θ) − log 𝓛_k(1 − θ), (S, steps), and ‖z_k‖."""
    K, L = _gains(model, pi, r_s)
    A, B, C = model.A, model.B, model.C
    S, n, M = len(seeds), model.n_states, model.n_modes
    rngs = [np.random.default_rng(s) for s in seeds]
    x = np.zeros((S, n)) if x0 is None else np.tile(x0, (S, 1))
    x_hat = np.zeros((S, M, n))
    u = np.zeros((S, model.n_inputs))
    inv = np.linalg.inv(model.likelihood_cov)
    logdet = np.linalg.slogdet(model.likelihood_cov)[1]
    ell = np.empty((S, steps))
    size = np.empty(steps)
    chol_w, chol_v = np.linalg.cholesky(model.W), np.linalg.cholesky(model.V)
    for k in range(steps):
        v = np.stack([g.standard_normal(model.n_outputs) for g in rngs]) @ chol_v.T if noise else 0.0
        y = x @ C[theta].T + v
        loglik = np.empty((S, M))
        for i in range(M):
            pred = x_hat[:, i] @ A[i].T + u @ B[i].T
            r = y - pred @ C[i].T
            x_hat[:, i] = pred + r @ L[i].T
            loglik[:, i] = -0.5 * (np.einsum("sp,pq,sq->s", r, inv[i], r) + logdet[i])
        ell[:, k] = loglik[:, theta] - loglik[:, 1 - theta]
        u = -(np.einsum("i,sin->sn", pi, x_hat) @ K.T)
        size[k] = np.sqrt(np.sum(x**2) + np.sum(x_hat**2))
        w = np.stack([g.standard_normal(n) for g in rngs]) @ chol_w.T if noise else 0.0
        x = x @ A[theta].T + u @ B[theta].T + w
    return ell, size


def _row(table, r_s, theta, belief):
    sel = table[(table["r_s"] == r_s) & (table["true_mode"] == theta) & (table["belief"] == belief)]
    assert len(sel) == 1
    return sel.iloc[0]


@pytest.mark.parametrize(
    ("theta", "r_s", "drift", "sd"), [(0, 0.25, 0.142654, 0.420799), (1, 0.25, 15.7319, 22.6221)]
)
def test_matched_stationary_drift_matches_a_long_simulation(paper, table, theta, r_s, drift, sd):
    row = _row(table, r_s, theta, f"mode {theta}")
    assert row["stable"] and row["drift"] == pytest.approx(drift, rel=1e-5)
    assert row["llr_sd"] == pytest.approx(sd, rel=1e-5)
    pi = np.eye(2)[theta]
    ell, _ = _simulate(paper, theta, pi, r_s, seeds=range(40), steps=3000)
    per_seed = ell[:, 300:].mean(axis=1)
    se = per_seed.std(ddof=1) / np.sqrt(per_seed.size)
    assert abs(per_seed.mean() - row["drift"]) < 4 * se
    assert ell[:, 300:].std() == pytest.approx(row["llr_sd"], rel=0.05)


def test_evidence_asymmetry_between_the_modes(table):
    for r_s in R_S:
        d0 = _row(table, r_s, 0, "mode 0")["drift"]
        d1 = _row(table, r_s, 1, "mode 1")["drift"]
        assert 90 < d1 / d0 < 115
    assert _row(table, 0.25, 1, "mode 1")["drift"] / _row(table, 0.25, 0, "mode 0")["drift"] == pytest.approx(
        110.28, abs=0.01
    )


@pytest.mark.parametrize(
    ("theta", "believed", "r_s", "radius"),
    [
        (1, 0, 0.25, 1.053086),
        (1, 0, 16.0, 1.119468),
        (0, 1, 0.25, 1.714893),
        (0, 1, 16.0, 1.236312),
        (0, 0, 1.0, 0.913399),
        (1, 1, 1.0, 0.917155),
    ],
)
def test_spectral_radius_is_the_growth_rate_of_a_noise_free_run(paper, table, theta, believed, r_s, radius):
    row = _row(table, r_s, theta, f"mode {believed}")
    assert row["spectral_radius"] == pytest.approx(radius, abs=1e-6)
    assert row["stable"] == (radius < 1)
    if radius < 1:
        assert row["decrease_rate"] == pytest.approx(1 - row["spectral_radius"] ** 2, rel=1e-12)
    else:
        assert np.isnan(row["decrease_rate"]) and np.isnan(row["drift"])
    steps = 600
    _, size = _simulate(paper, theta, np.eye(2)[believed], r_s, seeds=[0], steps=steps, noise=False,
                        x0=np.array([2.0, -1.0, 0.8]))  # fmt: skip
    t = np.arange(steps // 3, steps)  # the least-squares slope of log‖z_t‖ (complex pairs oscillate)
    rate = np.exp(np.polyfit(t, np.log(size[t]), 1)[0])
    assert rate == pytest.approx(radius, abs=2e-3)


def test_blind_belief_state_feedback_is_stable_but_the_output_feedback_loop_is_not(table):
    # Mode 0 active, belief on mode 1: Lemma 1's loop A_0 − B_0K(e_1) is Schur with a positive true
    # margin, the loop the paper's controller closes (estimates of the bank) diverges.
    for r_s in R_S:
        row = _row(table, r_s, 0, "mode 1")
        assert row["state_feedback_radius"] < 0.88 and row["true_margin"] > 0.9
        assert row["spectral_radius"] > 1.2 and not row["stable"]
    # And rising with r_s after 0 → 1 (plant 1 under mode 0's gain), falling after 1 → 0.
    up = [_row(table, r, 1, "mode 0")["spectral_radius"] for r in R_S]
    down = [_row(table, r, 0, "mode 1")["spectral_radius"] for r in R_S]
    assert np.all(np.diff(up) > 0) and np.all(np.diff(down) < 0)


def test_the_map_and_the_detectability_precheck_are_one_computation(paper, table):
    reports = detectability(paper, R_S, horizon=20)
    for rep in reports:
        if rep.from_mode != rep.to_mode:  # the switch j → i: plant i, belief e_j, evidence for i against j
            row = _row(table, rep.r_s, rep.to_mode, f"mode {rep.from_mode}")
            assert row["spectral_radius"] == rep.spectral_radius
            assert row["transient_evidence"] == rep.evidence[-1]
            assert row["transient_first_drift"] == rep.transient[0]
        else:  # false-alarm side: evidence of the alternative against the matched mode is −drift here
            row = _row(table, rep.r_s, rep.from_mode, f"mode {rep.from_mode}")
            assert row["drift"] == pytest.approx(-rep.drift, rel=1e-12)
            assert row["llr_sd"] == pytest.approx(rep.llr_sd, rel=1e-12)


def test_transient_after_a_switch_matches_simulation_from_the_pre_switch_distribution(paper, table):
    # Switch 0 → 1 at r_s = 1: run the pre-switch loop (plant 0, belief e_0) to stationarity, then
    # switch the plant to mode 1 with the belief held on mode 0, and average ℓ (for mode 1) per step.
    r_s, steps = 1.0, 20
    row = _row(table, r_s, 1, "mode 0")
    K, L = _gains(paper, np.eye(2)[0], r_s)
    A, B, C = paper.A, paper.B, paper.C
    S = 4000
    g = np.random.default_rng(3)
    cw, cv = np.linalg.cholesky(paper.W), np.linalg.cholesky(paper.V)
    x, xh, u = np.zeros((S, 3)), np.zeros((S, 2, 3)), np.zeros((S, 1))
    inv, logdet = np.linalg.inv(paper.likelihood_cov), np.linalg.slogdet(paper.likelihood_cov)[1]
    evidence = np.zeros(S)
    for k in range(300 + steps):
        theta = 0 if k < 300 else 1
        y = x @ C[theta].T + g.standard_normal((S, 2)) @ cv.T
        ll = np.empty((S, 2))
        for i in range(2):
            pred = xh[:, i] @ A[i].T + u @ B[i].T
            r = y - pred @ C[i].T
            xh[:, i] = pred + r @ L[i].T
            ll[:, i] = -0.5 * (np.einsum("sp,pq,sq->s", r, inv[i], r) + logdet[i])
        if k >= 300:
            evidence += ll[:, 1] - ll[:, 0]
        u = -(xh[:, 0] @ K.T)
        x = x @ A[theta].T + u @ B[theta].T + g.standard_normal((S, 3)) @ cw.T
    se = evidence.std(ddof=1) / np.sqrt(S)
    assert abs(evidence.mean() - row["transient_evidence"]) < 4 * se
    assert row["transient_evidence"] == pytest.approx(46.3769, abs=1e-3)


def test_bad_input_is_refused(paper):
    with pytest.raises(DcgameError, match="r_s: expected values > 0"):
        output_feedback_map(paper, [0.0])
    with pytest.raises(DcgameError, match="beliefs: expected shape"):
        output_feedback_map(paper, [1.0], beliefs=np.ones((2, 3)) / 3)
    with pytest.raises(DcgameError, match="transient_steps"):
        output_feedback_map(paper, [1.0], transient_steps=0)


def test_a_mixed_belief_mixes_the_estimates_as_the_simulation_does(paper):
    # π = (0.7, 0.3), mode 0 active: u = −K(π)(0.7x̂^(0) + 0.3x̂^(1)); the loop is stable (0.9046).
    pi = np.array([0.7, 0.3])
    (row,) = output_feedback_map(paper, [1.0], beliefs=pi[None]).query("true_mode == 0").itertuples()
    assert row.belief == "(0.7, 0.3)" and row.believed == -1 and np.isnan(row.transient_evidence)
    assert row.spectral_radius == pytest.approx(0.904555, abs=1e-6)
    assert row.drift == pytest.approx(0.147182, rel=1e-5)
    ell, _ = _simulate(paper, 0, pi, 1.0, seeds=range(40), steps=3000)
    per_seed = ell[:, 300:].mean(axis=1)
    se = per_seed.std(ddof=1) / np.sqrt(per_seed.size)
    assert abs(per_seed.mean() - row.drift) < 4 * se
    assert ell[:, 300:].std() == pytest.approx(row.llr_sd, rel=0.05)
    # Mode 1 active at the same belief: unstable (1.0145), the noise-free run grows at that rate.
    (row1,) = output_feedback_map(paper, [1.0], beliefs=pi[None]).query("true_mode == 1").itertuples()
    assert row1.spectral_radius == pytest.approx(1.014502, abs=1e-6) and not row1.stable
    _, size = _simulate(paper, 1, pi, 1.0, seeds=[0], steps=900, noise=False, x0=np.array([2.0, -1.0, 0.8]))
    t = np.arange(300, 900)
    assert np.exp(np.polyfit(t, np.log(size[t]), 1)[0]) == pytest.approx(row1.spectral_radius, abs=2e-3)
