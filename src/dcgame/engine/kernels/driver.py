"""The compiled driver loop: plant, measurement, divergence, traces, and the five component hooks.

Undecorated source, pasted by :mod:`dcgame.engine.compose` into one generated module per
combination of components, where the hook names ``observer_step``, ``detector_step``,
``control_step``, ``excitation_step`` and ``metric_step`` are bound to the components' compiled
functions (so numba compiles the driver with the components inlined, and caches it on disk). The
driver never changes when a component is added. Each step k (docs/protocol.md):

    y_k = C_θ x_k + v_k → observer_step (x̂^(i), r^(i); reads π_{k−1}, may write log 𝓛_k)
    → detector_step (π_k, log 𝓛_k)
    → control_step (x̂_k, K, u_k; sees θ_k) → excitation_step (u_k += δ_k, from π_k, log 𝓛_k,
    the x̂ bank and ξ_k) → metric_step (accumulators; sees u_k and δ_k)
    → traces → x_{k+1} = A_θ x_k + B_θ u_k + w_k

Trajectories are advanced in groups of ``LANES`` (a remainder group is padded by repeating the
last trajectory; padded lanes are computed and never written back). The per-trajectory state of
the driver (x, x̂ bank, u_{k−1}, π, the divergence step) and of each component (one float array
(N, F) and one integer array (N, G)) is gathered into lane arrays (F, LANES) at the start of a
block and scattered back at its end, so a run split into blocks equals one run bit for bit.
"""

# ruff: noqa: F821 - LANES, the lane helpers and the hooks are bound in the generated kernel module

import math

import numpy as np

__all__ = ["FUNCTIONS"]


def _gather(state, tl, lanes):
    """(F, lanes) lane copy of the rows tl of a per-trajectory state array (N, F)."""
    F = state.shape[1]
    out = np.empty((F, lanes), dtype=state.dtype)
    for q in range(lanes):
        t = tl[q]
        for f in range(F):
            out[f, q] = state[t, f]
    return out


def _scatter(local, state, g, lanes):
    """Write the real lanes of ``local`` (F, lanes) back to rows g·lanes + q of ``state`` (N, F)."""
    N = state.shape[0]
    F = state.shape[1]
    for q in range(lanes):
        t = g * lanes + q
        if t < N:
            for f in range(F):
                state[t, f] = local[f, q]


