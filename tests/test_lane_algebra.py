"""The lane algebra of the composed kernel against scalar routines, bit for bit per lane.

``lane_algebra._lu_solve_lanes`` (the Stein system's solve, the step's largest cost) promises each
lane exactly the operations of ``dense._lu_solve`` on that lane alone: the same partial pivoting
(rows swapped per lane), the same skip of zero multipliers, the same back substitution. These
tests compile it the way the composer does (the lane helpers of ``kernels.lanes`` pasted into one
module) at the lanes width and at width 1 and compare, bit for bit, every lane's factors and
solution with the dense routine run on that lane alone, on matrices built to pivot in some lanes
and not in others, with zero multipliers against infinities and signed zeros, and with singular
and non-finite lanes beside good ones. The positive-definiteness test of the accepted Newton
iterate (``_positive_definite_lanes``, on lane vectors) is compared the same way with a plain
per-lane Cholesky written here, and with numpy's ``cholesky``.
"""

from __future__ import annotations

import functools
import inspect
import textwrap
import types

import numpy as np
import pytest
import scipy.linalg
from numba import njit

from dcgame.engine import LANE_WIDTHS
from dcgame.engine.compose import _CALLEE_OPTIONS
from dcgame.engine.kernels import lane_algebra
from dcgame.engine.kernels.dense import _lu_solve
from dcgame.engine.kernels.lanes import HELPERS, helpers_source

LANES = LANE_WIDTHS["lanes"]


@functools.cache
def _lane_lu_module(lanes: int) -> types.ModuleType:
    """The lane helpers and ``_lu_solve_lanes`` in one module, jit-compiled as in a kernel module,
    with a Python-callable wrapper (the kernel's own functions have no CPython wrapper)."""
    source = "\n\n".join([
        "import math\nimport numpy as np\nfrom numba import njit",
        helpers_source(lanes),
        textwrap.dedent(inspect.getsource(lane_algebra._lu_solve_lanes)),
        textwrap.dedent(inspect.getsource(lane_algebra._positive_definite_lanes)),
    ])  # fmt: skip
    module = types.ModuleType(f"lane_lu_{lanes}")
    exec(compile(source, module.__name__, "exec"), module.__dict__)
    for name in [*HELPERS, "_st", "_st1", "_st0", "_lu_solve_lanes", "_positive_definite_lanes"]:
        module.__dict__[name] = eval(f"njit({_CALLEE_OPTIONS})", module.__dict__)(module.__dict__[name])
    solve = module._lu_solve_lanes

    @njit(error_model="numpy")
    def call(a, b, ok, ws, piv):
        solve(a, b, a.shape[0], b.shape[1], ok, ws, piv)

    module.call = call
    pd_test = module._positive_definite_lanes

    @njit(error_model="numpy")
    def positive_definite(P, chol, pd):
        pd_test(P, chol, pd)

    module.positive_definite = positive_definite
    return module


@pytest.fixture(scope="module", params=[LANES, 1], ids=["lanes", "scalar"])
def lane_lu(request):
    return request.param, _lane_lu_module(request.param)


def _bits(x: np.ndarray) -> np.ndarray:
    """The bit patterns of a float array (so that −0 ≠ +0 and NaN = NaN of the same payload)."""
    return np.ascontiguousarray(x).view(np.int64)


