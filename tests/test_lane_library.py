"""The lane library (dcgame.engine.kernels.lane_library): the lane algebra compiled once per lane
width and called by symbol computes, bit for bit, what the same functions compiled inside a kernel
module compute; its shims refuse arrays the C callables cannot read; its symbols name its code.

The reference is the lane algebra's source jit-compiled the way the composer compiled it inside
every kernel before the library existed (the lane helpers pasted beside it). The Newton iterate is
also checked against scipy's ``solve_discrete_are`` (iterated to convergence it reaches the DARE's
solution) and the gain against numpy's per-lane formula.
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
from numba.core.errors import TypingError

from dcgame.engine import LANE_WIDTHS, resolve_components
from dcgame.engine.compose import _CALLEE_OPTIONS, kernel_source
from dcgame.engine.kernels import dense, lane_algebra, lane_library
from dcgame.engine.kernels.lanes import HELPERS, helpers_source
from dcgame.experiment.presets import part2_sweep

WIDTHS = sorted(set(LANE_WIDTHS.values()))
_HELPER_NAMES = [*HELPERS, "_st", "_st1", "_st0"]


def _entry_points(module: types.ModuleType) -> types.SimpleNamespace:
    """Python-callable wrappers of the four lane functions bound in ``module``."""
    lu, gain, newton, pd = (module.__dict__[fn.__name__] for fn in lane_algebra.LIBRARY)

    @njit(error_model="numpy")
    def lu_call(a, b, n, nrhs, ok, ws, piv):
        lu(a, b, n, nrhs, ok, ws, piv)

    @njit(error_model="numpy")
    def gain_call(A, B, R, P, K, wmm, wmn, BtP, ok, ws, piv):
        gain(A, B, R, P, K, wmm, wmn, BtP, ok, ws, piv)

    @njit(error_model="numpy")
    def newton_call(A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, ok, ws, piv, change):
        newton(A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, ok, ws, piv, change)

    @njit(error_model="numpy")
    def pd_call(P, chol, flags):
        pd(P, chol, flags)

    return types.SimpleNamespace(lu=lu_call, gain=gain_call, newton=newton_call, pd=pd_call)


def _module(name: str, parts: list[str], jitted: list[str], options: str) -> types.ModuleType:
    """``parts`` (source) executed as module ``name``, the functions ``jitted`` wrapped in njit."""
    module = types.ModuleType(name)
    source = "\n\n".join(["import math\nimport numpy as np\nfrom numba import njit", *parts])
    exec(compile(source, name, "exec"), module.__dict__)
    for fn in jitted:
        module.__dict__[fn] = eval(f"njit({options})", module.__dict__)(module.__dict__[fn])
    return module


def _sources(functions) -> list[str]:
    return [textwrap.dedent(inspect.getsource(fn)) for fn in functions]


@functools.cache
def in_kernel(lanes: int) -> types.SimpleNamespace:
    """The four functions compiled inside one module, as a kernel module compiled them."""
    parts = [helpers_source(lanes), *_sources(lane_algebra.LIBRARY)]
    names = [fn.__name__ for fn in lane_algebra.LIBRARY]
    module = _module(f"in_kernel_{lanes}", parts, [*_HELPER_NAMES, *names], _CALLEE_OPTIONS)
    return _entry_points(module)


@functools.cache
def by_symbol(lanes: int) -> types.SimpleNamespace:
    """The shims as a kernel module holds them: their source, the lines binding the external
    functions, and the lane helpers (for LANES), with the library registered; and the LU, which
    has no entry point in the library, pasted as a kernel module holds it."""
    lane_library.register(lanes)
    parts = [*lane_library.kernel_lines(lanes), helpers_source(lanes), *_sources(lane_library.FUNCTIONS)]
    module = _module(f"by_symbol_{lanes}", [*parts, *_sources([lane_algebra._lu_solve_lanes])],
                     [*_HELPER_NAMES, *lane_library.INLINED], 'error_model="numpy"')  # fmt: skip
    module.__dict__["_lu_solve_lanes"] = eval(f"njit({_CALLEE_OPTIONS})", module.__dict__)(
        module.__dict__["_lu_solve_lanes"]
    )
    return _entry_points(module)


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x).view(np.int64 if x.dtype == np.float64 else x.dtype)


def _lanes(arrays: list[np.ndarray]) -> np.ndarray:
    return np.ascontiguousarray(np.stack(arrays, axis=-1))


def _systems(lanes: int, n: int, m: int, seed: int):
    """Per lane a stabilisable (A, B, Q, R) and a start P near (or, in some lanes, far from) the
    DARE's solution; one lane has a singular R + BᵀPB (R = 0, B = 0) so that its gain fails."""
    rng = np.random.default_rng(seed)
    A, B, Q, R, P, P_dare = [], [], [], [], [], []
    for q in range(lanes):
        a = rng.standard_normal((n, n)) * 0.7
        b = rng.standard_normal((n, m))
        g = rng.standard_normal((n, n))
        qq = g @ g.T + 0.1 * np.eye(n)
        h = rng.standard_normal((m, m))
        r = h @ h.T + 0.5 * np.eye(m)
        solution = scipy.linalg.solve_discrete_are(a, b, qq, r)
        start = solution * (1.0 + (0.3 if q % 3 == 1 else 1e-6) * rng.standard_normal((n, n)))
        start = 0.5 * (start + start.T)
        if q == lanes - 1 and lanes > 2:
            b, r = np.zeros((n, m)), np.zeros((m, m))
        A.append(a), B.append(b), Q.append(qq), R.append(r), P.append(start), P_dare.append(solution)
    return [_lanes(x) for x in (A, B, Q, R, P)], P_dare


