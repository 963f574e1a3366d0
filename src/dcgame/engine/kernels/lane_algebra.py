"""Lane algebra of the composed kernel: the DARE and the gain, L trajectories at a time.

Undecorated source, written with the lane helpers of :mod:`dcgame.engine.kernels.lanes`. The DARE
driver and the gain-table evaluation (:data:`FUNCTIONS`) are pasted by :mod:`dcgame.engine.compose`
into each generated kernel module (so ``LANES``, ``_ld``, ``_st`` … are bound there); the Newton
iterate, gain and Cholesky test (:data:`CALLED_BY_SYMBOL`), with the LU they inline
(:data:`LIBRARY`), are pasted the same way into the lane library of
:mod:`dcgame.engine.kernels.lane_library`, compiled once per lane width and called by the kernels
by symbol; the LU is also pasted into every kernel, compiled there only for a component that
calls it by name. Exactness and grouping invariance:

- partial pivoting of the small LU solves is done per lane (rows swapped as lane vectors where
  every lane pivots on the same row, else by each pivoting lane on its own), and the scalar
  elimination's skip of zero multipliers is reproduced exactly (``_velim``);
- the Newton–Kleinman iterations of the warm-started DARE (eq. riccati_eq on (Ā(π), B̄(π),
  Q̄(π), R)) run while *some* lane is still iterating, but a lane whose iterate has been accepted
  (or has failed) is frozen: later iterations compute on it and discard the result, so each lane
  does exactly the iterations it would do alone; a lane its caller marks ``skip`` (the belief
  LQR's reuse of P at an unchanged belief, ``BeliefLQR.warm_start``) is frozen from the start and
  keeps its P, so it costs time only while its group-mates iterate;
- lanes that need the doubling fallback (no warm start, failed or non-convergent Newton, P not
  positive definite) are solved one by one with the scalar :func:`dcgame.engine.kernels.dense._sda`
  and one Newton polish, called through the C callables of :mod:`dcgame.engine.kernels.fallback`
  (compiled once per installation, not linked into each kernel).

Division by zero inside a frozen or failed lane yields inf/NaN instead of an exception
(``error_model="numpy"``); such values stay in their lane.
"""

# ruff: noqa: F821 - LANES and the lane helpers are bound in the generated kernel module

import math

import numpy as np

from .dense import DARE_FAILED, NEWTON_MAX_ITER, NEWTON_RTOL
from .fallback import _newton_step, _sda

__all__ = ["CALLED_BY_SYMBOL", "FUNCTIONS", "INLINED"]


def _lu_solve_lanes(a, b, n, nrhs, ok, ws, piv):
    """Solve a x = b per lane in place (a (n, n, L), b (n, nrhs, L)); ok[l] cleared if singular.

    The same partial pivoting and operation order as :func:`dcgame.engine.kernels.dense._lu_solve`
    in every lane: the pivot search and the elimination run on lane vectors (the scalar
    elimination's skip of zero multipliers reproduced by ``_velim``); rows are swapped as lane
    vectors where every lane pivots on the same row, else by each lane that pivots on its own. A
    singular lane is not stopped: it goes on computing garbage and is failed through ``ok``.
    ``ws[0]`` (a float lane row) and ``piv`` (an int lane array) are overwritten as scratch.
    """
    big_lanes = ws[0]
    for col in range(n):
        big = _vabs(_ld(a, col, col))
        pv = _vfilli(col)
        for r in range(col + 1, n):
            v = _vabs(_ld(a, r, col))
            gt = _vgt(v, big)
            big = _vsel(gt, v, big)
            pv = _vseli(gt, r, pv)
        # Stored before the per-lane loop: a tuple indexed by a loop variable compiles to a jump
        # table per element (measured: 13 % of the solve).
        _st0(big_lanes, big)
        _st0(piv, pv)
        swap = False
        for q in range(LANES):
            bq = big_lanes[q]
            ok[q] = ok[q] and not (bq == 0.0 or not np.isfinite(bq))
            swap = swap or piv[q] != col
        # Where every lane pivots on the same row, the two rows are swapped as lane vectors;
        # otherwise each lane that pivots swaps its own two rows (plain moves). Swapping every
        # lane's rows by selects compiled to masked stores, slow on AMD cores (docs/engine.md).
        uniform = False
        p0 = col
        if swap:
            p0 = piv[0]
            uniform = True
            for q in range(1, LANES):
                uniform = uniform and piv[q] == p0
        if uniform:
            for c in range(n):
                x = _ld(a, p0, c)
                _st(a, p0, c, _ld(a, col, c))
                _st(a, col, c, x)
            for c in range(nrhs):
                x = _ld(b, p0, c)
                _st(b, p0, c, _ld(b, col, c))
                _st(b, col, c, x)
        elif swap:
            for q in range(LANES):
                p = piv[q]
                if p != col:
                    for c in range(n):
                        x = a[p, c, q]
                        a[p, c, q] = a[col, c, q]
                        a[col, c, q] = x
                    for c in range(nrhs):
                        x = b[p, c, q]
                        b[p, c, q] = b[col, c, q]
                        b[col, c, q] = x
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
    # Stored first: a tuple indexed by the lane loop's variable compiles to jump tables.
    ch_lanes = ws[1]
    nm_lanes = ws[2]
    _st0(ch_lanes, ch)
    _st0(nm_lanes, nm)
    for q in range(LANES):
        good = ok[q] and gain_ok[q] != 0.0 and np.isfinite(nm_lanes[q])
        value = math.sqrt(ch_lanes[q] / nm_lanes[q]) if nm_lanes[q] > 0.0 else math.sqrt(ch_lanes[q])
        change[q] = value if good else -1.0


