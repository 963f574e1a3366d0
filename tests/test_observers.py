"""dcgame.observers: Kalman gains vs a hand-written recursion and scipy's steady state."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from dcgame.errors import DcgameError
from dcgame.observers import (
    fixed_gains,
    gain_at,
    kalman_gain_sequence,
    observer_step,
    steady_state_kalman_gains,
)


def _hand_kalman_gains(A, C, W, V, T):
    """Textbook recursion: P⁻ = APAᵀ + W, L = P⁻Cᵀ(CP⁻Cᵀ + V)⁻¹, P = (I − LC)P⁻ (not Joseph)."""
    P = np.eye(A.shape[0])
    out = []
    for _ in range(T):
        Pp = A @ P @ A.T + W
        L = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + V)
        P = (np.eye(A.shape[0]) - L @ C) @ Pp
        out.append(L)
    return np.array(out)


def test_gain_sequence_matches_hand_recursion(model):
    T = 40
    gains = kalman_gain_sequence(model, T)
    assert gains.shape == (T, model.n_modes, model.n_states, model.n_outputs)
    for i in range(model.n_modes):
        ref = _hand_kalman_gains(model.A[i], model.C[i], model.W, model.V, T)
        np.testing.assert_allclose(gains[:, i], ref, rtol=1e-10, atol=1e-13)


def test_gain_sequence_converges_to_scipy_steady_state(model):
    gains = kalman_gain_sequence(model, 400)
    for i in range(model.n_modes):
        A, C = model.A[i], model.C[i]
        P = scipy.linalg.solve_discrete_are(A.T, C.T, model.W, model.V)
        L_ss = P @ C.T @ np.linalg.inv(C @ P @ C.T + model.V)
        np.testing.assert_allclose(gains[-1, i], L_ss, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(steady_state_kalman_gains(model)[0], gains[-1], rtol=1e-9, atol=1e-12)


def test_converged_truncation_keeps_the_prefix(model):
    full = kalman_gain_sequence(model, 600)
    short = kalman_gain_sequence(model, 600, converged_rtol=1e-15)
    assert short.shape[0] < 600
    np.testing.assert_array_equal(short, full[: short.shape[0]])
    for k in (short.shape[0], 599):
        np.testing.assert_allclose(gain_at(short, k), full[k], rtol=1e-13, atol=1e-16)


def test_gain_at_clamps_to_last_entry():
    gains = np.arange(3.0)[:, None, None, None] * np.ones((3, 2, 3, 2))
    assert gain_at(gains, 1)[0, 0, 0] == 1.0
    assert gain_at(gains, 50)[0, 0, 0] == 2.0


def test_observer_step_by_hand(model):
    rng = np.random.default_rng(0)
    x_hat = rng.standard_normal((2, 2, 3))
    u_prev = rng.standard_normal((2, 1))
    y = rng.standard_normal((2, 2))
    L = rng.standard_normal((2, 3, 2))
    new, innovation = observer_step(x_hat, u_prev, y, model.A, model.B, model.C, L)
    for n in range(2):
        for i in range(2):
            x_pred = model.A[i] @ x_hat[n, i] + model.B[i] @ u_prev[n]
            r = y[n] - model.C[i] @ x_pred
            np.testing.assert_allclose(innovation[n, i], r, rtol=1e-14, atol=1e-15)
            np.testing.assert_allclose(new[n, i], x_pred + L[i] @ r, rtol=1e-14, atol=1e-15)


def test_fixed_gains_accept_steady_state_and_reject_unstable_error_dynamics(model):
    L = steady_state_kalman_gains(model)[0]
    np.testing.assert_array_equal(fixed_gains(model, L), L[None])
    with pytest.raises(DcgameError, match=r"observer.L\[0\]: \(I - L C\) A is not Schur stable"):
        fixed_gains(model, np.zeros((2, 3, 2)))
    with pytest.raises(DcgameError, match="observer.L: expected 2x3x2, got 3x2"):
        fixed_gains(model, np.zeros((3, 2)))
