"""The scalar doubling fallback of the lane DARE, called by symbol instead of linked into each kernel.

The lane DARE (:func:`dcgame.engine.kernels.lane_algebra._dare_lanes`) solves the lanes that
need it (no warm start, a failed or non-convergent Newton iteration, P not positive definite) one
by one with the scalar doubling :func:`~dcgame.engine.kernels.dense._sda` and one Newton polish
:func:`~dcgame.engine.kernels.dense._newton_step`. Called as ordinary jitted functions, numba
links their code into every kernel that calls them and LLVM optimises it again and compiles it to
machine code again inside the kernel's entry point (about 2 of the 8-lane exact kernel's 32 CPU
seconds, docs/engine.md), although they run on under 1 % of the steps.

Here they are compiled once per installation as C callables (:func:`numba.cfunc`,
``cache=True``), and the kernel module calls them through two external symbols,
:data:`SDA_SYMBOL` and :data:`NEWTON_SYMBOL` (:class:`numba.types.ExternalFunction`, resolved when
the kernel's machine code is loaded). :func:`register` compiles or loads the C callables and binds
the symbols in this process; :mod:`dcgame.engine.compose` calls it before a kernel that uses them
is compiled or loaded from its cache. The shims :func:`_sda` and :func:`_newton_step` keep the
dense functions' signatures, so the lane DARE is unchanged; they pass the arrays as data pointers
with their sizes, and the C callables see the same C-contiguous arrays (:func:`numba.carray`) and
run the same dense code, so results are bit-identical.

The arrays must be C-contiguous and shaped as in :mod:`~dcgame.engine.kernels.dense`: A, Q, P,
P_new, Acl, S (n, n); B (n, m); R, wmm (m, m); K, wmn, BtP (m, n); stein (nu, nu), rhs (nu, 1),
iu, ju (nu,) int64, nu = n(n+1)/2 (the control law's workspace allocates them so); the shims
raise ValueError otherwise.
"""

# ruff: noqa: N806 - matrix names follow the paper (A, B, Q, R, P)

from __future__ import annotations

import os
import threading

from numba import carray, types

from .dense import _newton_step as _dense_newton_step
from .dense import _sda as _dense_sda

__all__ = [
    "FUNCTIONS", "IMPORTS", "NEWTON_SYMBOL", "SDA_SYMBOL",
    "bind_placeholders", "register", "registered_or_cached",
]  # fmt: skip

# The symbols the kernel module calls. A change of the C signature must change the name (the
# kernel's cache records only the name); a change of the dense code behind it needs no new name.
SDA_SYMBOL = "dcgame_dense_sda_v1"
NEWTON_SYMBOL = "dcgame_dense_newton_step_v1"

_F = types.CPointer(types.float64)
_I = types.CPointer(types.int64)
_SDA_SIGNATURE = types.int64(_F, _F, _F, _F, _F, types.int64, types.int64)
_NEWTON_SIGNATURE = types.float64(
    _F, _F, _F, _F, _F, _F, _F, _F, _F, _F, _F, _I, _I, _F, _F, _F, types.int64, types.int64, types.int64
)

# Called from the kernel module (imported there by name).
SDA_C = types.ExternalFunction(SDA_SYMBOL, _SDA_SIGNATURE)
NEWTON_C = types.ExternalFunction(NEWTON_SYMBOL, _NEWTON_SIGNATURE)

# What the kernel module imports to call the shims below.
IMPORTS = ("from dcgame.engine.kernels.fallback import NEWTON_C, SDA_C",)


def _fits(a, rows, cols):
    """``a`` is a C-contiguous (rows, cols) array (what the C callables assume)."""
    return a.shape[0] == rows and a.shape[1] == cols and a.flags.c_contiguous


def _sda(A, B, Q, R, P):
    """:func:`dcgame.engine.kernels.dense._sda` through its C callable (same arguments, same result)."""
    n = A.shape[0]
    m = B.shape[1]
    if not (_fits(A, n, n) and _fits(B, n, m) and _fits(Q, n, n) and _fits(R, m, m) and _fits(P, n, n)):
        raise ValueError("fallback: an array of another shape or not C-contiguous")
    return SDA_C(A.ctypes, B.ctypes, Q.ctypes, R.ctypes, P.ctypes, n, m) != 0


