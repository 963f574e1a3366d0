"""The doubling fallback called by symbol (dcgame.engine.kernels.fallback) computes exactly what the
dense functions compute when called directly, and solves the DARE (scipy as the oracle)."""

from __future__ import annotations

import inspect
import textwrap

import numpy as np
import pytest
import scipy.linalg
from numba import njit

from dcgame.engine.kernels import dense, fallback


@pytest.fixture(scope="module")
def shims():
    """The shims as the composer binds them in a kernel module: their source, jitted in a namespace
    holding the external functions."""
    fallback.register()
    namespace = {"SDA_C": fallback.SDA_C, "NEWTON_C": fallback.NEWTON_C}
    for fn in fallback.FUNCTIONS:
        exec(textwrap.dedent(inspect.getsource(fn)), namespace)
        namespace[fn.__name__] = njit(namespace[fn.__name__])
    return namespace["_sda"], namespace["_newton_step"]


def system(seed: int, n: int, m: int):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * 0.8
    B = rng.standard_normal((n, m))
    G = rng.standard_normal((n, n))
    Q = G @ G.T + 0.1 * np.eye(n)
    H = rng.standard_normal((m, m))
    R = H @ H.T + 0.5 * np.eye(m)
    return A, B, Q, R


def newton_scratch(n: int, m: int):
    nu = n * (n + 1) // 2
    iu, ju = dense.upper_triangle(n)
    shapes = [(m, n), (n, n), (n, n), (n, n), (nu, nu), (nu, 1)]  # K, Acl, S, (unused), stein, rhs
    return [np.zeros(s) for s in shapes], iu, ju, [np.zeros((m, m)), np.zeros((m, n)), np.zeros((m, n))]


@pytest.mark.parametrize("seed, n, m", [(0, 3, 1), (1, 4, 2), (2, 2, 2), (3, 5, 3), (4, 1, 1)])
def test_sda_and_newton_by_symbol_equal_the_direct_calls_bit_for_bit(shims, seed, n, m):
    sda, newton = shims
    A, B, Q, R = system(seed, n, m)
    P_direct, P_symbol = np.zeros((n, n)), np.zeros((n, n))
    ok_direct = dense._sda(A, B, Q, R, P_direct)
    ok_symbol = sda(A, B, Q, R, P_symbol)
    assert ok_symbol == ok_direct
    np.testing.assert_array_equal(P_symbol, P_direct)
    if ok_direct:
        np.testing.assert_allclose(
            P_direct, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-8, atol=1e-10
        )
    results = []
    for call in (dense._newton_step, newton):
        P_new = np.zeros((n, n))
        (K, Acl, S, _, stein, rhs), iu, ju, (wmm, wmn, BtP) = newton_scratch(n, m)
        change = call(A, B, Q, R, P_direct, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP)
        results.append((change, P_new, K))
    (c0, P0, K0), (c1, P1, K1) = results
    assert c1 == c0 and c0 >= 0.0
    np.testing.assert_array_equal(P1, P0)
    np.testing.assert_array_equal(K1, K0)


def test_failures_are_reported_the_same_way(shims):
    sda, newton = shims
    n, m = 2, 1
    A = np.diag([2.0, 0.5])  # the unstable mode is not reachable: no stabilising solution
    B = np.array([[0.0], [1.0]])
    Q, R = np.eye(n), np.eye(m)
    P_direct, P_symbol = np.zeros((n, n)), np.zeros((n, n))
    assert dense._sda(A, B, Q, R, P_direct) == sda(A, B, Q, R, P_symbol)
    np.testing.assert_array_equal(P_symbol, P_direct)
    # A singular R + BᵀPB: the Newton step fails (−1) by either route.
    R0 = np.zeros((m, m))
    for call in (dense._newton_step, newton):
        (K, Acl, S, _, stein, rhs), iu, ju, (wmm, wmn, BtP) = newton_scratch(n, m)
        assert call(A, B, Q, R0, np.zeros((n, n)), np.zeros((n, n)), K, Acl, S, stein, rhs, iu, ju, wmm, wmn,
                    BtP) == -1.0  # fmt: skip


def test_register_is_idempotent():
    first = fallback.register()
    assert set(first) == {fallback.SDA_SYMBOL, fallback.NEWTON_SYMBOL}
    assert all(address > 0 for address in first.values())
    assert fallback.register() == first


def test_the_kernel_module_calls_the_fallback_by_symbol():
    from dcgame.engine.api import resolve_components
    from dcgame.engine.compose import kernel_source
    from dcgame.gaintable import build_gain_table
    from dcgame.studies.paper import part2_sweep

    sweep = part2_sweep(1)
    source = kernel_source(resolve_components(sweep.model), 8)
    assert "import DARE_FAILED, NEWTON_MAX_ITER, NEWTON_RTOL\n" in source  # not _sda / _newton_step
    assert "SDA_C(" in source and "NEWTON_C(" in source
    assert "\nUSES_FALLBACK = True\n" in source
    # The gain-table kernel never reaches the DARE: loading it does not compile the fallback.
    table = build_gain_table(sweep.model, sweep.streaming_batch()[0].R)
    assert "\nUSES_FALLBACK = False\n" in kernel_source(resolve_components(sweep.model, gain_table=table), 8)


def test_arrays_of_another_shape_are_refused(shims):
    sda, newton = shims
    A, B, Q, R = system(0, 3, 1)
    with pytest.raises(ValueError, match="fallback: an array of another shape or not C-contiguous"):
        sda(A, B, Q, R, np.zeros((4, 4)))
    with pytest.raises(ValueError, match="fallback: an array of another shape or not C-contiguous"):
        sda(np.asfortranarray(A + A.T), B, Q, R, np.zeros((3, 3)))
    (K, Acl, S, _, stein, rhs), iu, ju, (wmm, wmn, BtP) = newton_scratch(3, 1)
    with pytest.raises(ValueError, match="fallback: an array of another shape or not C-contiguous"):
        newton(A, B, Q, R, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), Acl, S, stein, rhs, iu, ju,
               wmm, wmn, BtP)  # fmt: skip
