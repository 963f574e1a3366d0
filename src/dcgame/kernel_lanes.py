"""SIMD "lanes" variant of the compiled step kernel: L trajectories advanced together.

:func:`run_block_lanes` is a drop-in for :func:`dcgame.kernel.run_block` (same arguments, same
state and accumulator arrays, same results). Trajectories are taken in groups of ``LANES``;
inside a group every per-trajectory quantity carries a trailing lane axis (x[n, L], P[n, n, L],
the Stein system [ν, ν, L], ...). The hot paths (LU solves, gain, Newton step, observer bank,
averaged model, plant) load each lane vector as a tuple of L scalars before storing anything,
so LLVM's SLP vectoriser packs every elementwise operation into one AVX-512 instruction without
having to prove that arrays do not alias (a lane loop over arrays is not vectorised by numba:
8 iterations are below LLVM's loop-vectoriser threshold once alias checks are needed). No
``fastmath``: every lane performs exactly the IEEE operations, in exactly the order, of the
scalar kernel, and the results are bit-identical to it.

Exactness and grouping invariance
---------------------------------
A trajectory's arithmetic never depends on its lane-mates:

- partial pivoting of the small LU solves is done per lane with selects (each lane swaps its
  own rows), and the scalar kernel's ``f != 0`` skip is reproduced by a select;
- the Newton–Kleinman iterations of the warm-started DARE (eq. riccati_eq on (Ā(π), B̄(π),
  Q̄(π), R)) run while *some* lane is still iterating, but a lane whose iterate has been
  accepted (or has failed) is frozen: later iterations compute on it and discard the result,
  so each lane does exactly the iterations it would do alone;
- lanes that need the doubling fallback (no warm start, failed or non-convergent Newton, P not
  positive definite) are solved one by one with the scalar :func:`dcgame.kernel._sda` and the
  same single Newton polish as the scalar kernel;
- the remainder group (N not divisible by L) is padded by repeating the last trajectory; padded
  lanes are computed and never written back.

Division by zero inside a frozen or failed lane yields inf/NaN instead of an exception
(``error_model="numpy"``); such values stay in their lane.
"""

from __future__ import annotations

import math
import threading

import numba
import numpy as np
from numba import njit

from .kernel import (
    DARE_FAILED,
    DARE_FAILED_AT,
    DETECTED,
    DIVERGED_AT,
    HAVE_WARM,
    N_SWITCHES,
    NEWTON_MAX_ITER,
    NEWTON_RTOL,
    PREV_MODE,
    SEGMENT_START,
    _newton_step,
    _sda,
    upper_triangle,
)

__all__ = ["LANES", "run_block_lanes"]

LANES = 8  # doubles per AVX-512 register
_COMPILE_LOCK = threading.Lock()


# --- 8-lane tuples -------------------------------------------------------------------------------
# Lane vectors held as tuples of LANES scalars: all lanes are loaded before any is stored, so
# LLVM's SLP vectoriser can pack each elementwise operation into one SIMD instruction without
# having to prove that arrays do not alias. Elementwise IEEE operations only (no reassociation),
# so every lane computes exactly what the scalar kernel computes.


@njit(cache=True, error_model="numpy")
def _ld(a, i, j):
    """Lanes a[i, j, :] as a tuple."""
    return (a[i, j, 0], a[i, j, 1], a[i, j, 2], a[i, j, 3], a[i, j, 4], a[i, j, 5], a[i, j, 6], a[i, j, 7])


@njit(cache=True, error_model="numpy")
def _st(a, i, j, v):
    """Store the lane tuple v into a[i, j, :]."""
    a[i, j, 0] = v[0]
    a[i, j, 1] = v[1]
    a[i, j, 2] = v[2]
    a[i, j, 3] = v[3]
    a[i, j, 4] = v[4]
    a[i, j, 5] = v[5]
    a[i, j, 6] = v[6]
    a[i, j, 7] = v[7]


@njit(cache=True, error_model="numpy")
def _vabs(x):
    return (abs(x[0]), abs(x[1]), abs(x[2]), abs(x[3]), abs(x[4]), abs(x[5]), abs(x[6]), abs(x[7]))


@njit(cache=True, error_model="numpy")
def _vmul(x, y):
    return (
        x[0] * y[0],
        x[1] * y[1],
        x[2] * y[2],
        x[3] * y[3],
        x[4] * y[4],
        x[5] * y[5],
        x[6] * y[6],
        x[7] * y[7],
    )


@njit(cache=True, error_model="numpy")
def _vdiv(x, y):
    return (
        x[0] / y[0],
        x[1] / y[1],
        x[2] / y[2],
        x[3] / y[3],
        x[4] / y[4],
        x[5] / y[5],
        x[6] / y[6],
        x[7] / y[7],
    )


@njit(cache=True, error_model="numpy")
def _vrecip(x):
    return (1.0 / x[0], 1.0 / x[1], 1.0 / x[2], 1.0 / x[3], 1.0 / x[4], 1.0 / x[5], 1.0 / x[6], 1.0 / x[7])


