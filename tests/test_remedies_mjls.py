"""Coupled Riccati equations of the MJLS: residual, Π = I against scipy's DARE, a scalar closed case,
python-control, refusals, and the three per-step uses."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from dcgame.components.base import build_component
from dcgame.errors import DcgameError
from dcgame.remedies.mjls import (
    MarkovJumpLQR,
    belief_weighted_input,
    coupled_lyapunov,
    coupled_riccati,
    coupled_riccati_residual,
    map_mode,
    mean_square_radius,
    mjls_gains,
    mode_estimate,
    mode_input,
)

PI = np.array([[0.97, 0.03], [0.05, 0.95]])


@pytest.mark.parametrize("r_s", [0.25, 1.0, 16.0])
@pytest.mark.parametrize(
    "transition", [PI, np.array([[0.5, 0.5], [0.5, 0.5]]), np.array([[0.0, 1.0], [1.0, 0.0]])]
)
def test_residual_paper_plant(model, r_s, transition):
    R = r_s * np.eye(1)
    P, K = coupled_riccati(model.A, model.B, model.Q, R, transition)
    assert coupled_riccati_residual(model.A, model.B, model.Q, R, transition, P) <= 1e-10
    assert mean_square_radius(model.A - model.B @ K, transition) < 1
    for i in range(2):
        assert np.allclose(P[i], P[i].T, atol=0) and np.linalg.eigvalsh(P[i]).min() > 0
        E = transition[i, 0] * P[0] + transition[i, 1] * P[1]
        K_i = np.linalg.solve(R + model.B[i].T @ E @ model.B[i], model.B[i].T @ E @ model.A[i])
        assert np.allclose(K[i], K_i, rtol=1e-12, atol=1e-14)


def test_random_plants_residual():
    rng = np.random.default_rng(7)
    for _ in range(10):
        M, n, m = rng.integers(2, 4), rng.integers(1, 4), rng.integers(1, 3)
        A = rng.standard_normal((M, n, n)) * 0.8
        B = rng.standard_normal((M, n, m))
        Q = np.stack([np.eye(n)] * M)
        Pi = rng.dirichlet(np.ones(M), M)
        P, K = coupled_riccati(A, B, Q, np.eye(m), Pi)
        assert coupled_riccati_residual(A, B, Q, np.eye(m), Pi, P) <= 1e-10
        assert mean_square_radius(A - B @ K, Pi) < 1


@pytest.mark.parametrize("r_s", [0.25, 4.0])
def test_identity_transition_decouples_into_dares(model, r_s):
    R = r_s * np.eye(1)
    P, K = coupled_riccati(model.A, model.B, model.Q, R, np.eye(2))
    for i in range(2):
        P_dare = scipy.linalg.solve_discrete_are(model.A[i], model.B[i], model.Q[i], R)
        assert np.allclose(P[i], P_dare, rtol=1e-10, atol=0)
        K_ctrl, S_ctrl, _ = control.dlqr(model.A[i], model.B[i], model.Q[i], R)
        assert np.allclose(K[i], K_ctrl, rtol=1e-9, atol=0)
        assert np.allclose(P[i], S_ctrl, rtol=1e-9, atol=0)


def test_identical_modes_give_the_dare_for_any_transition(model):
    A = np.stack([model.A[1]] * 3)
    B = np.stack([model.B[1]] * 3)
    Q = np.stack([model.Q[1]] * 3)
    Pi = np.array([[0.2, 0.3, 0.5], [0.6, 0.2, 0.2], [0.1, 0.1, 0.8]])
    P, K = coupled_riccati(A, B, Q, np.eye(1), Pi)
    P_dare = scipy.linalg.solve_discrete_are(A[0], B[0], Q[0], np.eye(1))
    assert np.allclose(P, P_dare[None], rtol=1e-10, atol=0)


def test_scalar_iid_jumps_closed_case():
    """Identical rows p of Π (i.i.d. modes) make E_i(P) = e for all i, and e solves the scalar
    equation e = Σ_j p_j (q + a_j² e r/(r + b_j² e)) — solved here by brentq."""
    a, b, q, r = np.array([1.3, 0.7]), np.array([1.0, 0.2]), 1.5, 0.8
    p = np.array([0.35, 0.65])
    Pi = np.stack([p, p])

    def equation(e):
        return np.sum(p * (q + a**2 * e * r / (r + b**2 * e))) - e

    e = scipy.optimize.brentq(equation, q, 1e4, xtol=1e-15, rtol=4 * np.finfo(float).eps)
    P, K = coupled_riccati(a[:, None, None], b[:, None, None], np.full((2, 1, 1), q), np.array([[r]]), Pi)
    assert np.allclose(P[:, 0, 0], q + a**2 * e * r / (r + b**2 * e), rtol=1e-12)
    assert np.allclose(K[:, 0, 0], a * b * e / (r + b**2 * e), rtol=1e-12)


def test_coupled_lyapunov_matches_loop():
    rng = np.random.default_rng(2)
    A = 0.4 * rng.standard_normal((2, 3, 3))
    S = np.stack([np.eye(3), 2 * np.eye(3)])
    X = coupled_lyapunov(A, PI, S)
    for i in range(2):
        E = PI[i, 0] * X[0] + PI[i, 1] * X[1]
        assert np.allclose(X[i], S[i] + A[i].T @ E @ A[i], rtol=1e-12, atol=1e-13)


def test_mean_square_radius_known_cases():
    # Π = I: the radius is the largest ρ(A_i)².
    A = np.array([[[0.5]], [[0.9]]])
    assert mean_square_radius(A, np.eye(2)) == pytest.approx(0.81, rel=1e-14)
    # Scalar modes with i.i.d. switching: E x² grows by Σ_j p_j a_j² each step.
    p = np.array([0.3, 0.7])
    assert mean_square_radius(np.array([[[1.2]], [[0.5]]]), np.stack([p, p])) == pytest.approx(
        0.3 * 1.44 + 0.7 * 0.25, rel=1e-14
    )


def test_no_stabilising_solution_is_refused():
    # Each mode is stable (nilpotent), but alternating between them is not, and B = 0.
    A = np.array([[[0.0, 2.0], [0.0, 0.0]], [[0.0, 0.0], [2.0, 0.0]]])
    B = np.zeros((2, 2, 1))
    Q = np.stack([np.eye(2)] * 2)
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    assert mean_square_radius(A, swap) > 1
    with pytest.raises(
        DcgameError, match=r"^mjls: the coupled Riccati equations have no mean-square stabilising"
    ):
        coupled_riccati(A, B, Q, np.eye(1), swap)
    # The same modes, never switching: stabilising (P_i finite), so the refusal is the jumps' doing.
    P, _ = coupled_riccati(A, B, Q, np.eye(1), np.eye(2))
    assert np.all(np.isfinite(P))
    # An unstable mode with no input at all.
    with pytest.raises(DcgameError, match=r"^mjls: "):
        coupled_riccati(np.array([[[2.0]], [[0.5]]]), np.zeros((2, 1, 1)), np.ones((2, 1, 1)), np.eye(1), PI)


def test_parameters_are_validated(model):
    with pytest.raises(DcgameError, match=r"^mjls\.transition: row 0 sums to 0\.9, expected 1$"):
        MarkovJumpLQR(transition=[[0.8, 0.1], [0.1, 0.9]])
    with pytest.raises(DcgameError, match=r"^mjls\.transition: entry \[1\]\[0\] is negative \(-0\.1\)$"):
        MarkovJumpLQR(transition=[[0.5, 0.5], [-0.1, 1.1]])
    with pytest.raises(DcgameError, match=r"^mjls\.use: expected one of oracle, map, belief, got 'best'$"):
        MarkovJumpLQR(use="best")
    with pytest.raises(DcgameError, match=r"^mjls\.transition: expected 2x2 for 2 modes, got 3x3$"):
        MarkovJumpLQR(transition=np.eye(3)).validate(model)
    built = build_component("control", "mjls", {"transition": PI.tolist(), "use": "map"})
    assert built == MarkovJumpLQR(transition=PI, use="map")


def test_per_step_uses(model):
    rng = np.random.default_rng(3)
    R = np.array([0.25, 1.0, 1.0, 0.25])[:, None, None] * np.eye(1)
    gains = mjls_gains(model, PI, R)
    assert gains.shape == (4, 2, 1, 3)
    assert np.array_equal(gains[1], coupled_riccati(model.A, model.B, model.Q, np.eye(1), PI)[1])
    assert np.array_equal(gains[0], gains[3])
    x_bank = rng.standard_normal((4, 2, 3))
    belief = np.array([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5], [0.0, 1.0]])
    mode = np.array([1, 0, 1, 0])
    x_hat = mode_estimate(x_bank, mode)
    assert np.array_equal(x_hat, x_bank[[0, 1, 2, 3], [1, 0, 1, 0]])
    u = mode_input(gains, x_hat, mode)
    for k in range(4):
        assert np.allclose(u[k], -gains[k, mode[k]] @ x_hat[k], rtol=1e-15)
    assert np.array_equal(map_mode(belief), [0, 1, 0, 1])
    u_b = belief_weighted_input(gains, x_hat, belief)
    for k in range(4):
        K = belief[k, 0] * gains[k, 0] + belief[k, 1] * gains[k, 1]
        assert np.allclose(u_b[k], -K @ x_hat[k], rtol=1e-14)
    law = MarkovJumpLQR(transition=PI, use="map")
    assert np.array_equal(law.input(gains, x_hat, belief), mode_input(gains, x_hat, map_mode(belief)))
    oracle = MarkovJumpLQR(transition=PI, use="oracle")
    assert np.array_equal(oracle.input(gains, x_hat, belief, mode), u)


def test_gains_are_optimal_among_mode_dependent_gains(model):
    """The cost matrices X(K') of any other stabilising mode-dependent gains (coupled Lyapunov
    equations) dominate P: X_i(K') ⪰ P_i for every mode."""
    rng = np.random.default_rng(11)
    R = np.eye(1)
    P, K = coupled_riccati(model.A, model.B, model.Q, R, PI)
    tried = 0
    for _ in range(40):
        K_other = K + 0.05 * rng.standard_normal(K.shape)
        A_cl = model.A - model.B @ K_other
        if mean_square_radius(A_cl, PI) >= 1:
            continue
        tried += 1
        X = coupled_lyapunov(A_cl, PI, model.Q + np.swapaxes(K_other, -1, -2) @ R @ K_other)
        for i in range(2):
            assert np.linalg.eigvalsh(X[i] - P[i]).min() >= -1e-9 * np.linalg.norm(P[i])
    assert tried >= 20


def test_cost_matrix_is_the_monte_carlo_cost(model):
    """Noise-free MJLS under the gains: the mean of Σ_k x_kᵀQx_k + u_kᵀRu_k over simulated chains
    started in mode 0 from x_0 matches x_0ᵀP_0x_0 within Monte Carlo error."""
    R = 2.0 * np.eye(1)
    P, K = coupled_riccati(model.A, model.B, model.Q, R, PI)
    rng = np.random.default_rng(5)
    S, T = 4000, 300
    x = np.broadcast_to(model.x0, (S, 3)).copy()
    theta = np.zeros(S, dtype=int)
    cost = np.zeros(S)
    cumulative = np.cumsum(PI, axis=1)
    for _ in range(T):
        u = -np.einsum("sab,sb->sa", K[theta], x)
        cost += np.einsum("sa,sab,sb->s", x, model.Q[theta], x) + np.einsum("sa,ab,sb->s", u, R, u)
        x = np.einsum("sab,sb->sa", model.A[theta], x) + np.einsum("sab,sb->sa", model.B[theta], u)
        theta = (rng.random(S)[:, None] >= cumulative[theta]).sum(axis=1)
    expected = float(model.x0 @ P[0] @ model.x0)
    assert abs(cost.mean() - expected) <= 4 * cost.std(ddof=1) / np.sqrt(S)
