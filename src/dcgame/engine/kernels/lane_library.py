"""The lane algebra's Newton iterate, gain and Cholesky test (with the LU they use), compiled once
per lane width and called by symbol.

Every exact kernel calls the same three lane functions of :mod:`dcgame.engine.kernels.lane_algebra`
(``_newton_lanes``, ``_gain_lanes``, ``_positive_definite_lanes``; the first two solve with
``_lu_solve_lanes``). Pasted into each kernel module, they were compiled again in every kernel
(about 6–8 CPU-s of the paper kernel's cold compile at 16 lanes), and in the process that compiles
the kernel: the compile helper's critical path (docs/engine.md). Here they are compiled once per
installation and lane width L into a *lane library*: a generated module (the lane helpers for L and
the four functions' source, as in a kernel module) whose C callables, one per function but the LU
(:func:`numba.cfunc`, ``cache=True``), take data pointers and sizes and rebuild the arrays with
:func:`numba.carray`. They are bound to symbols named by L and a digest of the library's source
(:func:`symbols`), so a kernel's cached machine code, which records only the names, never meets a
library of other code.

A kernel module calls them through shims with the lane functions' own names and signatures
(:data:`FUNCTIONS`, pasted into it; the component code is unchanged). A shim passes the arrays as
data pointers (:func:`c_data`, which refuses at compile time an array whose type is not
C-contiguous) with their sizes: the callables run the same source on the same memory, so results
are bit-identical to the functions compiled inside the kernel. It is also faster (paired,
docs/engine.md): the callables index C-contiguous arrays of known layout and count no references,
and each callable has its lane function (and that function's callees) inlined by numba, so that
no call inside the library passes its arrays field by field (about 1.2x the exact engine's rate).

:func:`register` compiles (or loads from numba's cache) the library for L and binds its symbols;
:mod:`dcgame.engine.compose` calls it before a kernel that uses it is compiled or loaded, and the
runner's warm-up in the calling process while a compile helper compiles the kernel.
:func:`bind_placeholders` binds the symbols to ``abort`` in a helper, which compiles kernels and
never runs them.
"""

# ruff: noqa: F821 - LANES and the library callables are bound in the generated modules

from __future__ import annotations

import functools
import hashlib
import inspect
import textwrap
import threading
from typing import Any

from numba import types
from numba.core.errors import TypingError
from numba.extending import intrinsic

from . import lane_algebra
from .lanes import HELPERS, LANE_WIDTHS, helpers_source

__all__ = [
    "FUNCTIONS", "INLINED", "NAMES", "SIGNATURES", "bind_placeholders", "kernel_lines", "library_source",
    "c_data", "register", "registered_or_cached", "symbols",
]  # fmt: skip

_F = types.CPointer(types.float64)
_I = types.CPointer(types.int64)
_B = types.CPointer(types.boolean)
_N = types.int64

# The C signatures, by library function. The symbols' digest covers them and the library's
# source; VERSION is for a change of the calling convention that shows in neither (what an
# argument means), since a kernel's cache records only the symbols' names.
VERSION = 1
SIGNATURES = {
    # A, B, R, P, K, wmm, wmn, BtP, ok, ws, piv; n, m, ws rows
    "_gain_lanes": types.void(_F, _F, _F, _F, _F, _F, _F, _F, _B, _F, _I, _N, _N, _N),
    # A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, ok, ws, piv, change;
    # n, m, nu, ws rows
    "_newton_lanes": types.void(
        _F, _F, _F, _F, _F, _F, _F, _F, _F, _F, _F, _I, _I, _F, _F, _F, _B, _F, _I, _F, _N, _N, _N, _N
    ),
    # P, chol, pd; n
    "_positive_definite_lanes": types.void(_F, _F, _B, _N),
}
NAMES = tuple(SIGNATURES)


@intrinsic
def c_data(typingctx: Any, array: types.Type) -> tuple:
    """The data pointer of a C-contiguous array (for the lane library's C callables); any other
    layout is refused when the calling kernel is compiled: the callables index their arrays as
    C-contiguous, so a strided view would be read wrongly."""
    if not isinstance(array, types.Array) or array.layout != "C":
        raise TypingError(f"lane library: expected a C-contiguous array, got {array}")

    def codegen(context, builder, signature, args):
        return context.make_array(array)(context, builder, args[0]).data

    return types.CPointer(array.dtype)(array), codegen


# --------------------------------------------------------------------------- the library's C callables
# Source pasted into the library module, after the lane helpers and the lane functions.


def _gain_native(a, b, r, p, k, wmm, wmn, btp, ok, ws, piv, n, m, rw):
    _gain_lanes(
        carray(a, (n, n, LANES)), carray(b, (n, m, LANES)), carray(r, (m, m, LANES)),
        carray(p, (n, n, LANES)), carray(k, (m, n, LANES)), carray(wmm, (m, m, LANES)),
        carray(wmn, (m, n, LANES)), carray(btp, (m, n, LANES)), carray(ok, (LANES,)),
        carray(ws, (rw, LANES)), carray(piv, (LANES,)),
    )  # fmt: skip