def _newton_arrays(lanes: int, n: int, m: int, seed: int) -> dict[str, np.ndarray]:
    (A, B, Q, R, P), _ = _systems(lanes, n, m, seed)
    nu = n * (n + 1) // 2
    iu, ju = dense.upper_triangle(n)
    z = np.zeros
    return {
        "A": A, "B": B, "Q": Q, "R": R, "P": P, "P_new": z((n, n, lanes)), "K": z((m, n, lanes)),
        "Acl": z((n, n, lanes)), "S": z((n, n, lanes)), "stein": z((nu, nu, lanes)), "rhs": z((nu, 1, lanes)),
        "iu": iu, "ju": ju, "wmm": z((m, m, lanes)), "wmn": z((m, n, lanes)), "BtP": z((m, n, lanes)),
        "ok": np.ones(lanes, dtype=np.bool_), "ws": z((8, lanes)), "piv": z(lanes, dtype=np.int64),
        "change": z(lanes),
    }  # fmt: skip


_GAIN_ARGS = ("A", "B", "R", "P", "K", "wmm", "wmn", "BtP", "ok", "ws", "piv")


@pytest.mark.parametrize("lanes", WIDTHS)
@pytest.mark.parametrize(("n", "m", "seed"), [(3, 1, 0), (4, 2, 1), (2, 2, 2), (1, 1, 3), (5, 3, 4)])
def test_the_newton_iterate_by_symbol_equals_the_in_kernel_one_bit_for_bit(lanes, n, m, seed) -> None:
    arrays = {"symbol": _newton_arrays(lanes, n, m, seed), "kernel": _newton_arrays(lanes, n, m, seed)}
    by_symbol(lanes).newton(*arrays["symbol"].values())
    in_kernel(lanes).newton(*arrays["kernel"].values())
    for name, value in arrays["symbol"].items():
        np.testing.assert_array_equal(_bits(value), _bits(arrays["kernel"][name]), err_msg=name)
    assert np.all(arrays["symbol"]["change"][: max(1, lanes - 1)] >= 0.0)  # the good lanes iterated


@pytest.mark.parametrize("lanes", WIDTHS)
def test_the_newton_iterate_by_symbol_converges_to_scipys_dare(lanes) -> None:
    n, m = 3, 2
    arrays = _newton_arrays(lanes, n, m, 7)
    _, solutions = _systems(lanes, n, m, 7)
    good = range(lanes - 1) if lanes > 2 else range(lanes)
    for _ in range(40):
        by_symbol(lanes).newton(*arrays.values())
        arrays["P"][...] = arrays["P_new"]
    for q in good:
        np.testing.assert_allclose(arrays["P"][:, :, q], solutions[q], rtol=1e-9, atol=1e-12)
    if lanes > 2:
        assert arrays["change"][lanes - 1] == -1.0  # the singular gain's lane failed, and only it


@pytest.mark.parametrize("lanes", WIDTHS)
def test_the_gain_by_symbol_equals_in_kernel_and_numpy(lanes) -> None:
    n, m = 4, 2
    arrays = {"symbol": _newton_arrays(lanes, n, m, 11), "kernel": _newton_arrays(lanes, n, m, 11)}
    by_symbol(lanes).gain(*(arrays["symbol"][k] for k in _GAIN_ARGS))
    in_kernel(lanes).gain(*(arrays["kernel"][k] for k in _GAIN_ARGS))
    for name in _GAIN_ARGS:
        symbol, kernel = arrays["symbol"][name], arrays["kernel"][name]
        np.testing.assert_array_equal(_bits(symbol), _bits(kernel), err_msg=name)
    s = arrays["symbol"]
    for q in range(lanes - 1 if lanes > 2 else lanes):
        A, B, R, P = (s[k][..., q] for k in "ABRP")
        expected = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        np.testing.assert_allclose(s["K"][..., q], expected, rtol=1e-11, atol=1e-13)
        assert s["ok"][q]
    if lanes > 2:
        assert not s["ok"][lanes - 1]