@njit(cache=True, error_model="numpy")
def _vsubmul(s, x, y):
    """s − x·y per lane (multiply, then subtract: no fused multiply-add)."""
    return (
        s[0] - x[0] * y[0],
        s[1] - x[1] * y[1],
        s[2] - x[2] * y[2],
        s[3] - x[3] * y[3],
        s[4] - x[4] * y[4],
        s[5] - x[5] * y[5],
        s[6] - x[6] * y[6],
        s[7] - x[7] * y[7],
    )


@njit(cache=True, error_model="numpy")
def _velim(o, f, p):
    """o − f·p where f ≠ 0, else o, per lane (the scalar kernel's skip of zero multipliers)."""
    return (
        o[0] - f[0] * p[0] if f[0] != 0.0 else o[0],
        o[1] - f[1] * p[1] if f[1] != 0.0 else o[1],
        o[2] - f[2] * p[2] if f[2] != 0.0 else o[2],
        o[3] - f[3] * p[3] if f[3] != 0.0 else o[3],
        o[4] - f[4] * p[4] if f[4] != 0.0 else o[4],
        o[5] - f[5] * p[5] if f[5] != 0.0 else o[5],
        o[6] - f[6] * p[6] if f[6] != 0.0 else o[6],
        o[7] - f[7] * p[7] if f[7] != 0.0 else o[7],
    )


@njit(cache=True, error_model="numpy")
def _vgt(x, y):
    return (
        x[0] > y[0],
        x[1] > y[1],
        x[2] > y[2],
        x[3] > y[3],
        x[4] > y[4],
        x[5] > y[5],
        x[6] > y[6],
        x[7] > y[7],
    )


@njit(cache=True, error_model="numpy")
def _vsel(m, x, y):
    """x where m, else y, per lane."""
    return (
        x[0] if m[0] else y[0],
        x[1] if m[1] else y[1],
        x[2] if m[2] else y[2],
        x[3] if m[3] else y[3],
        x[4] if m[4] else y[4],
        x[5] if m[5] else y[5],
        x[6] if m[6] else y[6],
        x[7] if m[7] else y[7],
    )


@njit(cache=True, error_model="numpy")
def _vseli(m, r, y):
    """r where m, else y, per lane (integers)."""
    return (
        r if m[0] else y[0],
        r if m[1] else y[1],
        r if m[2] else y[2],
        r if m[3] else y[3],
        r if m[4] else y[4],
        r if m[5] else y[5],
        r if m[6] else y[6],
        r if m[7] else y[7],
    )


@njit(cache=True, error_model="numpy")
def _veqi(x, r):
    return (x[0] == r, x[1] == r, x[2] == r, x[3] == r, x[4] == r, x[5] == r, x[6] == r, x[7] == r)


@njit(cache=True, error_model="numpy")
def _vfilli(r):
    return (r, r, r, r, r, r, r, r)


@njit(cache=True, error_model="numpy")
def _vfill(r):
    return (r, r, r, r, r, r, r, r)


@njit(cache=True, error_model="numpy")
def _vaddmul(s, x, y):
    """s + x·y per lane (multiply, then add)."""
    return (
        s[0] + x[0] * y[0],
        s[1] + x[1] * y[1],
        s[2] + x[2] * y[2],
        s[3] + x[3] * y[3],
        s[4] + x[4] * y[4],
        s[5] + x[5] * y[5],
        s[6] + x[6] * y[6],
        s[7] + x[7] * y[7],
    )


@njit(cache=True, error_model="numpy")
def _vaddc(x, c):
    return (x[0] + c, x[1] + c, x[2] + c, x[3] + c, x[4] + c, x[5] + c, x[6] + c, x[7] + c)


@njit(cache=True, error_model="numpy")
def _vnegprod(x, y):
    """−(x·y) per lane."""
    return (
        -(x[0] * y[0]),
        -(x[1] * y[1]),
        -(x[2] * y[2]),
        -(x[3] * y[3]),
        -(x[4] * y[4]),
        -(x[5] * y[5]),
        -(x[6] * y[6]),
        -(x[7] * y[7]),
    )


@njit(cache=True, error_model="numpy")
def _vnegprod2(x1, y1, x2, y2):
    """−(x1·y1 + x2·y2) per lane."""
    return (
        -(x1[0] * y1[0] + x2[0] * y2[0]),
        -(x1[1] * y1[1] + x2[1] * y2[1]),
        -(x1[2] * y1[2] + x2[2] * y2[2]),
        -(x1[3] * y1[3] + x2[3] * y2[3]),
        -(x1[4] * y1[4] + x2[4] * y2[4]),
        -(x1[5] * y1[5] + x2[5] * y2[5]),
        -(x1[6] * y1[6] + x2[6] * y2[6]),
        -(x1[7] * y1[7] + x2[7] * y2[7]),
    )


@njit(cache=True, error_model="numpy")
def _vaddwsq(s, w, d):
    """s + (w·d)·d per lane."""
    return (
        s[0] + w * d[0] * d[0],
        s[1] + w * d[1] * d[1],
        s[2] + w * d[2] * d[2],
        s[3] + w * d[3] * d[3],
        s[4] + w * d[4] * d[4],
        s[5] + w * d[5] * d[5],
        s[6] + w * d[6] * d[6],
        s[7] + w * d[7] * d[7],
    )


@njit(cache=True, error_model="numpy")
def _vsub(x, y):
    return (
        x[0] - y[0],
        x[1] - y[1],
        x[2] - y[2],
        x[3] - y[3],
        x[4] - y[4],
        x[5] - y[5],
        x[6] - y[6],
        x[7] - y[7],
    )