def _newton_native(a, b, q, r, p, p_new, k, acl, s, stein, rhs, iu, ju, wmm, wmn, btp, ok, ws, piv, change,
                   n, m, nu, rw):  # fmt: skip
    _newton_lanes(
        carray(a, (n, n, LANES)), carray(b, (n, m, LANES)), carray(q, (n, n, LANES)),
        carray(r, (m, m, LANES)), carray(p, (n, n, LANES)), carray(p_new, (n, n, LANES)),
        carray(k, (m, n, LANES)), carray(acl, (n, n, LANES)), carray(s, (n, n, LANES)),
        carray(stein, (nu, nu, LANES)), carray(rhs, (nu, 1, LANES)), carray(iu, (nu,)), carray(ju, (nu,)),
        carray(wmm, (m, m, LANES)), carray(wmn, (m, n, LANES)), carray(btp, (m, n, LANES)),
        carray(ok, (LANES,)), carray(ws, (rw, LANES)), carray(piv, (LANES,)), carray(change, (LANES,)),
    )  # fmt: skip


def _positive_definite_native(p, chol, pd, n):
    _positive_definite_lanes(carray(p, (n, n, LANES)), carray(chol, (n, n, LANES)), carray(pd, (LANES,)))


_NATIVES = {
    "_gain_lanes": _gain_native,
    "_newton_lanes": _newton_native,
    "_positive_definite_lanes": _positive_definite_native,
}


# --------------------------------------------------------------------------- the shims, pasted into kernels
# Undecorated source like the lane algebra; ``_GAIN_LANES_C`` … and ``_c_data`` are bound by
# :func:`kernel_lines`. The shims test no shapes: the lane algebra compiled inside a kernel did not
# either (numba does not check bounds), and the tests written out here cost about 6 s of every
# kernel's cold compile (measured: 3.5 s of the entry point's front end, 3 s of LLVM). What the C
# callables add to the lane algebra's contract, C-contiguous arrays, is checked when the kernel is
# compiled, from the arrays' types (:func:`c_data`).


def _gain_lanes(A, B, R, P, K, wmm, wmn, BtP, ok, ws, piv):
    """:func:`dcgame.engine.kernels.lane_algebra._gain_lanes` through the lane library."""
    _GAIN_LANES_C(_c_data(A), _c_data(B), _c_data(R), _c_data(P), _c_data(K), _c_data(wmm), _c_data(wmn),
                  _c_data(BtP), _c_data(ok), _c_data(ws), _c_data(piv), A.shape[0], B.shape[1],
                  ws.shape[0])  # fmt: skip


def _newton_lanes(A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, ok, ws, piv, change):
    """:func:`dcgame.engine.kernels.lane_algebra._newton_lanes` through the lane library."""
    _NEWTON_LANES_C(_c_data(A), _c_data(B), _c_data(Q), _c_data(R), _c_data(P), _c_data(P_new), _c_data(K),
                    _c_data(Acl), _c_data(S), _c_data(stein), _c_data(rhs), _c_data(iu), _c_data(ju),
                    _c_data(wmm), _c_data(wmn), _c_data(BtP), _c_data(ok), _c_data(ws), _c_data(piv),
                    _c_data(change), A.shape[0], B.shape[1], iu.shape[0], ws.shape[0])  # fmt: skip


def _positive_definite_lanes(P, chol, pd):
    """:func:`dcgame.engine.kernels.lane_algebra._positive_definite_lanes` through the lane library."""
    _CHOLESKY_LANES_C(_c_data(P), _c_data(chol), _c_data(pd), P.shape[0])


# The shims the composer pastes into a kernel module and into their callers (INLINED): called as
# functions, every array they pass would be reference-counted at each call.
FUNCTIONS = (_gain_lanes, _newton_lanes, _positive_definite_lanes)
INLINED = tuple(fn.__name__ for fn in FUNCTIONS)
_EXTERNALS = {
    "_gain_lanes": "_GAIN_LANES_C",
    "_newton_lanes": "_NEWTON_LANES_C",
    "_positive_definite_lanes": "_CHOLESKY_LANES_C",
}


def _source(fn: Any) -> str:
    return textwrap.dedent(inspect.getsource(fn))


@functools.lru_cache(maxsize=8)
def library_source(lanes: int) -> str:
    """The Python source of the lane library for width ``lanes`` (undecorated functions; the
    library's callables are compiled from it by :func:`register`)."""
    parts = [
        '"""Generated by dcgame.engine.kernels.lane_library; do not edit (its digest names the file)."""',
        "# ruff: noqa",
        "import math\n\nimport numpy as np\nfrom numba import carray, njit\n",
        helpers_source(lanes),
        *(_source(fn) for fn in lane_algebra.LIBRARY),
        *(_source(_NATIVES[name]) for name in NAMES),
        f"for _name in {[*HELPERS, '_st', '_st1', '_st0']!r}:",
        '    globals()[_name] = njit(error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)('
        "globals()[_name])",
        # Inlined by numba into the C callable (and the gain and LU into the Newton iterate): called
        # as functions, every array argument went through numba's calling convention as its
        # fields, with reference counts, at each call; inlined, the arrays the callable rebuilds
        # from its pointers become registers. About 1.2x the exact engine's rate on every plant
        # measured, for about 1.5 CPU-s more of the library's once-per-installation compile
        # (docs/engine.md).
        f"for _name in {[fn.__name__ for fn in lane_algebra.LIBRARY]!r}:",
        '    globals()[_name] = njit(error_model="numpy", inline="always")(globals()[_name])',
    ]
    return "\n\n".join(parts) + "\n"


