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


# ---- mutation killers (benchmarks/results/mutation.md, group "observers") ----------------------------


def _scalar_model(modes):
    """A scalar plant with one (A, C) per mode, Σ_w = 0.1, Σ_v = 1."""
    from dcgame.model import SwitchedLinearModel

    M = len(modes)
    return SwitchedLinearModel(
        A=[[[a]] for a, _ in modes], B=[[[1.0]]] * M, C=[[[c]] for _, c in modes], W=[[0.1]], V=[[1.0]],
        likelihood_cov=[[[1.0]]] * M, Q=[[[1.0]]] * M, x0=[0.0],
    )  # fmt: skip


def _first_converged(full: np.ndarray, rtol: float) -> int:
    """The truncated length by a plain loop: 1 + the first k ≥ 1 at which *every* mode's gain
    changed by at most rtol relative to its own size (len(full) if none)."""
    for k in range(1, len(full)):
        if all(
            np.linalg.norm(full[k, i] - full[k - 1, i]) <= rtol * np.linalg.norm(full[k, i])
            for i in range(full.shape[1])
        ):
            return k + 1
    return len(full)


def test_truncation_waits_for_every_mode_by_its_own_scale() -> None:
    # mode 0 (C = 1, A = 0.2) settles in a few steps with a gain near 1; mode 1 (C = 0.01, A = 0.999)
    # has a gain of order 1e-2 that creeps for hundreds of steps: a norm over the whole bank, or a
    # threshold divided instead of multiplied by the gain's size, stops at the wrong step.
    model = _scalar_model([(0.2, 1.0), (0.999, 0.01)])
    full = kalman_gain_sequence(model, 3000)
    for rtol in (1e-3, 1e-6, 1e-9):
        expected = _first_converged(full, rtol)
        assert 10 < expected < 3000
        short = kalman_gain_sequence(model, 3000, converged_rtol=rtol)
        assert short.shape[0] == expected
        np.testing.assert_array_equal(short, full[:expected])


def test_a_filter_started_at_its_steady_state_stops_after_two_steps() -> None:
    # P0 = the steady-state filtered covariance P̄⁺ = (1 − L̄C)P̄⁻ gives L_0 = L_1 = L̄ (closed
    # form for a scalar plant), so the first comparison (k = 1) already stops the recursion.
    model = _scalar_model([(0.9, 1.0)])
    P_pred = scipy.linalg.solve_discrete_are(np.array([[0.9]]), np.array([[1.0]]), model.W, model.V)
    L_bar = P_pred[0, 0] / (P_pred[0, 0] + 1.0)
    gains = kalman_gain_sequence(model, 50, P0=[[(1 - L_bar) * P_pred[0, 0]]], converged_rtol=1e-9)
    assert gains.shape == (2, 1, 1, 1)
    np.testing.assert_allclose(gains[:, 0, 0, 0], [L_bar, L_bar], rtol=1e-12)


def test_no_truncation_without_a_tolerance_even_when_the_gain_stops_changing() -> None:
    model = _scalar_model([(0.2, 1.0)])
    gains = kalman_gain_sequence(model, 300)
    assert np.all(gains[-1] == gains[-2])  # settled to the last bit ...
    assert gains.shape[0] == 300  # ... and still every step is kept (converged_rtol = 0)


def test_a_zero_horizon_gives_an_empty_sequence_of_the_right_shape(model) -> None:
    gains = kalman_gain_sequence(model, 0)
    assert gains.shape == (0, model.n_modes, model.n_states, model.n_outputs)


def test_a_wrong_P0_is_named() -> None:
    with pytest.raises(DcgameError, match=r"^P0: expected 1x1, got 2x2$"):
        kalman_gain_sequence(_scalar_model([(0.9, 1.0)]), 5, P0=np.eye(2))


