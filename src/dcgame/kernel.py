"""Compiled (numba) step kernel of the engine: the same maths as the numpy path, per trajectory.

The numpy path in :mod:`dcgame.engine` is the readable reference; this kernel runs the identical
protocol (DESIGN §2) one trajectory at a time with scalar small-matrix code, exploiting what the
problem gives:

- the observer gains L_{i,k} are data-independent and precomputed (:mod:`dcgame.observers`);
- K_true depends only on (mode, R) and is precomputed;
- the belief changes little from one step to the next, so the DARE of step k is solved by
  Newton–Kleinman iteration warm-started from P_{k-1} (usually one or two iterations to machine
  precision). Each iteration solves the Stein equation A_clᵀXA_cl − X + S = 0 on the n(n+1)/2
  unknowns of the symmetric X. The result is accepted only if the iteration converged and P is
  positive definite (the stabilising solution is the unique one when Q̄ ≻ 0); otherwise the step
  falls back to structure-preserving doubling from scratch, which needs no initial gain.

Results equal the numpy path to rounding (tests check 1e-10 relative) and do not depend on
how trajectories are grouped into batches.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

__all__ = ["run_block", "FLOPS_PER_NEWTON_ITERATION", "flops_per_step"]

# Relative change of P below which a Newton–Kleinman iterate is accepted. With quadratic
# convergence the error left after such a step is of order (1e-11)², far below rounding.
NEWTON_RTOL = 1e-11
NEWTON_MAX_ITER = 12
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
def _is_positive_definite(P, chol):
    n = P.shape[0]
    for j in range(n):
        s = P[j, j]
        for k in range(j):
            s -= chol[j, k] * chol[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        chol[j, j] = d
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= chol[i, k] * chol[j, k]
            chol[i, j] = t / d
    return True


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
def _solve_dare_warm(A, B, Q, R, P, have_warm, scratch_P, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP, chol):
    """DARE into P (in place): Newton–Kleinman from P if ``have_warm``, else/otherwise SDA.

    Returns the number of Newton iterations used, or a negative count when SDA was needed.
    """
    n = A.shape[0]
    if have_warm:
        for it in range(NEWTON_MAX_ITER):
            change = _newton_step(A, B, Q, R, P, scratch_P, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP)
            if change < 0.0:
                break
            for i in range(n):
                for j in range(n):
                    P[i, j] = scratch_P[i, j]
            if change <= NEWTON_RTOL:
                if _is_positive_definite(P, chol):
                    return it + 1
                break
    if not _sda(A, B, Q, R, P):
        return DARE_FAILED
    # One Newton polish from the doubling result, as the numpy path does.
    change = _newton_step(A, B, Q, R, P, scratch_P, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP)
    if change >= 0.0:
        for i in range(n):
            for j in range(n):
                P[i, j] = scratch_P[i, j]
    return -1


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


# Integer state per trajectory carried between time blocks (columns of ``state_int``).
PREV_MODE, N_SWITCHES, DETECTED, SEGMENT_START, DIVERGED_AT, HAVE_WARM, DARE_FAILED_AT = range(7)
STATE_INT_COLUMNS = 7
# What _solve_dare_warm returns when even the doubling fails (no stabilising solution found).
DARE_FAILED = -(10**6)


@njit(cache=True, nogil=True)
def run_block(
    k0, k1,
    A, B, C, Qm, gains, whitener, log_norm,
    schedules, schedule_index, w, v, noise_index, R, beta, K_true,
    floor, threshold, transition, use_transition, divergence_bound,
    x_state, x_hat_state, u_state, belief_state, P_state, state_int,
    J_total, E_pi, E_K, switch_times, switch_from, switch_to, delays, dare_stats,
    record, tr_state, tr_input, tr_estimate, tr_belief, tr_loglik, tr_gain,
    use_table, table_K, table_index,
):  # fmt: skip
    """Advance every trajectory through steps k0 ≤ k < k1, updating the state arrays in place.

    ``schedules`` (S, k1−k0) and the noise ``w`` (Z, k1−k0, n), ``v`` (Z, k1−k0, p) hold this
    block only; observer ``gains`` and the traces are indexed by absolute step. The state
    arrays (x, x̂ bank, u_{k−1}, π, warm-start P, and the integer tracker ``state_int`` with the
    columns named above) carry everything between blocks, so a run split into blocks equals
    one run. Accumulators (J_total, E_π, E_K, delays, ``dare_stats`` = Newton iterations and
    doubling fallbacks) are added to. With ``use_table`` (two modes only) K(π) is read from the
    piecewise-Chebyshev coefficients ``table_K`` (U, J, d+1, m, n), row ``table_index[t]``,
    instead of solving the DARE.
    """
    N = beta.shape[0]
    M = A.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    p = C.shape[1]
    Tc = gains.shape[0]
    max_sw = switch_times.shape[1]
    nu = n * (n + 1) // 2
    iu, ju = upper_triangle(n)
    for t in range(N):
        sidx = schedule_index[t]
        zidx = noise_index[t]
        b_t = beta[t]
        Rt = R[t]
        x = x_state[t]
        x_hat = x_hat_state[t]
        u = u_state[t]
        belief = belief_state[t]
        P = P_state[t]
        x_pred = np.empty(n)
        y = np.empty(p)
        r = np.empty(p)
        loglik = np.empty(M)
        logw = np.empty(M)
        prior = np.empty(M)
        A_bar = np.empty((n, n))
        B_bar = np.empty((n, m))
        Q_bar = np.empty((n, n))
        scratch_P = np.empty((n, n))
        K = np.empty((m, n))
        Kn = np.empty((m, n))
        Acl = np.empty((n, n))
        S = np.empty((n, n))
        stein = np.empty((nu, nu))
        rhs = np.empty((nu, 1))
        wmm = np.empty((m, m))
        wmn = np.empty((m, n))
        BtP = np.empty((m, n))
        chol = np.zeros((n, n))
        est = np.empty(n)
        J = J_total[t]
        epi = E_pi[t]
        ek = E_K[t]
        prev_mode = state_int[t, PREV_MODE]
        nsw = state_int[t, N_SWITCHES]
        detected = state_int[t, DETECTED] != 0
        seg_start = state_int[t, SEGMENT_START]
        div = state_int[t, DIVERGED_AT]
        dare_failed_at = state_int[t, DARE_FAILED_AT]
        have_warm = state_int[t, HAVE_WARM] != 0
        newton_total = 0
        sda_total = 0
        for k in range(k0, k1):
            kb = k - k0
            mode = schedules[sidx, kb]
            if div < 0:
                nx = 0.0
                for i in range(n):
                    nx += x[i] * x[i]
                if not math.sqrt(nx) <= divergence_bound:
                    # Freeze a diverged trajectory at a harmless finite state.
                    div = k
                    for i in range(n):
                        x[i] = 0.0
                    for i in range(M):
                        for j in range(n):
                            x_hat[i, j] = 0.0
                    for a in range(m):
                        u[a] = 0.0
            # y_k = C_θ x_k + v_k
            for a in range(p):
                s = v[zidx, kb, a]
                for j in range(n):
                    s += C[mode, a, j] * x[j]
                y[a] = s
            # observer bank and log-likelihoods
            kg = k if k < Tc else Tc - 1
            for i in range(M):
                for a in range(n):
                    s = 0.0
                    for j in range(n):
                        s += A[i, a, j] * x_hat[i, j]
                    s2 = 0.0
                    for j in range(m):
                        s2 += B[i, a, j] * u[j]
                    x_pred[a] = s + s2
                for a in range(p):
                    s = 0.0
                    for j in range(n):
                        s += C[i, a, j] * x_pred[j]
                    r[a] = y[a] - s
                for a in range(n):
                    s = 0.0
                    for j in range(p):
                        s += gains[kg, i, a, j] * r[j]
                    x_hat[i, a] = x_pred[a] + s
                q = 0.0
                for a in range(p):
                    s = 0.0
                    for j in range(p):
                        s += whitener[i, a, j] * r[j]
                    q += s * s
                loglik[i] = log_norm[i] - 0.5 * q
            # tempered, floored update in log space (optionally after an IMM prediction)
            for i in range(M):
                if use_transition:
                    s = 0.0
                    for j in range(M):
                        s += belief[j] * transition[j, i]
                    prior[i] = s
                else:
                    prior[i] = belief[i]
            biggest = -np.inf
            for i in range(M):
                logw[i] = np.log(max(prior[i], floor)) + b_t * loglik[i]
                if logw[i] > biggest:
                    biggest = logw[i]
            total = 0.0
            for i in range(M):
                belief[i] = np.exp(logw[i] - biggest)
                total += belief[i]
            total2 = 0.0
            for i in range(M):
                belief[i] = max(belief[i] / total, floor)
                total2 += belief[i]
            for i in range(M):
                belief[i] /= total2
            if use_table:
                _table_gain(table_K[table_index[t]], belief[0], K)
            else:
                # belief-averaged model (Ā, B̄, Q̄), DARE warm-started from P_{k-1}, gain K(π)
                for a in range(n):
                    for j in range(n):
                        sa = 0.0
                        sq = 0.0
                        for i in range(M):
                            sa += belief[i] * A[i, a, j]
                            sq += belief[i] * Qm[i, a, j]
                        A_bar[a, j] = sa
                        Q_bar[a, j] = sq
                    for j in range(m):
                        sb = 0.0
                        for i in range(M):
                            sb += belief[i] * B[i, a, j]
                        B_bar[a, j] = sb
                used = _solve_dare_warm(
                    A_bar, B_bar, Q_bar, Rt, P, have_warm, scratch_P, Kn, Acl, S, stein, rhs, iu, ju,
                    wmm, wmn, BtP, chol,
                )  # fmt: skip
                if used > 0:
                    newton_total += used
                else:
                    sda_total += 1
                    if used == DARE_FAILED and dare_failed_at < 0:
                        dare_failed_at = k
                have_warm = True
                _gain(A_bar, B_bar, Rt, P, K, wmm, wmn, BtP)
            for a in range(n):
                s = 0.0
                for i in range(M):
                    s += belief[i] * x_hat[i, a]
                est[a] = s
            for a in range(m):
                s = 0.0
                for j in range(n):
                    s += K[a, j] * est[j]
                u[a] = -s
            # record ‖x_k‖², the belief error, ‖K − K_true(θ_k)‖_F and detection delays
            if div < 0:
                J += _sq_norm(x)
            if M == 2:
                epi += abs(belief[0] - (1.0 if mode == 0 else 0.0))
            else:
                s = 0.0
                for i in range(M):
                    s += abs(belief[i] - (1.0 if mode == i else 0.0))
                epi += 0.5 * s
            s = 0.0
            for a in range(m):
                for j in range(n):
                    d = K[a, j] - K_true[t, mode, a, j]
                    s += d * d
            ek += math.sqrt(s)
            if prev_mode >= 0 and mode != prev_mode:
                if nsw < max_sw:
                    switch_times[t, nsw] = k
                    switch_from[t, nsw] = prev_mode
                    switch_to[t, nsw] = mode
                nsw += 1
                detected = False
                seg_start = k
            prev_mode = mode
            if not detected and belief[mode] >= threshold:
                if nsw - 1 < max_sw:
                    delays[t, nsw - 1] = k - seg_start
                detected = True
            if record:
                for a in range(n):
                    tr_state[t, k, a] = x[a]
                    tr_estimate[t, k, a] = est[a]
                for a in range(m):
                    tr_input[t, k, a] = u[a]
                    for j in range(n):
                        tr_gain[t, k, a, j] = K[a, j]
                for i in range(M):
                    tr_belief[t, k, i] = belief[i]
                    tr_loglik[t, k, i] = loglik[i]
            # x_{k+1} = A_θ x_k + B_θ u_k + w_k
            for a in range(n):
                s = w[zidx, kb, a]
                for j in range(n):
                    s += A[mode, a, j] * x[j]
                for j in range(m):
                    s += B[mode, a, j] * u[j]
                x_pred[a] = s
            for a in range(n):
                x[a] = x_pred[a]
        J_total[t] = J
        E_pi[t] = epi
        E_K[t] = ek
        state_int[t, PREV_MODE] = prev_mode
        state_int[t, N_SWITCHES] = nsw
        state_int[t, DETECTED] = 1 if detected else 0
        state_int[t, SEGMENT_START] = seg_start
        state_int[t, DIVERGED_AT] = div
        state_int[t, DARE_FAILED_AT] = dare_failed_at
        state_int[t, HAVE_WARM] = 1 if have_warm else 0
        dare_stats[t, 0] += newton_total
        dare_stats[t, 1] += sda_total


@njit(cache=True)
def _table_gain(coeffs, pi0, K):
    """K(π) from piecewise-Chebyshev coefficients (J, d+1, m, n) at π_0 by Clenshaw's rule."""
    J = coeffs.shape[0]
    d1 = coeffs.shape[1]
    m = coeffs.shape[2]
    n = coeffs.shape[3]
    x = min(max(pi0, 0.0), 1.0) * J
    j = min(int(x), J - 1)
    tt = 2.0 * (x - j) - 1.0
    for a in range(m):
        for c in range(n):
            b1 = 0.0
            b2 = 0.0
            for q in range(d1 - 1, 0, -1):
                tmp = 2.0 * tt * b1 - b2 + coeffs[j, q, a, c]
                b2 = b1
                b1 = tmp
            K[a, c] = tt * b1 - b2 + coeffs[j, 0, a, c]


@njit(cache=True, inline="always")
def _sq_norm(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i] * x[i]
    return s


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
