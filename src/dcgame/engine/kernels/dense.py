"""Scalar small-matrix algebra of the compiled step, shared by every kernel layout.

Dense LU with partial pivoting, the LQR gain K = (R + BᵀPB)⁻¹BᵀPA, one Newton–Kleinman iterate of
the DARE (paper eq. riccati_eq) on the n(n+1)/2 unknowns of the symmetric Stein solution, and the
structure-preserving doubling algorithm (SDA, Chu–Fan–Lin–Wang 2004) that solves the DARE from
scratch. The lane kernels (:mod:`dcgame.engine.kernels.lane_algebra`) use these per lane for the
doubling fallback, so a lane computes exactly what a one-trajectory solve computes.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

__all__ = ["FLOPS_PER_NEWTON_ITERATION", "flops_per_step", "numba_threads", "upper_triangle"]

# Relative change of P below which a Newton–Kleinman iterate is accepted. With quadratic
# convergence the error left after such a step is of order (1e-11)², far below rounding.
NEWTON_RTOL = 1e-11
NEWTON_MAX_ITER = 12
# The warm start's predictor P_{k−1} + s·(P_{k−1} − P_{k−2}) extrapolates along the last belief
# step u = π_{k−1} − π_{k−2} by s = ⟨π_k − π_{k−1}, u⟩ / ⟨u, u⟩, and only while |s| is at most
# this: a longer extrapolation of a finite difference taken over a tiny step (rounding-level
# noise in P_{k−1} − P_{k−2}) would start Newton further from P(π_k) than P_{k−1} is. Chosen by
# replaying recorded beliefs (docs/engine.md): unbounded, the paper plant needed 1.12 iterations
# per step and twice the doubling fallbacks; bounded at 1, 2, 4, 10: 1.02, 0.98, 0.97, 0.95.
PREDICT_MAX_RATIO = 10.0
SDA_RTOL = 1e-15
SDA_MAX_ITER = 80


@njit(cache=True, inline="always")
def _lu_solve(a, b, n, nrhs):
    """Solve a x = b in place (a: (n,n) overwritten by LU, b: (n,nrhs) by x). False if singular."""
    for col in range(n):
        piv = col
        big = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > big:
                big = abs(a[r, col])
                piv = r
        if big == 0.0 or not np.isfinite(big):
            return False
        if piv != col:
            for c in range(n):
                tmp = a[col, c]
                a[col, c] = a[piv, c]
                a[piv, c] = tmp
            for c in range(nrhs):
                tmp = b[col, c]
                b[col, c] = b[piv, c]
                b[piv, c] = tmp
        inv = 1.0 / a[col, col]
        for r in range(col + 1, n):
            f = a[r, col] * inv
            if f != 0.0:
                for c in range(col + 1, n):
                    a[r, c] -= f * a[col, c]
                for c in range(nrhs):
                    b[r, c] -= f * b[col, c]
    for c in range(nrhs):
        for r in range(n - 1, -1, -1):
            s = b[r, c]
            for k in range(r + 1, n):
                s -= a[r, k] * b[k, c]
            b[r, c] = s / a[r, r]
    return True


@njit(cache=True)
def _gain(A, B, R, P, K, work_mm, work_mn, BtP):
    """K = (R + BᵀPB)⁻¹BᵀPA into K (m, n). False if R + BᵀPB is singular."""
    n = A.shape[0]
    m = B.shape[1]
    for a in range(m):
        for j in range(n):
            s = 0.0
            for i in range(n):
                s += B[i, a] * P[i, j]
            BtP[a, j] = s
    for a in range(m):
        for b in range(m):
            s = R[a, b]
            for i in range(n):
                s += BtP[a, i] * B[i, b]
            work_mm[a, b] = s
        for j in range(n):
            s = 0.0
            for i in range(n):
                s += BtP[a, i] * A[i, j]
            work_mn[a, j] = s
    ok = _lu_solve(work_mm, work_mn, m, n)
    for a in range(m):
        for j in range(n):
            K[a, j] = work_mn[a, j]
    return ok


@njit(cache=True)
def _newton_step(A, B, Q, R, P, P_new, K, Acl, S, stein, rhs, iu, ju, work_mm, work_mn, BtP):
    """One Newton–Kleinman iterate P_new from P. Returns the relative change, or -1 on failure."""
    n = A.shape[0]
    m = B.shape[1]
    if not _gain(A, B, R, P, K, work_mm, work_mn, BtP):
        return -1.0
    for i in range(n):
        for j in range(n):
            s = A[i, j]
            for a in range(m):
                s -= B[i, a] * K[a, j]
            Acl[i, j] = s
    # S = Q + KᵀRK
    for i in range(n):
        for j in range(n):
            s = Q[i, j]
            for a in range(m):
                t = 0.0
                for b in range(m):
                    t += R[a, b] * K[b, j]
                s += K[a, i] * t
            S[i, j] = s
    # Stein equation on the upper triangle: X_ij − Σ_kl Acl_ki X_kl Acl_lj = S_ij.
    nu = iu.shape[0]
    for e in range(nu):
        i = iu[e]
        j = ju[e]
        for f in range(nu):
            k = iu[f]
            l = ju[f]
            c = Acl[k, i] * Acl[l, j]
            if k != l:
                c += Acl[l, i] * Acl[k, j]
            stein[e, f] = -c
        stein[e, e] += 1.0
        rhs[e, 0] = S[i, j]
    if not _lu_solve(stein, rhs, nu, 1):
        return -1.0
    change = 0.0
    norm = 0.0
    for e in range(nu):
        i = iu[e]
        j = ju[e]
        x = rhs[e, 0]
        P_new[i, j] = x
        P_new[j, i] = x
        d = x - P[i, j]
        weight = 1.0 if i == j else 2.0
        change += weight * d * d
        norm += weight * x * x
    if not np.isfinite(norm):
        return -1.0
    return math.sqrt(change / norm) if norm > 0.0 else math.sqrt(change)


@njit(cache=True)
def _sda(A, B, Q, R, P):
    """Structure-preserving doubling for the DARE from scratch into P. False if no convergence."""
    n = A.shape[0]
    m = B.shape[1]
    Ak = A.copy()
    Hk = Q.copy()
    # G = B R⁻¹ Bᵀ
    Rl = R.copy()
    Bt = np.empty((m, n))
    for a in range(m):
        for i in range(n):
            Bt[a, i] = B[i, a]
    if not _lu_solve(Rl, Bt, m, n):
        return False
    Gk = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for a in range(m):
                s += B[i, a] * Bt[a, j]
            Gk[i, j] = s
    Wm = np.empty((n, n))
    sol = np.empty((n, 2 * n))
    An = np.empty((n, n))
    Gn = np.empty((n, n))
    Hn = np.empty((n, n))
    for _ in range(SDA_MAX_ITER):
        for i in range(n):
            for j in range(n):
                s = 1.0 if i == j else 0.0
                for k in range(n):
                    s += Gk[i, k] * Hk[k, j]
                Wm[i, j] = s
                sol[i, j] = Ak[i, j]
                sol[i, n + j] = Gk[i, j]
        if not _lu_solve(Wm, sol, n, 2 * n):
            return False
        for i in range(n):
            for j in range(n):
                s = 0.0
                for k in range(n):
                    s += Ak[i, k] * sol[k, j]
                An[i, j] = s
        # G + A (W⁻¹G) Aᵀ and H + Aᵀ H (W⁻¹A)
        for i in range(n):
            for j in range(n):
                g = Gk[i, j]
                h = Hk[i, j]
                for k in range(n):
                    t = 0.0
                    u = 0.0
                    for l in range(n):
                        t += sol[k, n + l] * Ak[j, l]
                        u += Hk[k, l] * sol[l, j]
                    g += Ak[i, k] * t
                    h += Ak[k, i] * u
                Gn[i, j] = g
                Hn[i, j] = h
        change = 0.0
        norm = 0.0
        for i in range(n):
            for j in range(n):
                gs = 0.5 * (Gn[i, j] + Gn[j, i])
                hs = 0.5 * (Hn[i, j] + Hn[j, i])
                d = hs - Hk[i, j]
                change += d * d
                norm += hs * hs
                Gk[i, j] = gs
                P[i, j] = hs
        for i in range(n):
            for j in range(n):
                Hk[i, j] = P[i, j]
                Ak[i, j] = An[i, j]
        if not np.isfinite(norm):
            return False
        if change <= SDA_RTOL * SDA_RTOL * norm:
            return True
    return False


@njit(cache=True)
def upper_triangle(n):
    """Row and column indices (i, j), i ≤ j, of the n(n+1)/2 unknowns of a symmetric n×n matrix."""
    nu = n * (n + 1) // 2
    iu = np.empty(nu, dtype=np.int64)
    ju = np.empty(nu, dtype=np.int64)
    e = 0
    for i in range(n):
        for j in range(i, n):
            iu[e] = i
            ju[e] = j
            e += 1
    return iu, ju


# What the lanes DARE reports when even the doubling fails (no stabilising solution found).
DARE_FAILED = -(10**6)


# Floating-point operations of one Newton–Kleinman iteration for sizes (n, m), counting a
# multiply-add as two flops: gain (BᵀP, BᵀPB, BᵀPA, m×m solve), A_cl, S, the Stein system on
# n(n+1)/2 unknowns (assembly and LU solve), and the change norm.
def FLOPS_PER_NEWTON_ITERATION(n: int, m: int) -> int:  # noqa: N802 - a named constant-like formula
    nu = n * (n + 1) // 2
    gain = 2 * n * n * m + 2 * n * m * m + 2 * n * n * m + (2 * m**3) // 3 + 2 * m * m * n
    acl = 2 * n * n * m
    s_term = 2 * n * n * m + 2 * n * m * m
    stein = 3 * nu * nu + (2 * nu**3) // 3 + 2 * nu * nu
    return gain + acl + s_term + stein + 3 * nu


def flops_per_step(n: int, m: int, p: int, n_modes: int, newton_iterations: float) -> float:
    """Estimated flops of one trajectory-step of the kernel with the given mean Newton count.

    Observer bank (per mode: A x̂, B u, C x̂⁻, L r, whitening), belief update, averaging of
    (A, B, Q), the DARE (Newton iterations), the final gain, the estimate and control, the
    metrics and the plant update.
    """
    M = n_modes
    observers = M * (2 * n * n + 2 * n * m + 2 * p * n + 2 * n * p + 2 * p * p + 3 * p)
    belief = 8 * M
    averaging = M * (4 * n * n + 2 * n * m)
    gain = 2 * n * n * m + 2 * n * m * m + 2 * n * n * m + (2 * m**3) // 3 + 2 * m * m * n
    control = 2 * M * n + 2 * m * n
    record = 2 * n + 2 * m * n + 4 * M
    plant = 2 * p * n + 2 * n * n + 2 * n * m
    return float(
        observers + belief + averaging + gain + control + record + plant
        + newton_iterations * FLOPS_PER_NEWTON_ITERATION(n, m)
    )  # fmt: skip


def numba_threads() -> int:
    """Threads the engine runs the kernels on (numba's thread count; the kernels release the GIL)."""
    return int(numba.get_num_threads())