@njit(cache=True, error_model="numpy")
def _ld1(a, i):
    """Lanes a[i, :] of a 2-d lane array as a tuple."""
    return (a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4], a[i, 5], a[i, 6], a[i, 7])


@njit(cache=True, error_model="numpy")
def _st1(a, i, v):
    """Store the lane tuple v into a[i, :]."""
    a[i, 0] = v[0]
    a[i, 1] = v[1]
    a[i, 2] = v[2]
    a[i, 3] = v[3]
    a[i, 4] = v[4]
    a[i, 5] = v[5]
    a[i, 6] = v[6]
    a[i, 7] = v[7]


@njit(cache=True, error_model="numpy")
def _vadd(x, y):
    return (
        x[0] + y[0],
        x[1] + y[1],
        x[2] + y[2],
        x[3] + y[3],
        x[4] + y[4],
        x[5] + y[5],
        x[6] + y[6],
        x[7] + y[7],
    )


@njit(cache=True, error_model="numpy")
def _vaddcm(s, c, x):
    """s + c·x per lane, c a scalar."""
    return (
        s[0] + c * x[0],
        s[1] + c * x[1],
        s[2] + c * x[2],
        s[3] + c * x[3],
        s[4] + c * x[4],
        s[5] + c * x[5],
        s[6] + c * x[6],
        s[7] + c * x[7],
    )


@njit(cache=True, error_model="numpy")
def _vcsubhalf(c, x):
    """c − 0.5·x per lane, c a scalar."""
    return (
        c - 0.5 * x[0],
        c - 0.5 * x[1],
        c - 0.5 * x[2],
        c - 0.5 * x[3],
        c - 0.5 * x[4],
        c - 0.5 * x[5],
        c - 0.5 * x[6],
        c - 0.5 * x[7],
    )


@njit(cache=True, error_model="numpy")
def _gather_row(w, z, kb, a):
    """(w[z[l], kb, a])_l: a noise entry of each lane's own noise row."""
    return (
        w[z[0], kb, a],
        w[z[1], kb, a],
        w[z[2], kb, a],
        w[z[3], kb, a],
        w[z[4], kb, a],
        w[z[5], kb, a],
        w[z[6], kb, a],
        w[z[7], kb, a],
    )


@njit(cache=True, error_model="numpy")
def _vaddgm(s, C, mode, a, j, x):
    """s + C[mode[l], a, j]·x[l] per lane: each lane's own mode matrix."""
    return (
        s[0] + C[mode[0], a, j] * x[0],
        s[1] + C[mode[1], a, j] * x[1],
        s[2] + C[mode[2], a, j] * x[2],
        s[3] + C[mode[3], a, j] * x[3],
        s[4] + C[mode[4], a, j] * x[4],
        s[5] + C[mode[5], a, j] * x[5],
        s[6] + C[mode[6], a, j] * x[6],
        s[7] + C[mode[7], a, j] * x[7],
    )


@njit(cache=True, error_model="numpy")
def _lu_solve_lanes(a, b, n, nrhs, ok, ws, piv):
    """Solve a x = b per lane in place (a (n, n, L), b (n, nrhs, L)); ok[l] cleared if singular.

    The same partial pivoting and operation order as :func:`dcgame.kernel._lu_solve`, made
    branch-free across lanes (each lane swaps its own rows). ``ws``, ``piv`` are unused scratch
    kept for a stable signature.
    """
    for col in range(n):
        big = _vabs(_ld(a, col, col))
        pv = _vfilli(col)
        for r in range(col + 1, n):
            v = _vabs(_ld(a, r, col))
            gt = _vgt(v, big)
            big = _vsel(gt, v, big)
            pv = _vseli(gt, r, pv)
        swap = False
        for q in range(LANES):
            bq = big[q]
            ok[q] = ok[q] and not (bq == 0.0 or not np.isfinite(bq))
            swap = swap or pv[q] != col
        # Row swaps by selects, skipped when no lane pivots (a swap with itself is the identity).
        for r in range(col + 1, n if swap else col + 1):
            s = _veqi(pv, r)
            for c in range(n):
                x = _ld(a, r, c)
                y = _ld(a, col, c)
                _st(a, r, c, _vsel(s, y, x))
                _st(a, col, c, _vsel(s, x, y))
            for c in range(nrhs):
                x = _ld(b, r, c)
                y = _ld(b, col, c)
                _st(b, r, c, _vsel(s, y, x))
                _st(b, col, c, _vsel(s, x, y))
        inv = _vrecip(_ld(a, col, col))
        for r in range(col + 1, n):
            f = _vmul(_ld(a, r, col), inv)
            for c in range(col + 1, n):
                _st(a, r, c, _velim(_ld(a, r, c), f, _ld(a, col, c)))
            for c in range(nrhs):
                _st(b, r, c, _velim(_ld(b, r, c), f, _ld(b, col, c)))
    for c in range(nrhs):
        for r in range(n - 1, -1, -1):
            s = _ld(b, r, c)
            for k in range(r + 1, n):
                s = _vsubmul(s, _ld(a, r, k), _ld(b, k, c))
            _st(b, r, c, _vdiv(s, _ld(a, r, r)))