def _digest(lanes: int) -> str:
    import numba

    text = f"{numba.__version__}\nv{VERSION}\n{repr(SIGNATURES)}\n{library_source(lanes)}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def symbols(lanes: int) -> dict[str, str]:
    """The symbol of each library function at width ``lanes``: named by L, VERSION and a digest of
    the library's source and signatures (and the numba version)."""
    digest = _digest(lanes)
    return {name: f"dcgame_lanes{lanes}{name}_{digest}" for name in NAMES}


def kernel_lines(lanes: int) -> tuple[str, ...]:
    """The lines of a kernel module that bind the shims' external functions at width ``lanes``."""
    lines = [
        "from numba import types as _types",
        "from dcgame.engine.kernels.lane_library import SIGNATURES as _LANE_SIGNATURES",
        "from dcgame.engine.kernels.lane_library import c_data as _c_data",
    ]
    for name, symbol in symbols(lanes).items():
        lines.append(f"{_EXTERNALS[name]} = _types.ExternalFunction({symbol!r}, _LANE_SIGNATURES[{name!r}])")
    return tuple(lines)


def _module_name(lanes: int) -> str:
    return f"dcgame_lanes_l{lanes}_{_digest(lanes)}"


_LOCK = threading.Lock()
_REGISTERED: dict[int, dict[str, int]] = {}
_PLACEHOLDERS: set[int] = set()


def _library_module(lanes: int):
    """The generated library module for ``lanes`` (written once, imported once per process)."""
    from .. import compilation, compose

    name = _module_name(lanes)
    path = compilation.kernel_directory() / f"{name}.py"
    with compose._LOCK:
        module = compose._MODULES.get(name)
        if module is None:
            module = compose._import_generated(path, name, library_source(lanes))
            compose._MODULES[name] = module
    return module


def register(lanes: int) -> dict[str, int]:
    """Compile (or load from numba's cache) the lane library's C callables for width ``lanes`` and
    bind their symbols in this process; idempotent. Returns the symbols' addresses."""
    with _LOCK:
        if lanes not in _REGISTERED:  # placeholders count: a helper never runs a kernel
            import llvmlite.binding as llvm
            from numba import cfunc

            from ..collector import collector_paused
            from .lanes import slp_vectorizer

            module = _library_module(lanes)
            bound = {}
            for name, symbol in symbols(lanes).items():
                native = getattr(module, _NATIVES[name].__name__)
                with slp_vectorizer(lanes), collector_paused():  # compiling: docs/engine.md
                    compiled = cfunc(SIGNATURES[name], cache=True, error_model="numpy")(native)
                llvm.add_symbol(symbol, compiled.address)
                bound[symbol] = compiled.address
            _REGISTERED[lanes] = bound
        return dict(_REGISTERED[lanes])


def registered_or_cached(lanes: int) -> bool:
    """Whether :func:`register` has nothing to compile for ``lanes``: the callables are bound in
    this process, or numba's on-disk cache holds an index for each of them."""
    if lanes in _REGISTERED and lanes not in _PLACEHOLDERS:
        return True
    import os

    from numba.core.caching import FunctionCache

    try:
        module = _library_module(lanes)
        return all(
            os.path.exists(FunctionCache(getattr(module, _NATIVES[name].__name__))._cache_file._index_path)
            for name in NAMES
        )
    except Exception:  # noqa: BLE001 - numba internals changed or no cache location: unknown
        return False


def bind_placeholders() -> None:
    """Bind every lane width's library symbols to the C library's ``abort``, for a process that
    compiles kernels and never runs them (:mod:`dcgame.engine.background`); as for the doubling
    fallback (:func:`dcgame.engine.kernels.fallback.bind_placeholders`), the placeholder never
    reaches a cache. Leaves a width whose real callables are bound."""
    import ctypes

    import llvmlite.binding as llvm

    with _LOCK:
        address = ctypes.cast(ctypes.CDLL(None).abort, ctypes.c_void_p).value
        for lanes in sorted(set(LANE_WIDTHS.values())):
            if lanes in _REGISTERED:
                continue
            for symbol in symbols(lanes).values():
                llvm.add_symbol(symbol, address)
            _REGISTERED[lanes] = dict.fromkeys(symbols(lanes).values(), address)
            _PLACEHOLDERS.add(lanes)
