"""IMM with mixing against filterpy's IMMEstimator (predict(u) then update(z)) on a random system."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection.imm import imm_init, imm_step
from dcgame.model import SwitchedLinearModel
from imm_plants import random_two_mode

filterpy_kalman = pytest.importorskip("filterpy.kalman")


def filterpy_imm(model: SwitchedLinearModel, mu0: np.ndarray, transition: np.ndarray):
    filters = []
    for j in range(model.n_modes):
        f = filterpy_kalman.KalmanFilter(dim_x=model.n_states, dim_z=model.n_outputs, dim_u=model.n_inputs)
        f.x = np.zeros(model.n_states)
        f.P = np.eye(model.n_states)
        f.F, f.B, f.H = model.A[j].copy(), model.B[j].copy(), model.C[j].copy()
        f.Q, f.R = model.W.copy(), model.V.copy()
        filters.append(f)
    return filterpy_kalman.IMMEstimator(filters, mu0.copy(), transition.copy())


def test_imm_matches_filterpy_to_1e10():
    rng = np.random.default_rng(20261216)
    model = random_two_mode(rng)
    transition = np.array([[0.95, 0.05], [0.1, 0.9]])
    T = 60
    theta = (np.arange(T) // 20) % 2
    x = model.x0.copy()
    us = 0.5 * rng.standard_normal((T, model.n_inputs))
    ys = []
    for k in range(T):
        ys.append(model.C[theta[k]] @ x + rng.multivariate_normal(np.zeros(2), model.V))
        x = model.A[theta[k]] @ x + model.B[theta[k]] @ us[k] + rng.multivariate_normal(np.zeros(3), model.W)
    mu0 = np.array([0.6, 0.4])
    oracle = filterpy_imm(model, mu0, transition)
    state = imm_init(mu0[None], model.n_states)
    u_prev = np.zeros(model.n_inputs)
    for k in range(T):
        oracle.predict(u_prev)
        oracle.update(ys[k])
        state, xc, Pc, _ = imm_step(state, u_prev[None], ys[k][None], model, transition)
        np.testing.assert_allclose(state.mu[0], oracle.mu, rtol=0, atol=1e-10)
        np.testing.assert_allclose(xc[0], oracle.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(Pc[0], oracle.P, rtol=0, atol=1e-10)
        for j, f in enumerate(oracle.filters):
            np.testing.assert_allclose(state.x[0, j], f.x, rtol=0, atol=1e-10)
            np.testing.assert_allclose(state.P[0, j], f.P, rtol=0, atol=1e-10)
        u_prev = us[k]
    assert 0.0 < oracle.mu[1] < 1.0  # the comparison is not between saturated probabilities


def test_every_row_of_a_batch_is_the_single_run():
    rng = np.random.default_rng(5)
    model = random_two_mode(rng)
    transition = np.array([[0.9, 0.1], [0.2, 0.8]])
    N = 4
    mu0 = rng.dirichlet([1.0, 1.0], size=N)
    batch = imm_init(mu0, 3)
    singles = [imm_init(mu0[i : i + 1], 3) for i in range(N)]
    for _ in range(10):
        u, y = rng.standard_normal((N, 1)), rng.standard_normal((N, 2))
        batch, xc, _, _ = imm_step(batch, u, y, model, transition)
        for i in range(N):
            singles[i], xi, _, _ = imm_step(singles[i], u[i : i + 1], y[i : i + 1], model, transition)
            np.testing.assert_allclose(xc[i], xi[0], rtol=1e-13, atol=1e-13)


def test_identity_transition_without_mixing_is_the_observer_bank(model):
    # With Π = I nothing is mixed: every mode-matched filter is docs/protocol.md's time-varying Kalman
    # filter of that mode (x̂_0 = 0, P_0 = I), so the innovations are those of the observer bank.
    from dcgame.observers import kalman_gain_sequence, observer_step

    rng = np.random.default_rng(2)
    T = 15
    gains = kalman_gain_sequence(model, T)
    state = imm_init(np.array([[0.5, 0.5]]), 3)
    x_bank = np.zeros((1, 2, 3))
    u = np.zeros((1, 1))
    for k in range(T):
        y = rng.standard_normal((1, 2))
        state, _, _, _ = imm_step(state, u, y, model, np.eye(2))
        x_bank, _ = observer_step(x_bank, u, y, model.A, model.B, model.C, gains[k])
        np.testing.assert_allclose(state.x, x_bank, rtol=0, atol=1e-10)
        u = rng.standard_normal((1, 1))