@njit(cache=True, error_model="numpy")
def _gain_lanes(A, B, R, P, K, wmm, wmn, BtP, ok, ws, piv):
    """K = (R + BᵀPB)⁻¹BᵀPA per lane (eq. of K(π)); ok[l] cleared where R + BᵀPB is singular."""
    n = A.shape[0]
    m = B.shape[1]
    for a in range(m):
        for j in range(n):
            s = _vfill(0.0)
            for i in range(n):
                s = _vaddmul(s, _ld(B, i, a), _ld(P, i, j))
            _st(BtP, a, j, s)
    for a in range(m):
        for b in range(m):
            s = _ld(R, a, b)
            for i in range(n):
                s = _vaddmul(s, _ld(BtP, a, i), _ld(B, i, b))
            _st(wmm, a, b, s)
        for j in range(n):
            s = _vfill(0.0)
            for i in range(n):
                s = _vaddmul(s, _ld(BtP, a, i), _ld(A, i, j))
            _st(wmn, a, j, s)
    _lu_solve_lanes(wmm, wmn, m, n, ok, ws, piv)
    for a in range(m):
        for j in range(n):
            _st(K, a, j, _ld(wmn, a, j))


@njit(cache=True, error_model="numpy")
def _newton_lanes(A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, ok, ws, piv, change):
    """One Newton–Kleinman iterate P_new from P in every lane; change[l] = relative change or −1."""
    n = A.shape[0]
    m = B.shape[1]
    for q in range(LANES):
        ok[q] = True
    _gain_lanes(A, B, R, P, K, wmm, wmn, BtP, ok, ws, piv)
    for i in range(n):
        for j in range(n):
            s = _ld(A, i, j)
            for a in range(m):
                s = _vsubmul(s, _ld(B, i, a), _ld(K, a, j))
            _st(Acl, i, j, s)
    # S = Q + KᵀRK
    for i in range(n):
        for j in range(n):
            s = _ld(Q, i, j)
            for a in range(m):
                t = _vfill(0.0)
                for b in range(m):
                    t = _vaddmul(t, _ld(R, a, b), _ld(K, b, j))
                s = _vaddmul(s, _ld(K, a, i), t)
            _st(S, i, j, s)
    # Stein equation on the upper triangle: X_ij − Σ_kl Acl_ki X_kl Acl_lj = S_ij.
    nu = iu.shape[0]
    for e in range(nu):
        i = iu[e]
        j = ju[e]
        for f in range(nu):
            k = iu[f]
            l = ju[f]
            if k != l:
                c = _vnegprod2(_ld(Acl, k, i), _ld(Acl, l, j), _ld(Acl, l, i), _ld(Acl, k, j))
            else:
                c = _vnegprod(_ld(Acl, k, i), _ld(Acl, l, j))
            _st(stein, e, f, c if f != e else _vaddc(c, 1.0))
        _st(rhs, e, 0, _ld(S, i, j))
    # The scalar kernel stops at a singular gain; here the lane continues on garbage and is failed.
    gain_ok = ws[4]
    for q in range(LANES):
        gain_ok[q] = 1.0 if ok[q] else 0.0
    _lu_solve_lanes(stein, rhs, nu, 1, ok, ws, piv)
    ch = _vfill(0.0)
    nm = _vfill(0.0)
    for e in range(nu):
        i = iu[e]
        j = ju[e]
        weight = 1.0 if i == j else 2.0
        x = _ld(rhs, e, 0)
        _st(P_new, i, j, x)
        _st(P_new, j, i, x)
        d = _vsub(x, _ld(P, i, j))
        ch = _vaddwsq(ch, weight, d)
        nm = _vaddwsq(nm, weight, x)
    for q in range(LANES):
        good = ok[q] and gain_ok[q] != 0.0 and np.isfinite(nm[q])
        value = math.sqrt(ch[q] / nm[q]) if nm[q] > 0.0 else math.sqrt(ch[q])
        change[q] = value if good else -1.0


@njit(cache=True, error_model="numpy")
def _positive_definite_lanes(P, chol, pd):
    """pd[l] = P[..., l] passes the Cholesky test of :func:`dcgame.kernel._is_positive_definite`."""
    n = P.shape[0]
    for q in range(LANES):
        pd[q] = True
    for j in range(n):
        for q in range(LANES):
            s = P[j, j, q]
            for k in range(j):
                s -= chol[j, k, q] * chol[j, k, q]
            pos = s > 0.0
            pd[q] = pd[q] and pos
            d = math.sqrt(s if pos else 1.0)
            chol[j, j, q] = d
            for i in range(j + 1, n):
                t = P[i, j, q]
                for k in range(j):
                    t -= chol[i, k, q] * chol[j, k, q]
                chol[i, j, q] = t / d