@pytest.mark.parametrize("lanes", WIDTHS)
def test_the_cholesky_test_by_symbol_and_the_lu_beside_the_shims_equal_the_in_kernel_ones(lanes) -> None:
    rng = np.random.default_rng(5)
    n = 6
    a = rng.standard_normal((n, n, lanes)) + 3.0 * np.eye(n)[:, :, None] * (np.arange(lanes) % 2)
    a[:, 0, lanes - 1] = 0.0  # a singular lane
    b = rng.standard_normal((n, 2, lanes))
    g = rng.standard_normal((n, n, lanes))
    P = np.ascontiguousarray(np.einsum("ikq,jkq->ijq", g, g))
    P[:, :, 0] -= 50.0 * np.eye(n)  # an indefinite lane
    results = {}
    for label, entry in (("symbol", by_symbol(lanes)), ("kernel", in_kernel(lanes))):
        a_, b_ = a.copy(), b.copy()
        ok, ws, piv = np.ones(lanes, dtype=np.bool_), np.zeros((8, lanes)), np.zeros(lanes, dtype=np.int64)
        entry.lu(a_, b_, n, 2, ok, ws, piv)
        chol, flags = np.zeros((n, n, lanes)), np.zeros(lanes, dtype=np.bool_)
        entry.pd(P, chol, flags)
        results[label] = (a_, b_, ok, flags, chol)
    for x, y in zip(results["symbol"], results["kernel"], strict=True):
        np.testing.assert_array_equal(_bits(x), _bits(y))
    assert not results["symbol"][2][lanes - 1] and not results["symbol"][3][0]


@pytest.mark.parametrize("name", ["P", "K", "ok"])
def test_the_shims_refuse_an_array_that_is_not_c_contiguous_when_the_kernel_compiles(name) -> None:
    """The C callables index their arrays as C-contiguous: a strided view is refused by its type."""
    lanes = LANE_WIDTHS["lanes"]
    arrays = _newton_arrays(lanes, 3, 1, 0)
    arrays[name] = np.asfortranarray(arrays[name]) if arrays[name].ndim > 1 else arrays[name][::1]
    if arrays[name].ndim == 1:
        arrays[name] = np.ones(2 * lanes, dtype=arrays[name].dtype)[::2]  # a strided lane vector
    with pytest.raises(TypingError, match="lane library: expected a C-contiguous array"):
        by_symbol(lanes).newton(*arrays.values())
    with pytest.raises(TypingError, match="lane library: expected a C-contiguous array"):
        by_symbol(lanes).gain(*(arrays[k] for k in _GAIN_ARGS))


def test_symbols_name_the_width_and_the_code(monkeypatch) -> None:
    names = {lanes: lane_library.symbols(lanes) for lanes in WIDTHS}
    distinct = {s for by_name in names.values() for s in by_name.values()}
    assert len(distinct) == len(WIDTHS) * len(lane_library.NAMES)
    source = lane_library.library_source(16)
    monkeypatch.setattr(lane_library, "library_source", lambda lanes: source + "\n# edited\n")
    assert set(lane_library.symbols(16).values()).isdisjoint(names[16].values())


def test_a_kernel_calls_the_library_by_the_symbols_of_its_width() -> None:
    sweep = part2_sweep(1)
    components = resolve_components(sweep.model)
    for lanes in WIDTHS:
        text = kernel_source(components, lanes)
        assert all(f"'{symbol}'" in text for symbol in lane_library.symbols(lanes).values())
        assert "\nUSES_LANE_LIBRARY = True\n" in text
        # the library's functions are not compiled inside the kernel any more
        assert "def _newton_lanes(A, B, Q, R, P, P_new" in text
        assert "_NEWTON_LANES_C(" in text and "_vnegprod2(_ld(Acl" not in text


def test_registering_is_idempotent_and_placeholders_never_replace_the_library() -> None:
    real = {lanes: lane_library.register(lanes) for lanes in WIDTHS}
    assert all(lane_library.registered_or_cached(lanes) for lanes in WIDTHS)
    lane_library.bind_placeholders()
    for lanes in WIDTHS:
        assert lane_library.register(lanes) == real[lanes]
        assert all(address != 0 for address in real[lanes].values())


def test_the_lu_has_no_entry_point_of_its_own_and_stays_in_the_kernel_for_components_calling_it():
    """The gain and the Newton iterate inline the LU inside the library; no kernel called the LU
    but through them, so the library compiles no entry point for it. A kernel module still holds
    it (numba compiles it only if a component calls it by name), under its own name."""
    assert "_lu_solve_lanes" not in lane_library.NAMES and "_lu_solve_lanes" not in lane_library.SIGNATURES
    assert lane_algebra._lu_solve_lanes in lane_algebra.LIBRARY
    assert "def _lu_solve_native" not in lane_library.library_source(16)
    text = kernel_source(resolve_components(part2_sweep(1).model), LANE_WIDTHS["lanes"])
    assert "def _lu_solve_lanes(a, b, n, nrhs, ok, ws, piv):" in text and "_LU_LANES_C" not in text
