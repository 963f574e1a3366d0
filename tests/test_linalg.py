"""dcgame.linalg: the batched DARE against scipy and closed forms; symmetrise; log_normalise."""

from __future__ import annotations

import warnings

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


# ---- mutation killers (benchmarks/results/mutation.md, group "linalg") -------------------------------


@pytest.mark.parametrize("batched", ["A", "B", "Q", "R"])
def test_a_batch_axis_on_any_single_argument_broadcasts(batched: str) -> None:
    rng = np.random.default_rng(21)
    mats = dict(zip("ABQR", random_stabilisable(rng, 3, 1), strict=True))
    stack = [random_stabilisable(rng, 3, 1) for _ in range(4)]
    mats[batched] = np.stack([s["ABQR".index(batched)] for s in stack])
    P = solve_dare(mats["A"], mats["B"], mats["Q"], mats["R"])
    assert P.shape == (4, 3, 3)
    for i in range(4):
        one = {k: (v[i] if k == batched else v) for k, v in mats.items()}
        np.testing.assert_allclose(P[i], scipy.linalg.solve_discrete_are(*one.values()), rtol=1e-9)


def test_integer_inputs_give_the_float_solution() -> None:
    A, B, Q, R = [[1, 1], [0, 1]], [[0], [1]], [[1, 0], [0, 1]], [[1]]  # a double integrator
    expected = scipy.linalg.solve_discrete_are(*(np.array(M, dtype=float) for M in (A, B, Q, R)))
    np.testing.assert_allclose(solve_dare(A, B, Q, R), expected, rtol=1e-12)


def test_a_zero_state_weight_on_a_stable_plant_gives_zero() -> None:
    # P = 0 solves P = AᵀPA − … + Q for Q = 0 and is stabilising because A is: doubling meets its
    # fixed point at once (change 0 ≤ rtol·0)
    A = np.array([[0.5, 0.2], [0.0, -0.3]])
    P = solve_dare(A, np.array([[1.0], [0.5]]), np.zeros((2, 2)), np.eye(1))
    np.testing.assert_array_equal(P, np.zeros((2, 2)))