def _positive_definite_lanes(P, chol, pd):
    """pd[l] = P[..., l] is positive definite (Cholesky succeeds with positive pivots).

    On lane vectors: each lane does the scalar Cholesky's operations in its order (a non-positive
    pivot is replaced by 1 so that the lane goes on without a domain error, and fails).
    """
    n = P.shape[0]
    zero = _vfill(0.0)
    one = _vfill(1.0)
    positive = _vfill(True)
    for j in range(n):
        s = _ld(P, j, j)
        for k in range(j):
            c = _ld(chol, j, k)
            s = _vsubmul(s, c, c)
        pos = _vgt(s, zero)
        positive = _vand(positive, pos)
        d = _vsqrt(_vsel(pos, s, one))
        _st(chol, j, j, d)
        for i in range(j + 1, n):
            t = _ld(P, i, j)
            for k in range(j):
                t = _vsubmul(t, _ld(chol, i, k), _ld(chol, j, k))
            _st(chol, i, j, _vdiv(t, d))
    _st0(pd, positive)


def _dare_lanes(Ab, Bb, Qb, Rl, P, have_warm, skip, iters, sc, iu, ju, sa, sb, sq, sr, sp, sscr, sK, sAcl,
                sS, sstein, srhs, swmm, swmn, sBtP, schol):  # fmt: skip
    """DARE into P per lane, warm-started Newton–Kleinman with per-lane freeze, else doubling.

    A lane with ``skip[l]`` keeps its P as it is (the caller knows it is already the solution:
    the belief has not moved since P was accepted) and does no work. ``iters[l]`` is the Newton
    count used (> 0), 0 where the lane was skipped, −1 where the doubling fallback ran, or
    ``DARE_FAILED`` where even the doubling failed. ``sc`` bundles the lane scratch.
    """
    scratch_P, K, Acl, S, stein, rhs, wmm, wmn, BtP, chol, ws, piv, ok, pd, active, sda, change, commit = sc
    n = Ab.shape[0]
    for q in range(LANES):
        active[q] = have_warm[q] and not skip[q]
        sda[q] = not have_warm[q] and not skip[q]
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


# The functions compiled once per lane width into the lane library (kernels.lane_library), each
# into a C entry point that the kernels call by symbol: every exact kernel calls them, and compiled
# inside each kernel they cost about 8 CPU-s of its cold compile (docs/engine.md).
CALLED_BY_SYMBOL = (
    _gain_lanes,
    _newton_lanes,
    _positive_definite_lanes,
)

# What the library's source holds, in this order: the functions above and the LU they inline. The
# LU has no entry point of its own: no kernel called it but through them (1.2 CPU-s of the
# library's compile, docs/engine.md).
LIBRARY = (_lu_solve_lanes, *CALLED_BY_SYMBOL)

# The functions the composer pastes into every kernel module, in order (the kernel calls the ones
# above through the lane library's shims, which carry their names). The LU is here for a component
# that calls it by name: numba compiles a pasted function only where it is called.
FUNCTIONS = (
    _lu_solve_lanes,
    _dare_lanes,
    _table_gain_lanes,
)

# The lane algebra functions numba inlines at their (single) call site instead of compiling them
# as functions: the warm-started DARE driver, called once per step by the exact control law. Its
# own library was optimised and compiled to machine code only to be linked into the entry point
# and optimised again; inlined, the first compile of the 8-lane exact kernel is no longer (-5 % to
# +4 % in alternating cold compiles) and its exact rate about 6 % higher (paired, docs/engine.md).
# Its callees (Newton iterate, gain, Cholesky test) stay functions, now in the lane library:
# inlining them too lengthened the compile (docs/engine.md).
INLINED = ("_dare_lanes",)