@njit(cache=True, error_model="numpy")
def _dare_lanes(Ab, Bb, Qb, Rl, P, have_warm, iters, sc, iu, ju, sa, sb, sq, sr, sp, sscr, sK, sAcl, sS,
                sstein, srhs, swmm, swmn, sBtP, schol):  # fmt: skip
    """DARE into P per lane, warm-started Newton–Kleinman with per-lane freeze, else doubling.

    ``iters[l]`` is the Newton count used (> 0) or −1 where the doubling fallback ran, exactly
    as :func:`dcgame.kernel._solve_dare_warm` returns it. ``sc`` bundles the lane scratch.
    """
    scratch_P, K, Acl, S, stein, rhs, wmm, wmn, BtP, chol, ws, piv, ok, pd, active, sda, change, commit = sc
    n = Ab.shape[0]
    for q in range(LANES):
        active[q] = have_warm[q]
        sda[q] = not have_warm[q]
        iters[q] = 0
    for it in range(NEWTON_MAX_ITER):
        anyact = False
        for q in range(LANES):
            anyact = anyact or active[q]
        if not anyact:
            break
        _newton_lanes(Ab, Bb, Qb, Rl, P, scratch_P, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, ok, ws, piv,
                      change)  # fmt: skip
        for q in range(LANES):
            act = active[q]
            failed = act and change[q] < 0.0
            cm = act and not failed
            commit[q] = cm
            sda[q] = sda[q] or failed
            done = cm and change[q] <= NEWTON_RTOL
            active[q] = cm and not done
            pd[q] = done  # lanes to test for positive definiteness
        for i in range(n):
            for j in range(n):
                for q in range(LANES):
                    P[i, j, q] = scratch_P[i, j, q] if commit[q] else P[i, j, q]
        anytest = False
        for q in range(LANES):
            anytest = anytest or pd[q]
        if anytest:
            # pd is reused: save which lanes are being tested in ``ok``.
            for q in range(LANES):
                ok[q] = pd[q]
            _positive_definite_lanes(P, chol, pd)
            for q in range(LANES):
                if ok[q]:
                    if pd[q]:
                        iters[q] = it + 1
                    else:
                        sda[q] = True
    for q in range(LANES):
        if active[q]:
            sda[q] = True
        if sda[q]:
            iters[q] = -1
            m = Bb.shape[1]
            for i in range(n):
                for j in range(n):
                    sa[i, j] = Ab[i, j, q]
                    sq[i, j] = Qb[i, j, q]
                for a in range(m):
                    sb[i, a] = Bb[i, a, q]
            for a in range(m):
                for b in range(m):
                    sr[a, b] = Rl[a, b, q]
            if _sda(sa, sb, sq, sr, sp):
                c = _newton_step(
                    sa, sb, sq, sr, sp, sscr, sK, sAcl, sS, sstein, srhs, iu, ju, swmm, swmn, sBtP
                )
                if c >= 0.0:
                    for i in range(n):
                        for j in range(n):
                            sp[i, j] = sscr[i, j]
            else:
                iters[q] = DARE_FAILED
            for i in range(n):
                for j in range(n):
                    P[i, j, q] = sp[i, j]


@njit(cache=True, error_model="numpy")
def _table_gain_lanes(table_K, ti, belief, K):
    """K(π) per lane from the piecewise-Chebyshev table rows ``ti`` at π_0 (Clenshaw)."""
    J = table_K.shape[1]
    d1 = table_K.shape[2]
    m = table_K.shape[3]
    n = table_K.shape[4]
    for q in range(LANES):
        x = min(max(belief[0, q], 0.0), 1.0) * J
        j = min(int(x), J - 1)
        tt = 2.0 * (x - j) - 1.0
        coeffs = table_K[ti[q], j]
        for a in range(m):
            for c in range(n):
                b1 = 0.0
                b2 = 0.0
                for r in range(d1 - 1, 0, -1):
                    tmp = 2.0 * tt * b1 - b2 + coeffs[r, a, c]
                    b2 = b1
                    b1 = tmp
                K[a, c, q] = tt * b1 - b2 + coeffs[0, a, c]


