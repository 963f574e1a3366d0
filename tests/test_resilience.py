"""Lemma 1 and Theorem 1 terms: scalar closed forms, the lemma's implication, the bound on rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from dcgame import DcgameError, SwitchedLinearModel, paper_model
from dcgame.theory.resilience import (
    a2_radius,
    belief_grid,
    certified_rates,
    e_bar_from_covariance,
    evidence_bound,
    kalman_error_covariance,
    lemma1_terms,
    margin_sensitivity,
    multistep_bound,
    observer_error_covariances,
    theorem1_terms,
)
from dcgame.theory.rollout import local_rollout, theorem1_check


def scalar_model(a0, a1, b0, b1, c0=1.0, c1=1.0, q=1.0, sigma=(0.5, 0.5)) -> SwitchedLinearModel:
    return SwitchedLinearModel(
        A=np.array([[[a0]], [[a1]]]),
        B=np.array([[[b0]], [[b1]]]),
        C=np.array([[[c0]], [[c1]]]),
        W=[[0.01]],
        V=[[0.02]],
        likelihood_cov=np.array([[[sigma[0]]], [[sigma[1]]]]),
        Q=np.array([[[q]], [[q]]]),
        x0=[1.0],
    )


def scalar_dare(a, b, q, r):
    # b²p² + (r − qb² − a²r)p − qr = 0, positive root
    c1 = r - q * b * b - a * a * r
    return (-c1 + np.sqrt(c1 * c1 + 4 * b * b * q * r)) / (2 * b * b)


@pytest.mark.parametrize("pi0,r", [(0.0, 1.0), (0.3, 0.5), (0.8, 2.0), (1.0, 4.0)])
def test_lemma1_scalar_closed_form(pi0, r):
    a0, a1, b0, b1, q = 0.9, 1.1, 1.0, 0.7, 2.0
    model = scalar_model(a0, a1, b0, b1, q=q)
    t = lemma1_terms(model, belief_grid([pi0]), [r])
    a, b = pi0 * a0 + (1 - pi0) * a1, pi0 * b0 + (1 - pi0) * b1
    p = scalar_dare(a, b, q, r)
    k = b * p * a / (r + b * b * p)
    alpha = q + r * k * k
    acl_bar = abs(a - b * k)
    assert t.P[0, 0, 0] == pytest.approx(p, rel=1e-12)
    assert t.K[0, 0, 0] == pytest.approx(k, rel=1e-12)
    assert t.alpha[0] == pytest.approx(alpha, rel=1e-12)
    assert t.norm_Acl_bar[0] == pytest.approx(acl_bar, rel=1e-12)
    for i, eta, ai, bi in ((0, 1 - pi0, a0, b0), (1, pi0, a1, b1)):
        eps = eta * abs(a1 - a0) + eta * abs(k) * abs(b1 - b0)
        assert t.eps_av[0, i] == pytest.approx(eps, rel=1e-12, abs=1e-15)
        assert t.margin[0, i] == pytest.approx(alpha - 2 * p * acl_bar * eps - p * eps * eps, rel=1e-10)
        acl = ai - bi * k
        assert t.true_decrease[0, i] == pytest.approx((acl * acl - 1) * p, rel=1e-10, abs=1e-12)
        assert t.spectral_radius[0, i] == pytest.approx(abs(acl), rel=1e-12)


def test_lemma1_implication_on_paper_grid():
    """Where m_i > 0, the true Lyapunov margin is at least m_i and A_cl^i is Schur (Lemma 1)."""
    model = paper_model()
    pis, rs = np.meshgrid(np.linspace(0, 1, 41), [0.25, 1.0, 4.0, 16.0], indexing="ij")
    t = lemma1_terms(model, belief_grid(pis.ravel()), rs.ravel())
    assert np.all(t.eps_exact <= t.eps_av * (1 + 1e-12) + 1e-14)
    holds = t.condition_holds
    assert holds.any()
    assert np.all(t.true_margin[holds] >= t.margin[holds] - 1e-9)
    assert np.all(t.schur[holds])
    # The Riccati identity behind α: Ā_clᵀPĀ_cl − P = −(Q̄ + KᵀRK), so at π = e_i the margin is α exactly.
    at_vertex = np.isclose(t.belief[:, 0], 1.0)
    assert np.allclose(t.true_margin[at_vertex, 0], t.alpha[at_vertex], rtol=1e-9)


def test_lemma1_three_modes_generalisation():
    rng = np.random.default_rng(3)
    A = 0.5 * rng.standard_normal((3, 2, 2))
    B = rng.standard_normal((3, 2, 1))
    model = SwitchedLinearModel(
        A=A,
        B=B,
        C=np.tile(np.eye(2), (3, 1, 1)),
        W=np.eye(2),
        V=np.eye(2),
        likelihood_cov=np.tile(np.eye(2), (3, 1, 1)),
        Q=np.tile(np.eye(2), (3, 1, 1)),
        x0=[1.0, 0.0],
    )
    belief = rng.dirichlet(np.ones(3), size=20)
    t = lemma1_terms(model, belief, 1.0)
    norm = lambda X: np.linalg.norm(X, 2)  # noqa: E731
    for g in range(3):
        K = t.K[g]
        for i in range(3):
            want = sum(belief[g, j] * (norm(A[i] - A[j]) + norm(K) * norm(B[i] - B[j])) for j in range(3))
            assert t.eps_av[g, i] == pytest.approx(want, rel=1e-12)
    assert np.all(t.eps_exact <= t.eps_av * (1 + 1e-12))
    with pytest.raises(DcgameError, match="Theorem 1: stated for two modes"):
        theorem1_terms(model, belief, 1.0)


def test_theorem1_scalar_terms():
    a0, a1, b0, b1, c0, c1 = 0.9, 0.95, 1.0, 0.9, 1.0, 0.8
    model = scalar_model(a0, a1, b0, b1, c0, c1, sigma=(0.25, 0.25))
    t = theorem1_terms(model, belief_grid([0.5]), [1.0])
    lem = t.lemma1
    p, k = lem.P[0, 0, 0], abs(lem.K[0, 0, 0])
    assert t.status[0] == "ok"
    rho = np.sqrt(1 - lem.margin[0] / p)
    np.testing.assert_allclose(t.rho[0], rho, rtol=1e-12)
    assert t.c_P[0] == pytest.approx(1.0)
    assert t.kappa_sigma == pytest.approx(2.0)
    gamma = 2 * abs(c1 * a1) + abs(c1 * a1 - c0 * a0) + k * abs(c1 * b1 - c0 * b0)
    assert t.Gamma_e[0] == pytest.approx(gamma, rel=1e-12)
    coeff = (
        abs(c1 * a1) * (rho[0] + rho[1])
        + k * max(rho) * abs(c1 * b1 - c0 * b0)
        + abs(c1 * a1 - c0 * a0) * rho[0]
    )
    assert t.omega_state[0] == pytest.approx(coeff, rel=1e-12)
    # ē = 0: the theorem as printed, r̄κ_Σω with ω's state coefficient.
    bound = evidence_bound(t, np.array([1.5]), np.array([2.0]), 0.0)
    assert bound[0] == pytest.approx(1.5 * 2.0 * coeff * 2.0, rel=1e-12)
    # ē > 0: the trajectory chain, lead·(c_Pρ_θ‖x‖ + |b_θ|K̄ē) + Γ_eē with lead = |ΔCA| + K̄|ΔCB|
    # (c_P = 1 for a scalar P); without the active mode it is refused.
    lead = abs(c1 * a1 - c0 * a0) + k * abs(c1 * b1 - c0 * b0)
    for theta, b_theta in ((0, b0), (1, b1)):
        chain = lead * (rho[theta] * 2.0 + abs(b_theta) * k * 0.1) + gamma * 0.1
        got = evidence_bound(t, np.array([1.5]), np.array([2.0]), 0.1, true_mode=theta)
        assert got[0] == pytest.approx(1.5 * 2.0 * chain, rel=1e-12)
    with pytest.raises(DcgameError, match="true_mode: needed when e_bar > 0"):
        evidence_bound(t, np.array([1.5]), np.array([2.0]), 0.1)


def test_theorem1_status_names_failed_assumptions():
    model = scalar_model(0.9, 0.95, 1.0, 0.9, sigma=(0.25, 0.3))
    t = theorem1_terms(model, belief_grid([0.5]), [1.0])
    assert "A1 fails: Sigma_0 != Sigma_1" in t.status[0]
    assert np.isnan(evidence_bound(t, np.array([1.0]), np.array([1.0]), 0.0)[0])
    paper = theorem1_terms(paper_model(), belief_grid([0.0]), [1.0])
    assert paper.status[0] == "m_0 <= 0 (Lemma 1)"
    with pytest.raises(DcgameError, match="margin: expected 'lemma1' or 'true'"):
        theorem1_terms(paper_model(), belief_grid([0.0]), [1.0], margin="other")
    low = theorem1_terms(model, belief_grid([0.5]), [1.0], K_bar=0.0)
    assert "A3 fails" in low.status[0]


def test_e_bar_scalar_is_the_normal_quantile():
    sigma2 = 0.3
    level = 0.997
    want = scipy.stats.norm.ppf(0.5 + level / 2) * np.sqrt(sigma2)
    assert e_bar_from_covariance(np.array([[sigma2]]), level) == pytest.approx(want, rel=1e-12)
    with pytest.raises(DcgameError, match="level: expected a confidence level in"):
        e_bar_from_covariance(np.eye(2), 1.0)


def test_kalman_error_covariance_is_a_fixed_point():
    model = paper_model()
    P = kalman_error_covariance(model)
    for i in range(2):
        A, C = model.A[i], model.C[i]
        P_pred = A @ P[i] @ A.T + model.W
        L = P_pred @ C.T @ np.linalg.inv(C @ P_pred @ C.T + model.V)
        np.testing.assert_allclose((np.eye(3) - L @ C) @ P_pred, P[i], atol=1e-12)


def random_close_modes(rng: np.random.Generator):
    n, m, p = rng.integers(1, 4), rng.integers(1, 3), rng.integers(1, 3)
    A0 = rng.standard_normal((n, n))
    A0 *= rng.uniform(0.5, 1.2) / max(abs(np.linalg.eigvals(A0)))
    B0 = rng.standard_normal((n, m))
    C0 = rng.standard_normal((p, n))
    spread = rng.uniform(0.0, 0.05)
    A1 = A0 + spread * rng.standard_normal((n, n))
    B1 = B0 + spread * rng.standard_normal((n, m))
    C1 = C0 + spread * rng.standard_normal((p, n))
    S = np.diag(rng.uniform(0.1, 1.0, p))
    return SwitchedLinearModel(
        A=np.stack([A0, A1]),
        B=np.stack([B0, B1]),
        C=np.stack([C0, C1]),
        W=0.01 * np.eye(n),
        V=0.01 * np.eye(p),
        likelihood_cov=np.stack([S, S]),
        Q=np.tile(np.eye(n), (2, 1, 1)),
        x0=rng.standard_normal(n),
    )


@pytest.mark.parametrize("margin", ["lemma1", "true"])
def test_bound_holds_on_every_step_of_random_local_trajectories(margin):
    """The chain on the trajectory holds surely; the printed bound surely for θ = 0, ē = 0."""
    rng = np.random.default_rng(20240613 + (margin == "true"))
    checked = printed = 0
    for _ in range(40):
        model = random_close_modes(rng)
        belief = belief_grid(rng.uniform(0, 1, 4))
        r_s = rng.uniform(0.2, 5.0, 4)
        e_bar = float(rng.choice([0.0, rng.uniform(0.0, 0.2)]))
        true_mode = int(rng.integers(0, 2))
        table = theorem1_check(
            model, belief, r_s, true_mode=true_mode, steps=15, margin=margin, e_bar=e_bar, rng=rng
        )
        ok = table[table["status"] == "ok"]
        checked += len(ok)
        assert ok["holds_trajectory"].all(), ok[~ok["holds_trajectory"].astype(bool)]
        assert (ok["ratio_trajectory"] <= 1 + 1e-12).all()
        if true_mode == 0 and e_bar == 0:
            printed += len(ok)
            assert ok["holds"].all()
        assert table.loc[table["status"] != "ok", "bound"].isna().all()
        assert table.loc[table["status"] != "ok", "bound_trajectory"].isna().all()
    assert checked >= 1000 and printed >= 100  # the assumptions do hold on most of these systems


def test_rollout_is_one_trajectory_rebuilt_step_by_step():
    """x generates y and continues: rebuild x, u, y and |ℓ| with a plain loop from the errors."""
    rng = np.random.default_rng(7)
    model = paper_model()
    terms = theorem1_terms(model, belief_grid([0.0, 0.3]), [0.25, 4.0], margin="true")
    steps, e_bar = 12, 0.2
    for true_mode in (0, 1):
        roll = local_rollout(model, terms, true_mode=true_mode, steps=steps, e_bar=e_bar, rng=rng)
        A, B, C = model.A[true_mode], model.B[true_mode], model.C[true_mode]
        S_inv = np.linalg.inv(model.likelihood_cov[0])
        for g in range(2):
            K, pi = terms.lemma1.K[g], terms.lemma1.belief[g]
            x = model.x0.copy()
            xs, ys, ells = [x], [C @ x], []
            u = -K @ x
            for t in range(steps + 1):
                x = A @ x + B @ u  # the same x continues
                xs.append(x)
                ys.append(C @ x)
                if t == steps:
                    break
                e = roll["errors"][g, t + 1]
                x_hat_i = [x + e[i] for i in range(2)]
                u = -K @ (pi[0] * x_hat_i[0] + pi[1] * x_hat_i[1])
                y_next = C @ (A @ x + B @ u)
                r = [y_next - model.C[i] @ (model.A[i] @ x_hat_i[i] + model.B[i] @ u) for i in range(2)]
                ells.append(abs(-0.5 * r[0] @ S_inv @ r[0] + 0.5 * r[1] @ S_inv @ r[1]))
            np.testing.assert_allclose(roll["state"][g], np.array(xs), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(roll["output"][g], np.array(ys), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(roll["abs_ell"][g], np.array(ells), rtol=1e-10, atol=1e-12)
            assert np.all(np.linalg.norm(roll["errors"][g], axis=-1) <= e_bar * (1 + 1e-12))


def test_rollout_validates_input():
    model = paper_model()
    terms = theorem1_terms(model, belief_grid([0.0]), [1.0], margin="true")
    with pytest.raises(DcgameError, match="rng: a numpy Generator is required"):
        local_rollout(model, terms, true_mode=0, steps=3, e_bar=0.1)
    with pytest.raises(DcgameError, match="true_mode: expected 0 or 1"):
        local_rollout(model, terms, true_mode=2, steps=3)


# ------------------------------------------------------------------ certified margins, sensitivity, (A2)


def random_stable_loop_model(rng: np.random.Generator) -> SwitchedLinearModel:
    n, m = int(rng.integers(2, 4)), int(rng.integers(1, 3))
    A0 = rng.standard_normal((n, n))
    A0 *= rng.uniform(0.6, 1.3) / max(abs(np.linalg.eigvals(A0)))
    A1 = A0 + rng.uniform(0.0, 0.3) * rng.standard_normal((n, n))
    B0 = rng.standard_normal((n, m))
    B1 = B0 + rng.uniform(0.0, 0.3) * rng.standard_normal((n, m))
    C = rng.standard_normal((2, n, n))
    return SwitchedLinearModel(
        A=np.stack([A0, A1]),
        B=np.stack([B0, B1]),
        C=C,
        W=0.01 * np.eye(n),
        V=0.02 * np.eye(n),
        likelihood_cov=np.tile(0.1 * np.eye(n), (2, 1, 1)),
        Q=np.tile(np.eye(n), (2, 1, 1)),
        x0=np.ones(n),
    )


def test_certified_rate_orders_between_lemma1_and_the_true_decrease():
    """m_i/λ_max ≤ true margin ≤ P(π)'s rate ≤ certified ≤ 1 − sr² on random stable closed loops."""
    rng = np.random.default_rng(11)
    compared = 0
    for _ in range(25):
        model = random_stable_loop_model(rng)
        terms = lemma1_terms(model, belief_grid(rng.uniform(0, 1, 3)), rng.uniform(0.1, 5.0, 3))
        rates = certified_rates(terms, model, rtol=1e-7)
        stable = terms.spectral_radius < 1
        compared += int(stable.sum())
        tol = 1e-9
        assert np.all(rates.lemma1[stable] <= rates.true_margin[stable] + tol)
        # m/λ_max(P) ≤ P's own rate needs m ≥ 0 (A_clᵀPA_cl − P ⪯ −mI ⪯ −(m/λ_max)P only then).
        lyap = stable & (terms.true_margin > 0)
        assert np.all(rates.true_margin[lyap] <= rates.P_rate[lyap] + tol)
        assert np.all(rates.P_rate[stable] <= rates.certified[stable] + tol)
        assert np.all(rates.certified[stable] <= rates.asymptotic[stable] + tol)
        # The bisection gets within its tolerance of the asymptotic rate (ρ_c → spectral radius).
        rho_c = np.sqrt(1 - rates.certified[stable])
        assert np.all(rho_c <= terms.spectral_radius[stable] * (1 + 2e-7) + 1e-12)
        assert np.all(np.isnan(rates.certified[~stable]))
    assert compared >= 60