def test_a_mode_without_a_steady_state_filter_is_named() -> None:
    # mode 1: A = 2 is unstable and C = 0 does not see it: no stabilising filter DARE solution
    model = _scalar_model([(0.9, 1.0), (2.0, 0.0)])
    with pytest.raises(DcgameError, match=r"^observer: no steady-state Kalman filter for mode 1 \("):
        steady_state_kalman_gains(model)


def test_fixed_gains_on_the_stability_boundary_are_refused() -> None:
    # (1 − L C) A = (1 − 0.5)·2 = 1 exactly: marginally stable is not Schur stable
    model = _scalar_model([(2.0, 1.0)])
    message = r"^observer.L\[0\]: \(I - L C\) A is not Schur stable \(spectral radius 1\)$"
    with pytest.raises(DcgameError, match=message):
        fixed_gains(model, [[[0.5]]])
    assert fixed_gains(model, [[[0.6]]]).shape == (1, 1, 1, 1)  # radius 0.8


def test_the_default_gains_are_computed_once_per_plant_and_horizon(monkeypatch) -> None:
    """components.observers.default_gain_sequence (its docstring): the recursion's gains bit for
    bit; an equal plant built anew and the same T hit the cache; another Σ_w or T misses; each
    caller gets its own writable copy; at most 16 entries are kept (the oldest goes first)."""
    import dataclasses

    from dcgame import paper_model
    from dcgame.components import observers as component

    monkeypatch.setattr(component, "_GAIN_CACHE", type(component._GAIN_CACHE)())
    calls: list[int] = []
    real = component.kalman_gain_sequence

    def counted(model, horizon, **kwargs):
        calls.append(horizon)
        return real(model, horizon, **kwargs)

    monkeypatch.setattr(component, "kalman_gain_sequence", counted)
    expected = real(paper_model(), 80, converged_rtol=1e-15)
    first = component.default_gain_sequence(paper_model(), 80)
    second = component.default_gain_sequence(paper_model(), 80)  # a new, equal model
    assert calls == [80]
    assert np.array_equal(first, expected) and np.array_equal(second, expected)
    second[0, 0, 0, 0] = 99.0  # a caller's copy: the cache and the other callers keep theirs
    assert first.flags.writeable and component.default_gain_sequence(paper_model(), 80)[0, 0, 0, 0] != 99.0
    louder = dataclasses.replace(paper_model(), W=2 * paper_model().W)
    other = component.default_gain_sequence(louder, 80)
    assert calls == [80, 80] and np.array_equal(other, real(louder, 80, converged_rtol=1e-15))
    assert not np.array_equal(other, expected)
    for horizon in range(81, 96):  # 15 more: 17 plants and horizons, the oldest (paper, 80) goes
        component.default_gain_sequence(paper_model(), horizon)
    assert len(component._GAIN_CACHE) == 16 and len(calls) == 17
    component.default_gain_sequence(louder, 80)  # still kept
    assert len(calls) == 17
    component.default_gain_sequence(paper_model(), 80)  # evicted: computed again
    assert len(calls) == 18 and calls[-1] == 80


def test_the_numpy_path_gives_the_same_bits_on_a_first_and_a_cached_gain_sequence(model) -> None:
    """The default gains come back in one memory layout whether computed or cached: the numpy
    path's products follow the operands' layout, and a first run in a process once differed from
    the next in the last bits (found by a test that ran first in a fresh xdist worker)."""
    import sys
    from pathlib import Path

    from dcgame.components import observers as bank
    from dcgame.engine import simulate
    from dcgame.schedules import PeriodicSchedule

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from conftest import make_batch

    batch = make_batch(model, PeriodicSchedule(20).modes(40)[None], [1018], [(0, 0, 0.25, 1.0)])
    with bank._GAIN_CACHE_LOCK:
        bank._GAIN_CACHE.clear()
    first = simulate(model, batch, backend="numpy", traces=True)
    again = simulate(model, batch, backend="numpy", traces=True)
    for name, trace in first.traces.items():
        assert np.array_equal(trace, again.traces[name]), name
    assert bank.default_gain_sequence(model, 40).flags["C_CONTIGUOUS"]