@njit(cache=True, error_model="numpy")
def _run_group(
    g, k0, k1,
    A, B, C, Qm, gains, whitener, log_norm,
    schedules, schedule_index, w, v, noise_index, R, beta, K_true,
    floor, threshold, transition, use_transition, divergence_bound,
    x_state, x_hat_state, u_state, belief_state, P_state, state_int,
    J_total, E_pi, E_K, switch_times, switch_from, switch_to, delays, dare_stats,
    record, tr_state, tr_input, tr_estimate, tr_belief, tr_loglik, tr_gain,
    use_table, table_K, table_index, iu, ju,
):  # fmt: skip
    """Advance the trajectories g·L … g·L + L − 1 (padded past N) through steps k0 ≤ k < k1."""
    Lq = LANES
    N = beta.shape[0]
    M = A.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    p = C.shape[1]
    Tc = gains.shape[0]
    max_sw = switch_times.shape[1]
    nu = iu.shape[0]
    tl = np.empty(Lq, dtype=np.int64)
    for q in range(Lq):
        t = g * Lq + q
        tl[q] = t if t < N else N - 1
    sidx = np.empty(Lq, dtype=np.int64)
    zidx = np.empty(Lq, dtype=np.int64)
    ti = np.empty(Lq, dtype=np.int64)
    b_t = np.empty(Lq)
    x = np.empty((n, Lq))
    x_hat = np.empty((M, n, Lq))
    u = np.empty((m, Lq))
    belief = np.empty((M, Lq))
    P = np.empty((n, n, Lq))
    Rl = np.empty((m, m, Lq))
    J = np.empty(Lq)
    epi = np.empty(Lq)
    ek = np.empty(Lq)
    prev_mode = np.empty(Lq, dtype=np.int64)
    nsw = np.empty(Lq, dtype=np.int64)
    detected = np.empty(Lq, dtype=np.bool_)
    seg_start = np.empty(Lq, dtype=np.int64)
    div = np.empty(Lq, dtype=np.int64)
    dare_failed_at = np.empty(Lq, dtype=np.int64)
    have_warm = np.empty(Lq, dtype=np.bool_)
    for q in range(Lq):
        t = tl[q]
        sidx[q] = schedule_index[t]
        zidx[q] = noise_index[t]
        ti[q] = table_index[t]
        b_t[q] = beta[t]
        for a in range(n):
            x[a, q] = x_state[t, a]
            for j in range(n):
                P[a, j, q] = P_state[t, a, j]
            for i in range(M):
                x_hat[i, a, q] = x_hat_state[t, i, a]
        for a in range(m):
            u[a, q] = u_state[t, a]
            for b in range(m):
                Rl[a, b, q] = R[t, a, b]
        for i in range(M):
            belief[i, q] = belief_state[t, i]
        J[q] = J_total[t]
        epi[q] = E_pi[t]
        ek[q] = E_K[t]
        prev_mode[q] = state_int[t, PREV_MODE]
        nsw[q] = state_int[t, N_SWITCHES]
        detected[q] = state_int[t, DETECTED] != 0
        seg_start[q] = state_int[t, SEGMENT_START]
        div[q] = state_int[t, DIVERGED_AT]
        dare_failed_at[q] = state_int[t, DARE_FAILED_AT]
        have_warm[q] = state_int[t, HAVE_WARM] != 0
    newton_total = np.zeros(Lq, dtype=np.int64)
    sda_total = np.zeros(Lq, dtype=np.int64)
    mode = np.empty(Lq, dtype=np.int64)
    y = np.empty((p, Lq))
    r = np.empty((p, Lq))
    x_pred = np.empty((n, Lq))
    s2 = np.empty(Lq)
    acc = np.empty(Lq)
    qq = np.empty(Lq)
    loglik = np.empty((M, Lq))
    logw = np.empty((M, Lq))
    prior = np.empty((M, Lq))
    A_bar = np.empty((n, n, Lq))
    B_bar = np.empty((n, m, Lq))
    Q_bar = np.empty((n, n, Lq))
    K = np.empty((m, n, Lq))
    est = np.empty((n, Lq))
    iters = np.empty(Lq, dtype=np.int64)
    wmm = np.empty((m, m, Lq))
    wmn = np.empty((m, n, Lq))
    BtP = np.empty((m, n, Lq))
    ws = np.empty((8, Lq))
    piv = np.empty(Lq, dtype=np.int64)
    ok = np.empty(Lq, dtype=np.bool_)
    sc = (
        np.empty((n, n, Lq)), np.empty((m, n, Lq)), np.empty((n, n, Lq)), np.empty((n, n, Lq)),
        np.empty((nu, nu, Lq)), np.empty((nu, 1, Lq)), np.empty((m, m, Lq)), np.empty((m, n, Lq)),
        np.empty((m, n, Lq)), np.zeros((n, n, Lq)), np.empty((8, Lq)), np.empty(Lq, dtype=np.int64),
        np.empty(Lq, dtype=np.bool_), np.empty(Lq, dtype=np.bool_), np.empty(Lq, dtype=np.bool_),
        np.empty(Lq, dtype=np.bool_), np.empty(Lq), np.empty(Lq, dtype=np.bool_),
    )  # fmt: skip
    # scalar scratch for the doubling fallback
    sa = np.empty((n, n))
    sb = np.empty((n, m))
    sq = np.empty((n, n))
    sr = np.empty((m, m))
    sp = np.empty((n, n))
    sscr = np.empty((n, n))
    sK = np.empty((m, n))
    sAcl = np.empty((n, n))
    sS = np.empty((n, n))
    sstein = np.empty((nu, nu))
    srhs = np.empty((nu, 1))
    swmm = np.empty((m, m))
    swmn = np.empty((m, n))
    sBtP = np.empty((m, n))
    schol = np.zeros((n, n))
    for k in range(k0, k1):
        kb = k - k0
        for q in range(Lq):
            mode[q] = schedules[sidx[q], kb]
        for q in range(Lq):
            if div[q] < 0:
                nx = 0.0
                for i in range(n):
                    nx += x[i, q] * x[i, q]
                if not math.sqrt(nx) <= divergence_bound:
                    div[q] = k
                    for i in range(n):
                        x[i, q] = 0.0
                    for i in range(M):
                        for j in range(n):
                            x_hat[i, j, q] = 0.0
                    for a in range(m):
                        u[a, q] = 0.0
        # y_k = C_θ x_k + v_k
        for a in range(p):
            sv = _gather_row(v, zidx, kb, a)
            for j in range(n):
                sv = _vaddgm(sv, C, mode, a, j, _ld1(x, j))
            _st1(y, a, sv)
        kg = k if k < Tc else Tc - 1
        # observer bank and log-likelihoods
        for i in range(M):
            for a in range(n):
                sv = _vfill(0.0)
                for j in range(n):
                    sv = _vaddcm(sv, A[i, a, j], _ld(x_hat, i, j))
                vu = _vfill(0.0)
                for j in range(m):
                    vu = _vaddcm(vu, B[i, a, j], _ld1(u, j))
                _st1(x_pred, a, _vadd(sv, vu))
            for a in range(p):
                sv = _vfill(0.0)
                for j in range(n):
                    sv = _vaddcm(sv, C[i, a, j], _ld1(x_pred, j))
                _st1(r, a, _vsub(_ld1(y, a), sv))
            for a in range(n):
                sv = _vfill(0.0)
                for j in range(p):
                    sv = _vaddcm(sv, gains[kg, i, a, j], _ld1(r, j))
                _st(x_hat, i, a, _vadd(_ld1(x_pred, a), sv))
            sq2 = _vfill(0.0)
            for a in range(p):
                sv = _vfill(0.0)
                for j in range(p):
                    sv = _vaddcm(sv, whitener[i, a, j], _ld1(r, j))
                sq2 = _vaddmul(sq2, sv, sv)
            _st1(loglik, i, _vcsubhalf(log_norm[i], sq2))
        # tempered, floored update in log space (optionally after an IMM prediction)
        for i in range(M):
            if use_transition:
                for q in range(Lq):
                    acc[q] = 0.0
                for j in range(M):
                    c = transition[j, i]
                    for q in range(Lq):
                        acc[q] += belief[j, q] * c
                for q in range(Lq):
                    prior[i, q] = acc[q]
            else:
                for q in range(Lq):
                    prior[i, q] = belief[i, q]
        for q in range(Lq):
            acc[q] = -np.inf
        for i in range(M):
            for q in range(Lq):
                val = np.log(max(prior[i, q], floor)) + b_t[q] * loglik[i, q]
                logw[i, q] = val
                acc[q] = val if val > acc[q] else acc[q]
        for q in range(Lq):
            qq[q] = 0.0
        for i in range(M):
            for q in range(Lq):
                e = np.exp(logw[i, q] - acc[q])
                belief[i, q] = e
                qq[q] += e
        for q in range(Lq):
            s2[q] = 0.0
        for i in range(M):
            for q in range(Lq):
                bq = max(belief[i, q] / qq[q], floor)
                belief[i, q] = bq
                s2[q] += bq
        for i in range(M):
            for q in range(Lq):
                belief[i, q] /= s2[q]
        if use_table:
            _table_gain_lanes(table_K, ti, belief, K)
        else:
            # belief-averaged model (Ā, B̄, Q̄), DARE warm-started from P_{k-1}, gain K(π)
            for a in range(n):
                for j in range(n):
                    va = _vfill(0.0)
                    vq = _vfill(0.0)
                    for i in range(M):
                        bi = _ld1(belief, i)
                        va = _vaddcm(va, A[i, a, j], bi)
                        vq = _vaddcm(vq, Qm[i, a, j], bi)
                    _st(A_bar, a, j, va)
                    _st(Q_bar, a, j, vq)
                for j in range(m):
                    vb = _vfill(0.0)
                    for i in range(M):
                        vb = _vaddcm(vb, B[i, a, j], _ld1(belief, i))
                    _st(B_bar, a, j, vb)
            _dare_lanes(A_bar, B_bar, Q_bar, Rl, P, have_warm, iters, sc, iu, ju, sa, sb, sq, sr, sp, sscr,
                        sK, sAcl, sS, sstein, srhs, swmm, swmn, sBtP, schol)  # fmt: skip
            for q in range(Lq):
                if iters[q] > 0:
                    newton_total[q] += iters[q]
                else:
                    sda_total[q] += 1
                    if iters[q] == DARE_FAILED and dare_failed_at[q] < 0:
                        dare_failed_at[q] = k
                have_warm[q] = True
            _gain_lanes(A_bar, B_bar, Rl, P, K, wmm, wmn, BtP, ok, ws, piv)
        for a in range(n):
            for q in range(Lq):
                est[a, q] = 0.0
            for i in range(M):
                for q in range(Lq):
                    est[a, q] += belief[i, q] * x_hat[i, a, q]
        for a in range(m):
            for q in range(Lq):
                acc[q] = 0.0
            for j in range(n):
                for q in range(Lq):
                    acc[q] += K[a, j, q] * est[j, q]
            for q in range(Lq):
                u[a, q] = -acc[q]
        # record ‖x_k‖², the belief error, ‖K − K_true(θ_k)‖_F and detection delays
        for q in range(Lq):
            acc[q] = 0.0
        for i in range(n):
            for q in range(Lq):
                acc[q] += x[i, q] * x[i, q]
        for q in range(Lq):
            if div[q] < 0:
                J[q] += acc[q]
        if M == 2:
            for q in range(Lq):
                epi[q] += abs(belief[0, q] - (1.0 if mode[q] == 0 else 0.0))
        else:
            for q in range(Lq):
                acc[q] = 0.0
            for i in range(M):
                for q in range(Lq):
                    acc[q] += abs(belief[i, q] - (1.0 if mode[q] == i else 0.0))
            for q in range(Lq):
                epi[q] += 0.5 * acc[q]
        for q in range(Lq):
            acc[q] = 0.0
        for a in range(m):
            for j in range(n):
                for q in range(Lq):
                    d = K[a, j, q] - K_true[tl[q], mode[q], a, j]
                    acc[q] += d * d
        for q in range(Lq):
            ek[q] += math.sqrt(acc[q])
        for q in range(Lq):
            t = tl[q]
            mq = mode[q]
            if prev_mode[q] >= 0 and mq != prev_mode[q]:
                if nsw[q] < max_sw and t == g * Lq + q:
                    switch_times[t, nsw[q]] = k
                    switch_from[t, nsw[q]] = prev_mode[q]
                    switch_to[t, nsw[q]] = mq
                nsw[q] += 1
                detected[q] = False
                seg_start[q] = k
            prev_mode[q] = mq
            if not detected[q] and belief[mq, q] >= threshold:
                if nsw[q] - 1 < max_sw and t == g * Lq + q:
                    delays[t, nsw[q] - 1] = k - seg_start[q]
                detected[q] = True
            if record and t == g * Lq + q:
                for a in range(n):
                    tr_state[t, k, a] = x[a, q]
                    tr_estimate[t, k, a] = est[a, q]
                for a in range(m):
                    tr_input[t, k, a] = u[a, q]
                    for j in range(n):
                        tr_gain[t, k, a, j] = K[a, j, q]
                for i in range(M):
                    tr_belief[t, k, i] = belief[i, q]
                    tr_loglik[t, k, i] = loglik[i, q]
        # x_{k+1} = A_θ x_k + B_θ u_k + w_k
        for a in range(n):
            sv = _gather_row(w, zidx, kb, a)
            for j in range(n):
                sv = _vaddgm(sv, A, mode, a, j, _ld1(x, j))
            for j in range(m):
                sv = _vaddgm(sv, B, mode, a, j, _ld1(u, j))
            _st1(x_pred, a, sv)
        for a in range(n):
            _st1(x, a, _ld1(x_pred, a))
    for q in range(Lq):
        t = g * Lq + q
        if t >= N:
            continue
        for a in range(n):
            x_state[t, a] = x[a, q]
            for j in range(n):
                P_state[t, a, j] = P[a, j, q]
            for i in range(M):
                x_hat_state[t, i, a] = x_hat[i, a, q]
        for a in range(m):
            u_state[t, a] = u[a, q]
        for i in range(M):
            belief_state[t, i] = belief[i, q]
        J_total[t] = J[q]
        E_pi[t] = epi[q]
        E_K[t] = ek[q]
        state_int[t, PREV_MODE] = prev_mode[q]
        state_int[t, N_SWITCHES] = nsw[q]
        state_int[t, DETECTED] = 1 if detected[q] else 0
        state_int[t, SEGMENT_START] = seg_start[q]
        state_int[t, DIVERGED_AT] = div[q]
        state_int[t, DARE_FAILED_AT] = dare_failed_at[q]
        state_int[t, HAVE_WARM] = 1 if have_warm[q] else 0
        dare_stats[t, 0] += newton_total[q]
        dare_stats[t, 1] += sda_total[q]


