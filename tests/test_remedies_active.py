"""Active input design: the quadratic form, the exact maximiser against a grid, δ_max = 0, parameters."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from dcgame.components.base import build_component
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel
from dcgame.remedies.active import (
    ActiveDesign,
    active_input_design,
    divergence_objective,
    divergence_quadratic,
)


def _load(name: str):
    """A sibling module of tests/ by path, whether or not tests/ is a package (as conftest does)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parent / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


_grids = _load("test_remedies_trust_region")
grid_max_disc, grid_max_interval = _grids.grid_max_disc, _grids.grid_max_interval


def two_input_model(rng):
    A = rng.uniform(-0.5, 0.5, (3, 3, 3)) + np.eye(3)
    B = rng.standard_normal((3, 3, 2))
    C = rng.standard_normal((3, 2, 3))
    cov = np.stack([0.1 * np.eye(2), 0.2 * np.eye(2), np.array([[0.15, 0.05], [0.05, 0.1]])])
    return SwitchedLinearModel(
        A=A, B=B, C=C, W=0.01 * np.eye(3), V=0.03 * np.eye(2), likelihood_cov=cov,
        Q=np.stack([np.eye(3)] * 3), x0=np.zeros(3),
    )  # fmt: skip


def random_states(rng, model, N):
    belief = rng.dirichlet(np.ones(model.n_modes), N)
    x_hat = rng.standard_normal((N, model.n_modes, model.n_states))
    u0 = rng.standard_normal((N, model.n_inputs))
    R = rng.uniform(0.25, 16, N)[:, None, None] * np.eye(model.n_inputs)
    return x_hat, belief, u0, R


def args(model):
    return model.A, model.B, model.C, model.likelihood_cov


def test_quadratic_form_matches_direct_objective(model):
    rng = np.random.default_rng(1)
    for m_model in (model, two_input_model(rng)):
        x_hat, belief, u0, R = random_states(rng, m_model, 20)
        H, g, c = divergence_quadratic(x_hat, belief, u0, *args(m_model), R, 0.7)
        delta = rng.standard_normal(u0.shape)
        direct = divergence_objective(delta, x_hat, belief, u0, *args(m_model), R, 0.7)
        quad = np.einsum("na,nab,nb->n", delta, H, delta) + 2 * np.einsum("na,na->n", g, delta) + c
        assert np.allclose(direct, quad, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("weight", [0.0, 0.05, 5.0])
def test_paper_plant_m1_equals_grid(model, weight):
    rng = np.random.default_rng(2)
    x_hat, belief, u0, R = random_states(rng, model, 25)
    x_hat *= rng.choice([0.01, 1.0, 10.0], (25, 1, 1))
    delta_max = rng.uniform(0.01, 1.0, 25)
    delta = active_input_design(x_hat, belief, u0, *args(model), R, weight, delta_max)
    H, g, c = divergence_quadratic(x_hat, belief, u0, *args(model), R, weight)
    for k in range(25):
        exact = float(divergence_objective(delta[k : k + 1], x_hat[k : k + 1], belief[k : k + 1],
                                           u0[k : k + 1], *args(model), R[k : k + 1], weight)[0])  # fmt: skip
        brute = grid_max_interval(H[k], g[k], delta_max[k]) + c[k]
        assert abs(delta[k, 0]) <= delta_max[k]
        assert exact >= brute - 1e-10 * max(1.0, abs(exact))
        assert exact - brute <= 1e-8 * max(1.0, abs(exact))


@pytest.mark.parametrize("weight", [0.0, 0.01, 1.0])
def test_two_inputs_equals_grid(weight):
    rng = np.random.default_rng(3)
    model = two_input_model(rng)
    x_hat, belief, u0, R = random_states(rng, model, 12)
    delta_max = rng.uniform(0.05, 1.5, 12)
    delta = active_input_design(x_hat, belief, u0, *args(model), R, weight, delta_max)
    H, g, c = divergence_quadratic(x_hat, belief, u0, *args(model), R, weight)
    for k in range(12):
        sl = slice(k, k + 1)
        exact = float(
            divergence_objective(delta[sl], x_hat[sl], belief[sl], u0[sl], *args(model), R[sl], weight)[0]
        )
        brute = grid_max_disc(H[k], g[k], delta_max[k]) + c[k]
        assert np.linalg.norm(delta[k]) <= delta_max[k] * (1 + 1e-12)
        assert exact >= brute - 1e-10 * max(1.0, abs(exact))
        assert exact - brute <= 1e-8 * max(1.0, abs(exact))


def test_zero_radius_is_exactly_zero(model):
    rng = np.random.default_rng(4)
    x_hat, belief, u0, R = random_states(rng, model, 30)
    delta = active_input_design(x_hat, belief, u0, *args(model), R, 1.0, 0.0)
    assert np.array_equal(delta, np.zeros_like(u0)) and not np.signbit(delta).any()
    assert np.array_equal(u0 + delta, u0)


def test_identical_modes_need_no_probe():
    """Modes with equal (A, B, C) and equal estimates cannot be told apart by any input: J ≡ 0 − λδᵀRδ."""
    rng = np.random.default_rng(5)
    base = two_input_model(rng)
    model = SwitchedLinearModel(
        A=np.stack([base.A[0]] * 2), B=np.stack([base.B[0]] * 2), C=np.stack([base.C[0]] * 2),
        W=base.W, V=base.V, likelihood_cov=np.stack([0.1 * np.eye(2)] * 2), Q=base.Q[:2], x0=base.x0,
    )  # fmt: skip
    x = rng.standard_normal((4, 1, 3))
    x_hat = np.concatenate([x, x], axis=1)
    delta = active_input_design(x_hat, np.full((4, 2), 0.5), rng.standard_normal((4, 2)), *args(model),
                                np.eye(2), 1.0, 0.5)  # fmt: skip
    assert np.array_equal(delta, np.zeros((4, 2)))


def test_parameters_are_validated():
    with pytest.raises(
        DcgameError, match=r"^active_design\.delta_max: expected a non-negative number, got -0\.1$"
    ):
        ActiveDesign(delta_max=-0.1)
    with pytest.raises(DcgameError, match=r"^active_design\.weight: expected a non-negative number, got -1$"):
        ActiveDesign(weight=-1)
    with pytest.raises(DcgameError, match=r"^active_design\.delta_max: expected a finite number, got nan$"):
        ActiveDesign(delta_max=float("nan"))
    built = build_component("excitation", "active_design", {"delta_max": 0.2})
    assert built == ActiveDesign(delta_max=0.2, weight=1.0)
