"""dcgame.linalg: the batched DARE against scipy and closed forms; symmetrise; log_normalise."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.special

from conftest import random_stabilisable
from dcgame.errors import DcgameError
from dcgame.linalg import dare_residual, log_normalise, lqr_gain, solve_dare, symmetrise


def _scipy_dare(A, B, Q, R):
    """scipy's solver applied entry by entry over the batch axes."""
    flat = [M.reshape(-1, *M.shape[-2:]) for M in (A, B, Q, R)]
    return np.stack([scipy.linalg.solve_discrete_are(*mats) for mats in zip(*flat)]).reshape(Q.shape)


@pytest.mark.parametrize(
    ("n", "m", "batch"),
    [(1, 1, ()), (2, 1, (7,)), (3, 1, (4, 3)), (3, 2, (5,)), (5, 2, (6,)), (4, 3, (2, 2))],
)
def test_dare_matches_scipy_and_has_tiny_residual(n, m, batch):
    rng = np.random.default_rng(1000 + 10 * n + m)
    A, B, Q, R = random_stabilisable(rng, n, m, batch)
    P = solve_dare(A, B, Q, R)
    assert P.shape == (*batch, n, n)
    P_ref = _scipy_dare(A, B, Q, R)
    scale = np.linalg.norm(P_ref, axis=(-2, -1))
    assert np.all(np.linalg.norm(P - P_ref, axis=(-2, -1)) <= 1e-9 * scale)
    residual = dare_residual(A, B, Q, R, P)
    assert residual.shape == batch
    assert np.all(residual <= 1e-12)
    # the solution is symmetric positive definite and stabilising
    np.testing.assert_array_equal(P, np.swapaxes(P, -1, -2))
    assert np.all(np.linalg.eigvalsh(P) > 0)
    K = lqr_gain(A, B, R, P)
    assert np.all(np.max(np.abs(np.linalg.eigvals(A - B @ K)), axis=-1) < 1)


def test_dare_residual_not_worse_than_scipy():
    rng = np.random.default_rng(7)
    A, B, Q, R = random_stabilisable(rng, 3, 1, (20,))
    ours = dare_residual(A, B, Q, R, solve_dare(A, B, Q, R))
    theirs = dare_residual(A, B, Q, R, _scipy_dare(A, B, Q, R))
    assert np.all(ours <= np.maximum(theirs, 1e-15) * 10)


def test_scalar_dare_closed_form():
    # b²P² + (r − qb² − a²r)P − qr = 0, positive root
    a, b, q, r = (
        np.array([1.3, 0.7, -2.0, 0.2]),
        np.array([0.5, 2.0, 1.0, 3.0]),
        2.0,
        np.array([0.25, 4, 1, 16]),
    )
    c1 = r - q * b**2 - a**2 * r
    P_closed = (-c1 + np.sqrt(c1**2 + 4 * b**2 * q * r)) / (2 * b**2)
    P = solve_dare(a[:, None, None], b[:, None, None], np.full((4, 1, 1), q), r[:, None, None])
    np.testing.assert_allclose(P[:, 0, 0], P_closed, rtol=1e-13)


def test_broadcasting_shared_matrices():
    rng = np.random.default_rng(3)
    A, B, Q, _ = random_stabilisable(rng, 3, 1)
    R = np.array([0.25, 1.0, 16.0])[:, None, None]
    P = solve_dare(A, B, Q, R)
    assert P.shape == (3, 3, 3)
    for i in range(3):
        np.testing.assert_allclose(P[i], scipy.linalg.solve_discrete_are(A, B, Q, R[i]), rtol=1e-10)


def test_lqr_gain_equals_control_dlqr():
    rng = np.random.default_rng(11)
    A, B, Q, R = random_stabilisable(rng, 4, 2)
    K = lqr_gain(A, B, R, solve_dare(A, B, Q, R))
    K_ref, S_ref, _ = control.dlqr(A, B, Q, R)
    np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-12)


def test_unstabilisable_pair_raises():
    A = np.array([[1.5, 0.0], [0.0, 0.5]])
    B = np.array([[0.0], [1.0]])  # the unstable mode is not reachable
    with np.errstate(all="ignore"), pytest.raises(DcgameError, match="DARE"):
        solve_dare(A, B, np.eye(2), np.eye(1))


def test_symmetrise():
    X = np.arange(18.0).reshape(2, 3, 3)
    S = symmetrise(X)
    np.testing.assert_array_equal(S, np.swapaxes(S, -1, -2))
    np.testing.assert_array_equal(S[0], (X[0] + X[0].T) / 2)


def test_log_normalise_is_softmax_and_finite_for_huge_negative_logs():
    logs = np.array([[-1e4, -1e4 + 1.0], [-3.0, 2.0], [0.0, -800.0]])
    out = log_normalise(logs)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, scipy.special.softmax(logs, axis=-1), rtol=1e-14)
    np.testing.assert_allclose(out[0], [1 / (1 + np.e), np.e / (1 + np.e)], rtol=1e-14)
    np.testing.assert_allclose(out.sum(axis=-1), 1.0, rtol=1e-15)