def run_block(
    k0, k1, A, B, C, schedules, schedule_index, w, v, xi, noise_index, divergence_bound,
    x_state, x_hat_state, u_state, belief_state, diverged_at,
    obs_c, obs_f, obs_i, det_c, det_f, det_i, ctl_c, ctl_f, ctl_i, exc_c, exc_f, exc_i, met_c, met_f, met_i,
    record, tr_state, tr_input, tr_estimate, tr_belief, tr_loglik, tr_gain,
):  # fmt: skip
    """Advance every trajectory through steps k0 ≤ k < k1, updating the state arrays in place.

    ``schedules`` (S, k1−k0) and the noise ``w`` (Z, k1−k0, n), ``v`` (Z, k1−k0, p) and the
    excitation stream ``xi`` (Z, k1−k0, m) — or (0, ·, m) when the excitation uses none — hold this
    block only; traces are indexed by absolute step. ``*_c`` are the components' constants
    (tuples), ``*_f`` / ``*_i`` their per-trajectory float and integer state (N, F), (N, G).
    """
    # One function for the whole block (not a per-group function): numba re-optimises a callee's
    # code inside each caller, so every level of calls lengthens the first compilation.
    for g in range((schedule_index.shape[0] + LANES - 1) // LANES):
        Lq = LANES
        N = schedule_index.shape[0]
        M = A.shape[0]
        n = A.shape[1]
        m = B.shape[2]
        p = C.shape[1]
        tl = np.empty(Lq, dtype=np.int64)
        for q in range(Lq):
            t = g * Lq + q
            tl[q] = t if t < N else N - 1
        sidx = np.empty(Lq, dtype=np.int64)
        zidx = np.empty(Lq, dtype=np.int64)
        div = np.empty(Lq, dtype=np.int64)
        x = np.empty((n, Lq))
        x_hat = np.empty((M, n, Lq))
        u = np.empty((m, Lq))
        belief = np.empty((M, Lq))
        for q in range(Lq):
            t = tl[q]
            sidx[q] = schedule_index[t]
            zidx[q] = noise_index[t]
            div[q] = diverged_at[t]
            for a in range(n):
                x[a, q] = x_state[t, a]
                for i in range(M):
                    x_hat[i, a, q] = x_hat_state[t, i, a]
            for a in range(m):
                u[a, q] = u_state[t, a]
            for i in range(M):
                belief[i, q] = belief_state[t, i]
        of = _gather(obs_f, tl, Lq)
        oi = _gather(obs_i, tl, Lq)
        df = _gather(det_f, tl, Lq)
        di = _gather(det_i, tl, Lq)
        cf = _gather(ctl_f, tl, Lq)
        ci = _gather(ctl_i, tl, Lq)
        ef = _gather(exc_f, tl, Lq)
        ei = _gather(exc_i, tl, Lq)
        mf = _gather(met_f, tl, Lq)
        mi = _gather(met_i, tl, Lq)
        mode = np.empty(Lq, dtype=np.int64)
        y = np.empty((p, Lq))
        r = np.empty((M, p, Lq))
        loglik = np.empty((M, Lq))
        est = np.empty((n, Lq))
        K = np.empty((m, n, Lq))
        x_next = np.empty((n, Lq))
        # The excitation's stream ξ_k (zero without one) and the probe δ_k it adds (zero unless written).
        with_xi = xi.shape[0] > 0
        xik = np.zeros((m, Lq))
        delta = np.zeros((m, Lq))
        ow = observer_workspace(obs_c)
        dw = detector_workspace(det_c)
        cw = control_workspace(ctl_c)
        ew = excitation_workspace(exc_c)
        mw = metric_workspace(met_c)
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
                        # Freeze a diverged trajectory at a harmless finite state.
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
            observer_step(k, y, u, x_hat, r, belief, loglik, obs_c, of, oi, ow)
            detector_step(k, r, mode, belief, loglik, det_c, df, di, dw)
            control_step(k, mode, belief, x_hat, est, u, K, ctl_c, cf, ci, cw)
            if with_xi:
                for a in range(m):
                    _st1(xik, a, _gather_row(xi, zidx, kb, a))
            excitation_step(k, belief, loglik, x_hat, xik, u, delta, exc_c, ef, ei, ew)
            metric_step(k, x, mode, belief, K, u, delta, div, met_c, mf, mi, mw)
            if record:
                for q in range(Lq):
                    t = tl[q]
                    if t == g * Lq + q:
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
                _st1(x_next, a, sv)
            for a in range(n):
                _st1(x, a, _ld1(x_next, a))
        for q in range(Lq):
            t = g * Lq + q
            if t >= N:
                continue
            diverged_at[t] = div[q]
            for a in range(n):
                x_state[t, a] = x[a, q]
                for i in range(M):
                    x_hat_state[t, i, a] = x_hat[i, a, q]
            for a in range(m):
                u_state[t, a] = u[a, q]
            for i in range(M):
                belief_state[t, i] = belief[i, q]
        _scatter(of, obs_f, g, Lq)
        _scatter(oi, obs_i, g, Lq)
        _scatter(df, det_f, g, Lq)
        _scatter(di, det_i, g, Lq)
        _scatter(cf, ctl_f, g, Lq)
        _scatter(ci, ctl_i, g, Lq)
        _scatter(ef, exc_f, g, Lq)
        _scatter(ei, exc_i, g, Lq)
        _scatter(mf, met_f, g, Lq)
        _scatter(mi, met_i, g, Lq)


# The functions the composer pastes into every kernel module; the last is the entry point.
FUNCTIONS = (_gather, _scatter, run_block)

# What run_block binds before its time loop over k: the components' constants and workspace
# tuples, and their 2-D lane state arrays (F, L). The composer moves the statements of the loop
# that only unpack those tuples, take rows of those arrays as views or read shapes in front of
# the loop (engine.inline.hoist_block_invariants): numba then takes each tuple element, and its
# reference count, once per block instead of at every step.
TIME_LOOP = "k"
BLOCK_TUPLES = ("obs_c", "det_c", "ctl_c", "exc_c", "met_c", "ow", "dw", "cw", "ew", "mw")
BLOCK_STATES = ("of", "oi", "df", "di", "cf", "ci", "ef", "ei", "mf", "mi")