def _special_lanes(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Systems that exercise the skip of zero multipliers: a zero below the pivot facing an
    infinity (0·∞ would be NaN) and a signed zero (−0 − 0·(−1) would be +0)."""
    out = []
    if n >= 3:
        a = np.eye(n) * 3.0
        a[1, 0] = 0.0  # multiplier of row 1 in column 0 is zero ...
        a[0, 2] = np.inf  # ... against an infinite pivot-row entry (row 2's multiplier is zero too)
        out.append((a, np.ones((n, 1))))
        a = np.eye(n) * 2.0
        a[1, 0] = 0.0
        a[1, 2] = -0.0  # a signed zero the skip must keep
        a[0, 2] = -1.0
        a[2, 1] = 0.5
        out.append((a, np.arange(1.0, n + 1.0)[:, None]))
    singular = np.ones((n, n))
    singular[:, 0] = 0.0  # a zero pivot column
    out.append((singular, np.ones((n, 1))))
    bad = np.eye(n)
    bad[n - 1, 0] = np.nan
    out.append((bad, np.ones((n, 1))))
    return out


def _lanes_of(lanes: int, n: int, nrhs: int, rng: np.random.Generator, special: bool):
    """(a (n, n, L), b (n, nrhs, L)) whose lanes mix diagonally dominant systems (no pivoting),
    row-permuted ones (pivoting in most columns) and, with ``special``, the systems above."""
    systems = []
    for q in range(lanes):
        a = rng.standard_normal((n, n))
        if q % 3 == 0:
            a += n * np.eye(n)  # no row swap
        elif q % 3 == 1:
            a = (a + n * np.eye(n))[rng.permutation(n)]  # swaps in most columns
        systems.append((a, rng.standard_normal((n, nrhs))))
    if special:
        for q, (a, b) in enumerate(_special_lanes(n)[:lanes]):
            systems[(2 * q + 1) % lanes] = (a, np.repeat(b, nrhs, axis=1))
    a = np.ascontiguousarray(np.stack([s[0] for s in systems], axis=-1))
    b = np.ascontiguousarray(np.stack([s[1] for s in systems], axis=-1))
    return a, b


@pytest.mark.parametrize("n", [1, 2, 3, 6, 10])
@pytest.mark.parametrize("nrhs", [1, 3])
def test_every_lane_equals_the_dense_lu_bit_for_bit(lane_lu, n, nrhs):
    lanes, module = lane_lu
    rng = np.random.default_rng(1000 * n + nrhs)
    for trial in range(4):
        a, b = _lanes_of(lanes, n, nrhs, rng, special=trial % 2 == 1)
        ok = np.ones(lanes, dtype=np.bool_)
        ws = np.zeros((8, lanes))
        piv = np.zeros(lanes, dtype=np.int64)
        a_lanes, b_lanes = a.copy(), b.copy()
        module.call(a_lanes, b_lanes, ok, ws, piv)
        for q in range(lanes):
            a_one, b_one = a[:, :, q].copy(), b[:, :, q].copy()
            regular = _lu_solve(a_one, b_one, n, nrhs)
            assert ok[q] == regular, f"lane {q}: ok {ok[q]}, the dense solve says {regular}"
            if regular:  # a failed lane's numbers are garbage by contract, in both routines
                factors, solution = _bits(a_lanes[:, :, q]), _bits(b_lanes[:, :, q])
                np.testing.assert_array_equal(factors, _bits(a_one), err_msg=f"factors, lane {q}")
                np.testing.assert_array_equal(solution, _bits(b_one), err_msg=f"solution, lane {q}")


def _shared_pivot_lanes(lanes: int, n: int, nrhs: int, rng: np.random.Generator, odd_lane: int | None):
    """Lanes that all pivot on the same rows (one row permutation of diagonally dominant systems
    for every lane), so that the rows are swapped as lane vectors; with ``odd_lane``, that lane
    is not permuted (it never pivots), so that its mates swap their rows one lane at a time."""
    perm = np.roll(np.arange(n), 1)  # a cyclic shift: a swap in every column but the last
    systems = []
    for q in range(lanes):
        a = rng.standard_normal((n, n)) + 2 * n * np.eye(n)
        a = a[perm] if q != odd_lane else a  # the odd lane does not pivot at all
        systems.append((a, rng.standard_normal((n, nrhs))))
    a = np.ascontiguousarray(np.stack([s[0] for s in systems], axis=-1))
    b = np.ascontiguousarray(np.stack([s[1] for s in systems], axis=-1))
    return a, b


@pytest.mark.parametrize("n", [2, 3, 6])
@pytest.mark.parametrize("odd", [False, True])
def test_lanes_that_share_their_pivots_equal_the_dense_lu_bit_for_bit(lane_lu, n, odd):
    lanes, module = lane_lu
    rng = np.random.default_rng(50 + n)
    a, b = _shared_pivot_lanes(lanes, n, 2, rng, odd_lane=lanes - 1 if odd and lanes > 1 else None)
    pivots = [tuple(scipy.linalg.lu_factor(a[:, :, q])[1]) for q in range(lanes)]
    shared = pivots[:-1] if odd and lanes > 1 else pivots
    assert len(set(shared)) == 1 and shared[0] != tuple(range(n))  # the same swaps in every lane
    if odd and lanes > 1:
        assert pivots[-1] != shared[0]
    a_lanes, b_lanes = a.copy(), b.copy()
    ok = np.ones(lanes, dtype=np.bool_)
    module.call(a_lanes, b_lanes, ok, np.zeros((8, lanes)), np.zeros(lanes, dtype=np.int64))
    for q in range(lanes):
        a_one, b_one = a[:, :, q].copy(), b[:, :, q].copy()
        assert _lu_solve(a_one, b_one, n, 2) and ok[q]
        np.testing.assert_array_equal(_bits(a_lanes[:, :, q]), _bits(a_one), err_msg=f"factors, lane {q}")
        np.testing.assert_array_equal(_bits(b_lanes[:, :, q]), _bits(b_one), err_msg=f"solution, lane {q}")


def test_the_special_systems_are_solved_and_keep_their_signed_zero():
    """The special systems are not degenerate: the dense LU solves the first two, and the signed
    zero survives into the factors (so the bit comparison above does test the skip)."""
    (inf_a, inf_b), (zero_a, zero_b), *_ = _special_lanes(3)
    assert _lu_solve(inf_a.copy(), inf_b.copy(), 3, 1)
    factors = zero_a.copy()
    assert _lu_solve(factors, zero_b.copy(), 3, 1)
    assert factors[1, 2] == 0.0 and np.signbit(factors[1, 2])


def test_a_lane_that_fails_does_not_disturb_its_mates():
    lanes, module = LANES, _lane_lu_module(LANES)
    rng = np.random.default_rng(7)
    a, b = _lanes_of(lanes, 6, 1, rng, special=False)
    alone = [(a[:, :, q].copy(), b[:, :, q].copy()) for q in range(lanes)]
    a[:, 0, 3] = 0.0  # lane 3 singular
    a[2, 2, 5] = np.inf  # lane 5 non-finite
    ok = np.ones(lanes, dtype=np.bool_)
    module.call(a, b, ok, np.zeros((8, lanes)), np.zeros(lanes, dtype=np.int64))
    assert not ok[3] and not ok[5]
    for q in set(range(lanes)) - {3, 5}:
        a_one, b_one = alone[q]
        assert _lu_solve(a_one, b_one, 6, 1)
        assert ok[q]
        np.testing.assert_array_equal(_bits(b[:, :, q]), _bits(b_one))


def _cholesky_one(P: np.ndarray) -> tuple[bool, np.ndarray]:
    """The scalar test the lanes version must reproduce: Cholesky with positive pivots, a
    non-positive pivot replaced by 1 (so that the factor is defined) and reported."""
    n = P.shape[0]
    chol = np.zeros((n, n))
    ok = True
    for j in range(n):
        s = P[j, j]
        for k in range(j):
            s -= chol[j, k] * chol[j, k]
        ok = ok and s > 0.0
        d = np.sqrt(s if s > 0.0 else 1.0)
        chol[j, j] = d
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= chol[i, k] * chol[j, k]
            chol[i, j] = t / d
    return ok, chol


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7])
def test_positive_definite_lanes_equals_a_plain_cholesky_per_lane(lane_lu, n):
    lanes, module = lane_lu
    rng = np.random.default_rng(50 + n)
    mats = []
    for q in range(lanes):
        g = rng.standard_normal((n, n))
        P = g @ g.T + 0.1 * np.eye(n)
        if q % 4 == 1:
            P[n - 1, n - 1] -= 10.0 * (1.0 + P[n - 1, n - 1])  # indefinite in its last pivot
        elif q % 4 == 2:
            P[0, 0] = np.nan
        elif q % 4 == 3 and n > 1:
            P = np.outer(g[0], g[0])  # singular, positive semi-definite
        mats.append(P)
    P = np.ascontiguousarray(np.stack(mats, axis=-1))
    chol = np.zeros((n, n, lanes))
    pd = np.ones(lanes, dtype=np.bool_)
    module.positive_definite(P, chol, pd)
    for q in range(lanes):
        ok, factor = _cholesky_one(P[:, :, q])
        assert pd[q] == ok, f"lane {q}"
        np.testing.assert_array_equal(_bits(chol[:, :, q]), _bits(factor), err_msg=f"lane {q}")
        if np.isfinite(P[:, :, q]).all():
            try:
                np.linalg.cholesky(P[:, :, q])
                numpy_ok = True
            except np.linalg.LinAlgError:
                numpy_ok = False
            if abs(np.linalg.eigvalsh(P[:, :, q])).min() > 1e-9:  # clear-cut cases only
                assert pd[q] == numpy_ok, f"lane {q}: numpy's cholesky says {numpy_ok}"
    if lanes > 1:
        assert pd.any() and not pd.all()
