"""The robust baseline gain: stabilises every mode, minimax optimality on a scalar case, refusals."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from dcgame.components.base import build_component
from dcgame.errors import DcgameError
from dcgame.remedies.robust import (
    RobustGain,
    check_stabilises,
    closed_loop_radii,
    robust_gain,
    robust_gains,
    worst_case_cost,
)


def dlqr(A, B, Q, R):
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


@pytest.mark.parametrize("r_s", [0.25, 1.0, 16.0])
def test_paper_plant_minimax_beats_the_candidates(model, r_s):
    R = r_s * np.eye(1)
    K = robust_gain(model.A, model.B, model.Q, R)
    assert np.all(closed_loop_radii(model.A, model.B, K) < 1)
    worst = worst_case_cost(model.A, model.B, model.Q, R, K)
    A_bar, B_bar, Q_bar = model.A.mean(0), model.B.mean(0), model.Q.mean(0)
    for candidate in [dlqr(A_bar, B_bar, Q_bar, R), dlqr(model.A[0], model.B[0], model.Q[0], R),
                      dlqr(model.A[1], model.B[1], model.Q[1], R)]:  # fmt: skip
        assert worst <= worst_case_cost(model.A, model.B, model.Q, R, candidate) * (1 + 1e-12)


def test_worst_case_cost_is_the_lyapunov_trace(model):
    K = dlqr(model.A[1], model.B[1], model.Q[1], np.eye(1))
    costs = []
    for i in range(2):
        A_cl = model.A[i] - model.B[i] @ K
        # Σ_k tr((A_clᵀ)^k (Q + KᵀK) A_cl^k), summed directly.
        S, X = model.Q[i] + K.T @ K, np.eye(3)
        total = 0.0
        for _ in range(5000):
            total += np.trace(X.T @ S @ X)
            X = A_cl @ X
        costs.append(total)
    assert worst_case_cost(model.A, model.B, model.Q, np.eye(1), K) == pytest.approx(max(costs), rel=1e-10)


def test_scalar_minimax_equals_grid():
    """Scalar modes: tr P_i(k) = (q + r k²)/(1 − (a_i − b_i k)²); minimise the max over a fine grid."""
    a, b, q, r = np.array([1.2, 0.9]), np.array([1.0, 0.4]), 1.0, 0.5
    K = robust_gain(a[:, None, None], b[:, None, None], np.full((2, 1, 1), q), np.array([[r]]))
    lo = max((a - 1) / b)
    hi = min((a + 1) / b)
    k = np.linspace(lo, hi, 2_000_001)[1:-1]
    worst = np.max((q + r * k**2)[None] / (1 - (a[:, None] - b[:, None] * k[None]) ** 2), axis=0)
    j = int(np.argmin(worst))
    assert K[0, 0] == pytest.approx(k[j], abs=5 * (k[1] - k[0]))
    cost = worst_case_cost(a[:, None, None], b[:, None, None], np.full((2, 1, 1), q), np.array([[r]]), K)
    assert cost <= worst[j] + 1e-12


def test_identical_modes_give_the_lqr_gain(model):
    A, B, Q = (np.stack([X[0]] * 2) for X in (model.A, model.B, model.Q))
    K = robust_gain(A, B, Q, np.eye(1))
    K_lqr = dlqr(A[0], B[0], Q[0], np.eye(1))
    assert np.allclose(K, K_lqr, rtol=1e-5, atol=1e-6)
    assert worst_case_cost(A, B, Q, np.eye(1), K) == pytest.approx(
        worst_case_cost(A, B, Q, np.eye(1), K_lqr), rel=1e-10
    )


def test_paper_plant_minimax_is_the_compromised_modes_lqr(model):
    """Under mode 1's own LQR gain, mode 1 is the worst mode, so that gain is the minimax gain."""
    K = robust_gain(model.A, model.B, model.Q, np.eye(1))
    assert np.array_equal(K, dlqr(model.A[1], model.B[1], model.Q[1], np.eye(1))) or np.allclose(
        K, dlqr(model.A[1], model.B[1], model.Q[1], np.eye(1)), rtol=1e-12
    )


def test_averaged_method(model):
    A = np.stack([model.A[0], 0.5 * (model.A[0] + model.A[1])])
    B, Q, R = model.B, model.Q, np.eye(1)
    K = robust_gain(A, B, Q, R, method="averaged")
    assert np.allclose(K, dlqr(A.mean(0), B.mean(0), Q.mean(0), R), rtol=1e-10)
    # At r_s = 1 the uniform-belief LQR gain leaves the compromised mode unstable: refused.
    K1 = dlqr(model.A.mean(0), model.B.mean(0), model.Q.mean(0), np.eye(1))
    assert closed_loop_radii(model.A, model.B, K1)[1] > 1
    with pytest.raises(
        DcgameError,
        match=r"^robust: the gain does not stabilise mode 1 \(spectral radius of A - B K is 1\.018\)$",
    ):
        robust_gain(model.A, model.B, model.Q, np.eye(1), method="averaged")


def test_no_common_gain_is_refused():
    """x⁺ = 2x + u and x⁺ = 2x − u/2: k ∈ (1, 3) and k ∈ (−6, −2) have nothing in common."""
    A = np.array([[[2.0]], [[2.0]]])
    B = np.array([[[1.0]], [[-0.5]]])
    with pytest.raises(DcgameError, match=r"^robust: no single gain stabilises every mode"):
        robust_gain(A, B, np.ones((2, 1, 1)), np.eye(1))
    with pytest.raises(
        DcgameError,
        match=r"^robust: the gain does not stabilise mode 0 \(spectral radius of A - B K is 4\.041\)$",
    ):
        robust_gain(A, B, np.ones((2, 1, 1)), np.eye(1), method="averaged")
    with pytest.raises(DcgameError, match=r"^robust: the averaged model has no LQR gain \(DARE: "):
        robust_gain(A, np.array([[[1.0]], [[-1.0]]]), np.ones((2, 1, 1)), np.eye(1), method="averaged")


def test_stabilising_start_found_when_no_candidate_stabilises():
    """Each mode's LQR gain destabilises the other mode, and so does the averaged gain (B̄ = 0 is
    not stabilisable), yet k ∈ (0.9, 1.1) with mode 1 = (1.1, 1) and mode 0 = (0.95, 0.05) works."""
    A = np.array([[[0.95]], [[1.1]]])
    B = np.array([[[0.05]], [[1.0]]])
    K = robust_gain(A, B, np.ones((2, 1, 1)), np.eye(1))
    assert np.all(closed_loop_radii(A, B, K) < 1)


def test_check_stabilises_message(model):
    with pytest.raises(
        DcgameError,
        match=r"^robust: the gain does not stabilise mode 0 \(spectral radius of A - B K is 1\.04\)$",
    ):
        check_stabilises(model.A, model.B, np.zeros((1, 3)))


def test_component_and_batch(model):
    with pytest.raises(DcgameError, match=r"^robust\.method: expected one of minimax, averaged, got 'hinf'$"):
        RobustGain(method="hinf")
    law = build_component("control", "robust", {"method": "minimax"})
    R = np.array([1.0, 0.25, 1.0])[:, None, None] * np.eye(1)
    K = law.gains(model, R)
    assert K.shape == (3, 1, 3) and np.array_equal(K[0], K[2])
    assert np.array_equal(K[1], robust_gains(model, R[1:2])[0])
    x = np.ones((3, 3))
    assert np.allclose(law.input(K, x), -(K @ x[..., None])[..., 0], rtol=1e-15)