def _newton_step(A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, work_mm, work_mn, BtP):
    """:func:`dcgame.engine.kernels.dense._newton_step` through its C callable (same arguments and result)."""
    n = A.shape[0]
    m = B.shape[1]
    nu = iu.shape[0]
    square = _fits(A, n, n) and _fits(Q, n, n) and _fits(P, n, n) and _fits(P_new, n, n) and _fits(Acl, n, n)
    if not (square and _fits(S, n, n) and _fits(B, n, m) and _fits(R, m, m) and _fits(work_mm, m, m)
            and _fits(K, m, n) and _fits(work_mn, m, n) and _fits(BtP, m, n) and _fits(stein, nu, nu)
            and _fits(rhs, nu, 1) and ju.shape[0] == nu and iu.flags.c_contiguous and ju.flags.c_contiguous
            and nu == n * (n + 1) // 2):  # fmt: skip
        raise ValueError("fallback: an array of another shape or not C-contiguous")
    return NEWTON_C(
        A.ctypes, B.ctypes, Q.ctypes, R.ctypes, P.ctypes, P_new.ctypes, K.ctypes, Acl.ctypes, S.ctypes,
        stein.ctypes, rhs.ctypes, iu.ctypes, ju.ctypes, work_mm.ctypes, work_mn.ctypes, BtP.ctypes,
        n, m, nu,
    )  # fmt: skip


# The shims the composer pastes into a kernel module (undecorated source, like the lane algebra).
FUNCTIONS = (_fits, _sda, _newton_step)


def _sda_native(a, b, q, r, p, n, m):
    ok = _dense_sda(
        carray(a, (n, n)), carray(b, (n, m)), carray(q, (n, n)), carray(r, (m, m)), carray(p, (n, n))
    )
    return 1 if ok else 0


def _newton_native(a, b, q, r, p, p_new, k, acl, s, stein, rhs, iu, ju, wmm, wmn, btp, n, m, nu):
    return _dense_newton_step(
        carray(a, (n, n)), carray(b, (n, m)), carray(q, (n, n)), carray(r, (m, m)), carray(p, (n, n)),
        carray(p_new, (n, n)), carray(k, (m, n)), carray(acl, (n, n)), carray(s, (n, n)),
        carray(stein, (nu, nu)), carray(rhs, (nu, 1)), carray(iu, (nu,)), carray(ju, (nu,)),
        carray(wmm, (m, m)), carray(wmn, (m, n)), carray(btp, (m, n)),
    )  # fmt: skip


_LOCK = threading.Lock()
_REGISTERED: dict[str, int] = {}


def register() -> dict[str, int]:
    """Compile (or load from numba's cache) the two C callables and bind :data:`SDA_SYMBOL` and
    :data:`NEWTON_SYMBOL` to them in this process; idempotent. Returns the symbols' addresses."""
    with _LOCK:
        if not _REGISTERED:
            import llvmlite.binding as llvm
            from numba import cfunc

            from ..collector import collector_paused

            for symbol, signature, native in (
                (SDA_SYMBOL, _SDA_SIGNATURE, _sda_native),
                (NEWTON_SYMBOL, _NEWTON_SIGNATURE, _newton_native),
            ):
                with collector_paused():  # compiling: docs/engine.md
                    compiled = cfunc(signature, cache=True, error_model="numpy")(native)
                llvm.add_symbol(symbol, compiled.address)
                _REGISTERED[symbol] = compiled.address
        return dict(_REGISTERED)


_NATIVES = (_sda_native, _newton_native)


def registered_or_cached() -> bool:
    """Whether :func:`register` has nothing to compile: the callables are bound in this process,
    or numba's on-disk cache holds an index for both (then registering loads them)."""
    if _REGISTERED:
        return True
    from numba.core.caching import FunctionCache

    try:
        return all(os.path.exists(FunctionCache(fn)._cache_file._index_path) for fn in _NATIVES)
    except Exception:  # noqa: BLE001 - numba internals changed or no cache location: unknown
        return False


def bind_placeholders() -> None:
    """Bind :data:`SDA_SYMBOL` and :data:`NEWTON_SYMBOL` to the C library's ``abort``, for a process
    that compiles kernels and never runs them (:mod:`dcgame.engine.background`).

    Compiling a kernel resolves its external symbols, but its cached machine code records only
    their names, resolved again by each process that loads it, so the placeholder never reaches
    another process. Were a kernel run here, the process would abort: no number is computed with
    a placeholder. Does nothing once :func:`register` has bound the real callables.
    """
    import ctypes

    import llvmlite.binding as llvm

    with _LOCK:
        if _REGISTERED:
            return
        address = ctypes.cast(ctypes.CDLL(None).abort, ctypes.c_void_p).value
        for symbol in (SDA_SYMBOL, NEWTON_SYMBOL):
            llvm.add_symbol(symbol, address)
            _REGISTERED[symbol] = address
