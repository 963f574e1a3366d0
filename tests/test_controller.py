"""dcgame.controller: belief-averaged model and K(π) against python-control and scipy."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from dcgame.controller import averaged_model, belief_gain, true_mode_gains, weight_matrices


@pytest.mark.parametrize("r_s", [0.25, 1.0, 16.0])
@pytest.mark.parametrize("mode", [0, 1])
def test_one_hot_belief_gives_the_modes_dlqr_gain(model, mode, r_s):
    belief = np.eye(model.n_modes)[[mode]]
    R = weight_matrices(np.array([r_s]), model.n_inputs)
    K, P = belief_gain(belief, model, R)
    K_ref, S_ref, _ = control.dlqr(model.A[mode], model.B[mode], model.Q[mode], R[0])
    np.testing.assert_allclose(K[0], K_ref, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(P[0], S_ref, rtol=1e-11)


def test_true_mode_gains_equal_dlqr_per_mode_and_weight(model):
    r_s = np.array([0.25, 4.0, 0.25, 16.0])  # a repeated weight is solved once, used twice
    R = weight_matrices(r_s, model.n_inputs)
    K = true_mode_gains(model, R)
    assert K.shape == (4, model.n_modes, model.n_inputs, model.n_states)
    for j, r in enumerate(r_s):
        for i in range(model.n_modes):
            K_ref, _, _ = control.dlqr(model.A[i], model.B[i], model.Q[i], r * np.eye(1))
            np.testing.assert_allclose(K[j, i], K_ref, rtol=1e-11, atol=1e-14)


def test_averaged_model_is_the_belief_weighted_sum(model):
    belief = np.array([[0.3, 0.7], [1.0, 0.0], [6 / 11, 5 / 11]])
    A_bar, B_bar, Q_bar = averaged_model(belief, model)
    for row, pi in enumerate(belief):
        np.testing.assert_allclose(A_bar[row], pi[0] * model.A[0] + pi[1] * model.A[1], rtol=1e-15)
        np.testing.assert_allclose(B_bar[row], pi[0] * model.B[0] + pi[1] * model.B[1], rtol=1e-15)
        np.testing.assert_allclose(Q_bar[row], pi[0] * model.Q[0] + pi[1] * model.Q[1], rtol=1e-15)


def test_mixed_belief_gain_matches_scipy_on_the_averaged_model(model):
    belief = np.array([[0.5, 0.5], [0.01, 0.99], [0.9, 0.1]])
    r_s = np.array([0.5, 2.0, 8.0])
    K, P = belief_gain(belief, model, weight_matrices(r_s, 1))
    for row, (pi, r) in enumerate(zip(belief, r_s)):
        A = pi @ model.A.reshape(2, -1)
        A, B = A.reshape(3, 3), (pi @ model.B.reshape(2, -1)).reshape(3, 1)
        Q = (pi @ model.Q.reshape(2, -1)).reshape(3, 3)
        R = np.array([[r]])
        P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K_ref = np.linalg.solve(R + B.T @ P_ref @ B, B.T @ P_ref @ A)
        np.testing.assert_allclose(P[row], P_ref, rtol=1e-10)
        np.testing.assert_allclose(K[row], K_ref, rtol=1e-10)


def test_weight_matrices():
    R = weight_matrices(np.array([0.25, 2.0]), 2)
    np.testing.assert_array_equal(R, [[[0.25, 0], [0, 0.25]], [[2, 0], [0, 2]]])