@njit(cache=True, nogil=True, error_model="numpy")
def _run_block_lanes(
    k0, k1,
    A, B, C, Qm, gains, whitener, log_norm,
    schedules, schedule_index, w, v, noise_index, R, beta, K_true,
    floor, threshold, transition, use_transition, divergence_bound,
    x_state, x_hat_state, u_state, belief_state, P_state, state_int,
    J_total, E_pi, E_K, switch_times, switch_from, switch_to, delays, dare_stats,
    record, tr_state, tr_input, tr_estimate, tr_belief, tr_loglik, tr_gain,
    use_table, table_K, table_index,
):  # fmt: skip
    """The compiled body of :func:`run_block_lanes`: the groups of LANES one after another."""
    N = beta.shape[0]
    n = A.shape[1]
    iu, ju = upper_triangle(n)
    groups = (N + LANES - 1) // LANES
    for g in range(groups):
        _run_group(
            g, k0, k1, A, B, C, Qm, gains, whitener, log_norm,
            schedules, schedule_index, w, v, noise_index, R, beta, K_true,
            floor, threshold, transition, use_transition, divergence_bound,
            x_state, x_hat_state, u_state, belief_state, P_state, state_int,
            J_total, E_pi, E_K, switch_times, switch_from, switch_to, delays, dare_stats,
            record, tr_state, tr_input, tr_estimate, tr_belief, tr_loglik, tr_gain,
            use_table, table_K, table_index, iu, ju,
        )  # fmt: skip


def run_block_lanes(*args) -> None:
    """Drop-in for :func:`dcgame.kernel.run_block`: the same arguments, state and results.

    Trajectories are advanced in groups of :data:`LANES` (the engine runs slices on threads),
    each lane performing exactly the operations of the scalar kernel. Numba leaves LLVM's SLP
    vectoriser off by default; it is switched on (process-wide, under a lock) only while this
    kernel is first compiled or loaded from the cache, which is what packs the lane tuples into
    SIMD instructions. Without reassociation or contraction it cannot change a result.
    """
    if not _run_block_lanes.signatures:
        with _COMPILE_LOCK:
            previous = numba.config.SLP_VECTORIZE
            numba.config.SLP_VECTORIZE = 1
            try:
                _run_block_lanes(*args)
            finally:
                numba.config.SLP_VECTORIZE = previous
        return
    _run_block_lanes(*args)
