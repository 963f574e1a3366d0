"""The exact trust-region solver against brute-force grid maximisation and the optimality conditions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcgame.remedies.trust_region import maximise_on_ball, maximise_on_interval, solve_trust_region


def objective(H, g, delta):
    """δᵀHδ + 2gᵀδ for one problem, delta (..., m)."""
    return np.einsum("...a,ab,...b->...", delta, H, delta) + 2.0 * delta @ g


def grid_max_interval(H, g, radius, levels=5):
    """Brute force on [−Δ, Δ]: a 20001-point grid, then five zooms of 201 points around the best."""
    points = np.linspace(-radius, radius, 20001)
    width = points[1] - points[0]
    for _ in range(levels + 1):
        values = objective(H, g, points[:, None])
        best = points[np.argmax(values)]
        points = np.clip(np.linspace(best - width, best + width, 201), -radius, radius)
        width = points[1] - points[0]
    values = objective(H, g, points[:, None])
    return float(values.max())


def grid_max_disc(H, g, radius, levels=7):
    """Brute force on the disc: a polar grid (401 radii incl. 0 and Δ, 2048 angles), then zooms on
    a 41 × 41 Cartesian grid around the best point, each 10× narrower; grid points outside the
    disc are projected radially onto its boundary so the zoom covers the circle too."""
    r = np.linspace(0.0, radius, 401)
    phi = np.linspace(0.0, 2 * np.pi, 2048, endpoint=False)
    rr, pp = np.meshgrid(r, phi, indexing="ij")
    pts = np.stack([rr * np.cos(pp), rr * np.sin(pp)], axis=-1).reshape(-1, 2)
    width = 2 * np.pi * radius / 2048
    best_val, best = -np.inf, None
    for _ in range(levels + 1):
        values = objective(H, g, pts)
        k = int(np.argmax(values))
        if values[k] > best_val:
            best_val, best = float(values[k]), pts[k]
        offsets = np.linspace(-width, width, 41)
        pts = best + np.stack(np.meshgrid(offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 2)
        norms = np.linalg.norm(pts, axis=1)
        pts = pts * np.minimum(1.0, radius / np.maximum(norms, 1e-300))[:, None]
        width /= 10
    return best_val


def random_problem(rng, m, kind):
    Q = np.linalg.qr(rng.standard_normal((m, m)))[0]
    if kind == "indefinite":
        lam = rng.uniform(-3, 3, m)
    elif kind == "convex":  # maximising a convex function: the boundary
        lam = rng.uniform(0.1, 3, m)
    else:  # concave: interior or boundary depending on g
        lam = -rng.uniform(0.1, 3, m)
    H = Q @ np.diag(lam) @ Q.T
    return 0.5 * (H + H.T), rng.standard_normal(m) * rng.choice([0.05, 1.0, 5.0])


@pytest.mark.parametrize("kind", ["indefinite", "convex", "concave"])
def test_m1_closed_form_equals_grid(kind):
    rng = np.random.default_rng(11)
    for _ in range(40):
        H, g = random_problem(rng, 1, kind)
        radius = rng.uniform(0.05, 2.0)
        delta = maximise_on_interval(H[None, 0, 0], g[None, 0], radius)
        assert abs(delta[0]) <= radius
        exact = float(objective(H, g, delta[:, None])[0])
        brute = grid_max_interval(H, g, radius)
        assert exact >= brute - 1e-12
        assert exact - brute <= 1e-8 * max(1.0, abs(exact))
        # The general solver agrees with the closed form at m = 1.
        general = solve_trust_region(-2.0 * H[None], -2.0 * g[None], radius)
        assert abs(float(objective(H, g, general)[0]) - exact) <= 1e-12 * max(1.0, abs(exact))


@pytest.mark.parametrize("kind", ["indefinite", "convex", "concave"])
def test_m2_exact_equals_grid(kind):
    rng = np.random.default_rng(12)
    problems = [random_problem(rng, 2, kind) for _ in range(12)]
    H = np.stack([p[0] for p in problems])
    g = np.stack([p[1] for p in problems])
    radius = rng.uniform(0.05, 2.0, len(problems))
    delta = maximise_on_ball(H, g, radius)
    for k in range(len(problems)):
        assert np.linalg.norm(delta[k]) <= radius[k] * (1 + 1e-12)
        exact = float(objective(H[k], g[k], delta[k]))
        brute = grid_max_disc(H[k], g[k], radius[k])
        assert exact >= brute - 1e-12
        assert exact - brute <= 1e-8 * max(1.0, abs(exact))


def test_m2_hard_case_equals_grid():
    """g orthogonal to the top eigenvector of H (the hard case of the minimisation form)."""
    rng = np.random.default_rng(13)
    for _ in range(10):
        Q = np.linalg.qr(rng.standard_normal((2, 2)))[0]
        H = Q @ np.diag([2.0, -1.0]) @ Q.T
        g = 0.3 * rng.uniform(0.1, 1.0) * Q[:, 1]  # no component along the top direction Q[:, 0]
        radius = 1.0
        delta = maximise_on_ball(H[None], g[None], radius)[0]
        assert np.linalg.norm(delta) == pytest.approx(radius, rel=1e-12)
        exact = float(objective(H, g, delta))
        brute = grid_max_disc(H, g, radius)
        assert exact >= brute - 1e-12
        assert exact - brute <= 1e-8


def test_hard_case_closed_form():
    """A = diag(−1, 2), b = (0, 2): μ = 1, δ_p = (0, −2/3), τ = √(1 − 4/9) on v_1 = e_1."""
    A = np.diag([-1.0, 2.0])[None]
    b = np.array([[0.0, 2.0]])
    delta = solve_trust_region(A, b, 1.0)[0]
    assert delta == pytest.approx([np.sqrt(1 - 4 / 9), -2 / 3], abs=1e-15)


def test_interior_solution_is_newton_point():
    A = np.array([[[3.0, 1.0], [1.0, 2.0]]])
    b = np.array([[0.1, -0.2]])
    delta = solve_trust_region(A, b, 10.0)
    assert np.allclose(delta[0], np.linalg.solve(A[0], -b[0]), rtol=0, atol=1e-15)


@pytest.mark.parametrize("m", [3, 5, 8])
def test_optimality_conditions_any_m(m):
    """Moré–Sorensen: (A + μI)δ = −b, A + μI ⪰ 0, μ ≥ 0, μ(Δ − ‖δ‖) = 0."""
    rng = np.random.default_rng(m)
    N = 50
    X = rng.standard_normal((N, m, m))
    A = X + np.swapaxes(X, -1, -2)
    A[::3] += 6 * np.eye(m)  # some positive definite ones, which may have interior solutions
    b = rng.standard_normal((N, m)) * rng.choice([0.01, 1.0, 10.0], (N, 1))
    radius = rng.uniform(0.1, 3.0, N)
    delta = solve_trust_region(A, b, radius)
    norms = np.linalg.norm(delta, axis=1)
    assert np.all(norms <= radius * (1 + 1e-12))
    for k in range(N):
        Ad_b = A[k] @ delta[k] + b[k]
        on_sphere = norms[k] >= radius[k] * (1 - 1e-10)
        mu = -float(delta[k] @ Ad_b) / norms[k] ** 2 if on_sphere else 0.0
        assert mu >= -1e-10
        assert np.linalg.norm(Ad_b + mu * delta[k]) <= 1e-9 * max(1.0, np.linalg.norm(b[k]))
        assert np.linalg.eigvalsh(A[k] + mu * np.eye(m)).min() >= -1e-9


def test_zero_radius_gives_exact_zero():
    rng = np.random.default_rng(3)
    H = rng.standard_normal((5, 2, 2))
    H = H + np.swapaxes(H, -1, -2)
    g = rng.standard_normal((5, 2))
    out = maximise_on_ball(H, g, np.zeros(5))
    assert np.array_equal(out, np.zeros((5, 2))) and not np.signbit(out).any()
    out1 = maximise_on_ball(H[:, :1, :1], g[:, :1], 0.0)
    assert np.array_equal(out1, np.zeros((5, 1))) and not np.signbit(out1).any()


@pytest.mark.parametrize("eps", [0.0, 1e-300, 1e-16, 1e-12, 1e-8, 1e-4])
def test_near_hard_case_is_continuous_and_optimal(eps):
    """b almost orthogonal to v_1: the solution tends to the hard-case one, with τ of sign −b_1."""
    A = np.diag([-1.0, 2.0, 3.0])[None]
    b = np.array([[eps, 2.0, 1.0]])
    delta = solve_trust_region(A, b, 1.0)[0]
    hard = np.array([-np.sqrt(1 - 4 / 9 - 1 / 16), -2 / 3, -1 / 4])
    if eps == 0.0:
        hard[0] = -hard[0]  # exact hard case: τ ≥ 0
    assert np.linalg.norm(delta) == pytest.approx(1.0, rel=1e-14)
    assert np.abs(delta - hard).max() <= 10 * eps + 1e-14
    values = [0.5 * d @ A[0] @ d + b[0] @ d for d in (delta, hard)]
    assert values[0] <= values[1] + 1e-15


@pytest.mark.parametrize("m", [1, 2])
def test_non_finite_row_is_isolated(m):
    rng = np.random.default_rng(5)
    H = -np.broadcast_to(np.eye(m), (3, m, m)).copy()
    g = rng.standard_normal((3, m))
    clean = maximise_on_ball(H, g, 0.5)
    g[1, 0] = np.nan
    out = maximise_on_ball(H, g, 0.5)
    assert np.all(np.isnan(out[1])) and np.array_equal(out[[0, 2]], clean[[0, 2]])
    assert np.array_equal(maximise_on_ball(H, g, 0.0), np.zeros((3, m)))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**32 - 1), st.sampled_from([1e-3, 1.0, 1e3]))
def test_property_optimality_conditions(m, seed, scale):
    """Any m, any scale: feasible, and (A + μI)δ = −b with A + μI ⪰ 0, μ ≥ 0, μ(Δ − ‖δ‖) = 0."""
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((m, m))
    A = scale * (X + X.T)[None]
    b = scale * rng.standard_normal((1, m)) * rng.choice([1e-6, 1.0])
    radius = rng.uniform(0.01, 5.0)
    delta = solve_trust_region(A, b, radius)[0]
    norm = np.linalg.norm(delta)
    assert norm <= radius * (1 + 1e-12)
    Ad_b = A[0] @ delta + b[0]
    mu = -float(delta @ Ad_b) / norm**2 if norm >= radius * (1 - 1e-10) else 0.0
    tol = 1e-9 * scale * max(1.0, radius)
    assert mu >= -tol
    assert np.linalg.norm(Ad_b + mu * delta) <= tol * 10
    assert np.linalg.eigvalsh(A[0] + mu * np.eye(m)).min() >= -tol