def test_multistep_bound_dominates_the_closed_loop_powers():
    """‖(A_cl^i)^j‖ ≤ c_P ρ_i^j for the true-margin ρ_i (eq. proof_state_converge iterated)."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(20):
        model = random_stable_loop_model(rng)
        t = theorem1_terms(model, belief_grid(rng.uniform(0, 1, 2)), rng.uniform(0.2, 4.0, 2), margin="true")
        bound = multistep_bound(t.c_P[:, None], t.rho, 40)  # (G, 2, 41)
        Acl = model.A[None] - model.B[None] @ t.lemma1.K[:, None]
        for g in range(2):
            for i in range(2):
                if np.isnan(t.rho[g, i]):
                    continue
                power = np.eye(model.n_states)
                for j in range(41):
                    assert np.linalg.norm(power, 2) <= bound[g, i, j] * (1 + 1e-9)
                    power = Acl[g, i] @ power
                checked += 1
    assert checked >= 30


def test_margin_sensitivity_matches_finite_differences():
    model = paper_model()
    t = theorem1_terms(model, belief_grid([0.0, 0.0, 0.1]), [0.25, 8.0, 2.0], margin="true")
    assert t.valid.all()
    sens = margin_sensitivity(t, model)
    nCA1 = np.linalg.norm(model.C[1] @ model.A[1], 2)
    ndCA = np.linalg.norm(model.C[1] @ model.A[1] - model.C[0] @ model.A[0], 2)
    ndCB = np.linalg.norm(model.C[1] @ model.B[1] - model.C[0] @ model.B[0], 2)

    def omega_state(g, m):  # eq. Gamma_xe written out, from the margins
        rho = np.sqrt(1 - np.asarray(m) / t.lemma1.norm_P[g])
        return t.c_P[g] * (nCA1 * rho.sum() + t.K_bar[g] * rho.max() * ndCB + ndCA * rho[0])

    for g in range(3):
        m = t.margin_used[g]
        assert omega_state(g, m) == pytest.approx(t.omega_state[g], rel=1e-12)
        for i in range(2):
            h = 1e-6 * m[i]
            up, down = m.copy(), m.copy()
            up[i] += h
            down[i] -= h
            fd = (omega_state(g, up) - omega_state(g, down)) / (2 * h)
            assert sens.d_omega_dm[g, i] == pytest.approx(fd, rel=1e-5)
            assert sens.elasticity[g, i] == pytest.approx(m[i] * fd / omega_state(g, m), rel=1e-5)
            top = m.copy()
            top[i] = t.lemma1.lambda_min_P[g]
            small = m.copy()
            small[i] = 1e-300
            want = 1 - omega_state(g, top) / omega_state(g, small)
            assert sens.span[g, i] == pytest.approx(want, rel=1e-9)
    # On the paper plant no admissible margin moves omega by as much as 1 % (the finding).
    assert np.all(sens.span < 0.01)


def test_observer_error_covariances_matched_and_mismatched_against_a_plain_simulation():
    """Matched block = the Kalman filter's covariance; every block ≈ the empirical covariance."""
    model = paper_model()
    belief = belief_grid([0.5])
    r_s, true_mode = 1.0, 0
    cov = observer_error_covariances(model, belief, r_s, true_mode)[0]
    np.testing.assert_allclose(cov[true_mode], kalman_error_covariance(model)[true_mode], atol=1e-12)
    # Plain loop over time, vectorised over N independent stationary trajectories.
    from dcgame.controller import belief_gain
    from dcgame.observers import steady_state_kalman_gains

    K = belief_gain(belief, model, np.array([[[r_s]]]))[0][0]
    L = steady_state_kalman_gains(model)[0]
    rng = np.random.default_rng(0)
    N, n = 20000, 3
    x = np.zeros((N, n))
    xh = np.zeros((2, N, n))
    A, B, C = model.A, model.B, model.C
    for _ in range(400):
        u = -(0.5 * xh[0] + 0.5 * xh[1]) @ K.T
        x = x @ A[true_mode].T + u @ B[true_mode].T + rng.multivariate_normal(np.zeros(n), model.W, N)
        y = x @ C[true_mode].T + rng.multivariate_normal(np.zeros(model.n_outputs), model.V, N)
        for i in range(2):
            pred = xh[i] @ A[i].T + u @ B[i].T
            xh[i] = pred + (y - pred @ C[i].T) @ L[i].T
    for i in range(2):
        empirical = np.cov((x - xh[i]).T)
        np.testing.assert_allclose(empirical, cov[i], atol=0.06 * np.abs(cov[i]).max())


def test_a2_radius_union_bound_and_bad_input():
    cov = np.stack([np.diag([0.1, 0.2]), np.diag([0.3, 0.05])])[None]
    e_bar, level = a2_radius(cov, steps=50, confidence=0.99)
    assert level == pytest.approx(1 - 0.01 / 100)
    assert e_bar[0] == pytest.approx(np.sqrt(scipy.stats.chi2.ppf(level, 2) * 0.3), rel=1e-12)
    with pytest.raises(DcgameError, match="confidence: expected a probability in"):
        a2_radius(cov, steps=5, confidence=1.0)
    nan = np.full_like(cov, np.nan)
    assert np.isnan(a2_radius(nan, steps=5, confidence=0.9)[0][0])