@pytest.mark.parametrize("q", [1e-8, 1e8])
def test_the_stopping_rule_is_relative_to_the_solution_size(q: float) -> None:
    A, B = np.array([[1.1, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    P = solve_dare(A, B, q * np.eye(2), np.eye(1))
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(A, B, q * np.eye(2), np.eye(1)), rtol=1e-10)


def test_each_batch_entry_converges_on_its_own_scale() -> None:
    # entry 0: a slow, small solution (closed-loop radius near 1, Q = 1e-6); entry 1: a fast, huge
    # one (Q = 1e12). A stopping rule over the whole batch stops entry 0 ~2e-5 short.
    A = np.array([[[0.9999]], [[0.1]]])
    B = np.array([[[1e-3]], [[1.0]]])
    Q = np.array([[[1e-6]], [[1e12]]])
    R = np.ones((2, 1, 1))
    P = solve_dare(A, B, Q, R)
    for i in range(2):
        np.testing.assert_allclose(P[i], scipy.linalg.solve_discrete_are(A[i], B[i], Q[i], R[i]), rtol=1e-9)


def test_the_dare_failures_have_their_exact_messages() -> None:
    A, B = np.array([[1.5, 0.0], [0.0, 0.5]]), np.array([[0.0], [1.0]])
    overflow = r"^DARE: doubling overflowed; is \(A, B\) stabilisable and \(A, Q\) detectable\?$"
    with np.errstate(all="ignore"), pytest.raises(DcgameError, match=overflow):
        solve_dare(A, B, np.eye(2), np.eye(1))
    slow = r"^DARE: doubling did not converge; is \(A, B\) stabilisable and \(A, Q\) detectable\?$"
    with pytest.raises(DcgameError, match=slow):
        solve_dare(np.array([[1.1]]), np.array([[1.0]]), np.eye(1), np.eye(1), max_iter=1)
    with pytest.raises(DcgameError, match=slow):  # batched: one entry still active
        solve_dare(np.array([[[0.0]], [[1.1]]]), np.ones((2, 1, 1)), np.ones((2, 1, 1)), np.ones((2, 1, 1)),
                   max_iter=1)  # fmt: skip


def test_an_overflowing_doubling_raises_without_a_raw_numpy_warning() -> None:
    """Issue 14: warnings from numpy never reach the terminal raw. The doubling of a pair whose
    unstable mode B cannot reach overflows; that is the DcgameError, and numpy (asked to warn on
    overflow, division and invalid values as the CLI asks it, each warning an error here) says
    nothing of its own. Underflow stays ignored, as numpy's default."""
    A, B = np.array([[1.5, 0.0], [0.0, 0.5]]), np.array([[0.0], [1.0]])
    overflow = r"^DARE: doubling overflowed; is \(A, B\) stabilisable and \(A, Q\) detectable\?$"
    with warnings.catch_warnings(), np.errstate(over="warn", divide="warn", invalid="warn", under="ignore"):
        warnings.simplefilter("error")
        with pytest.raises(DcgameError, match=overflow):
            solve_dare(A, B, np.eye(2), np.eye(1))
        with pytest.raises(DcgameError, match=overflow):  # batched, beside a solvable entry
            solve_dare(np.stack([A, 0.5 * A]), B, np.eye(2), np.eye(1))


def test_the_newton_polish_is_a_newton_step() -> None:
    from dcgame.linalg import _newton_polish

    rng = np.random.default_rng(5)
    A, B, Q, R = random_stabilisable(rng, 3, 1)
    P_star = scipy.linalg.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(_newton_polish(A, B, Q, R, P_star), P_star, rtol=1e-10)  # a fixed point
    delta = symmetrise(rng.standard_normal((3, 3)))
    for eps in (1e-3, 1e-5):
        error = np.linalg.norm(_newton_polish(A, B, Q, R, P_star + eps * delta) - P_star)
        assert error <= 1e3 * eps**2 * np.linalg.norm(P_star)  # quadratic convergence


def test_dare_residual_by_hand_and_per_batch_entry() -> None:
    # A = 0, B = 1, Q = 2, R = 1: the residual at P = p is |2 − p| / max(1, |p|)
    one = np.ones((1, 1))
    for p, want in ((1.5, 0.5 / 1.5), (0.5, 1.5), (4.0, 0.5)):
        assert dare_residual(0 * one, one, 2 * one, one, p * one) == pytest.approx(want, rel=1e-15)
    rng = np.random.default_rng(9)
    A, B, Q, R = random_stabilisable(rng, 3, 2, (4,))
    P = _scipy_dare(A, B, Q, R) * np.array([1.0, 1.01, 0.5, 3.0])[:, None, None]
    batched = dare_residual(A, B, Q, R, P)
    alone = [dare_residual(A[i], B[i], Q[i], R[i], P[i]) for i in range(4)]
    np.testing.assert_allclose(batched, alone, rtol=1e-14)


def test_log_normalise_works_over_the_last_axis_of_any_rank() -> None:
    logs = np.random.default_rng(2).standard_normal((2, 3, 4)) * 5
    out = log_normalise(logs)
    np.testing.assert_allclose(out, scipy.special.softmax(logs, axis=-1), rtol=1e-13)


@pytest.mark.parametrize("r_s", [1e-6, 1e-8])
def test_cheap_control_is_polished_to_the_rounding_level(r_s: float) -> None:
    # With a small weight the doubling alone stops at a relative residual of 1e-10..1e-7 (measured:
    # paper plant at r_s = 1e-6, random systems at 1e-8); the Newton polish brings it to ~1e-16.
    from dcgame.controller import averaged_model
    from dcgame.model import paper_model

    A, B, Q = averaged_model(np.array([[1.0, 0.0], [0.3, 0.7], [0.0, 1.0]]), paper_model())
    R = np.full((3, 1, 1), r_s)
    assert np.all(dare_residual(A, B, Q, R, solve_dare(A, B, Q, R)) <= 1e-13)
    rng = np.random.default_rng(0)
    for n, m in ((4, 2), (5, 1)):
        A, B, Q, R = random_stabilisable(rng, n, m, (10,))
        assert np.all(dare_residual(A, B, Q, r_s * R, solve_dare(A, B, Q, r_s * R)) <= 1e-11)
