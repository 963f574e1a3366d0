"""A plain per-step loop of docs/protocol.md, one trajectory at a time, kept only as a test oracle.

It shares no code with the engine: it uses scipy's DARE solver at every step, a Kalman filter
written out in full, and Python scalars where it can.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def dlqr(A, B, Q, R):
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), P


def simulate_one(model, modes, r_s, beta, seed, *, floor=1e-12, threshold=0.99, initial_weight=0.6):
    """Return dict(J_total, E_pi, E_K, delays, switch_times, belief, states, inputs) for one trajectory."""
    A, B, C, W, V = model.A, model.B, model.C, model.W, model.V
    M, n = A.shape[0], A.shape[1]
    m, p = B.shape[2], C.shape[1]
    T = len(modes)
    g = np.random.default_rng(seed)
    w = g.multivariate_normal(np.zeros(n), W, size=T)
    v = g.multivariate_normal(np.zeros(p), V, size=T)
    R = r_s * np.eye(m)
    K_true = [dlqr(A[i], B[i], model.Q[i], R)[0] for i in range(M)]

    x = model.x0.copy()
    xh = [np.zeros(n) for _ in range(M)]
    Pc = [np.eye(n) for _ in range(M)]
    u = np.zeros(m)
    pi = np.full(M, 1.0 / M)
    pi[modes[0]] = initial_weight
    pi = pi / pi.sum()
    J = Epi = EK = 0.0
    beliefs, states, inputs = [], [], []
    for k in range(T):
        th = modes[k]
        y = C[th] @ x + v[k]
        logl = np.zeros(M)
        for i in range(M):
            xp = A[i] @ xh[i] + B[i] @ u
            Pp = A[i] @ Pc[i] @ A[i].T + W
            Pp = 0.5 * (Pp + Pp.T)
            r = y - C[i] @ xp
            S = C[i] @ Pp @ C[i].T + V
            L = Pp @ C[i].T @ np.linalg.inv(S)
            xh[i] = xp + L @ r
            IKC = np.eye(n) - L @ C[i]
            Pn = IKC @ Pp @ IKC.T + L @ V @ L.T
            Pc[i] = 0.5 * (Pn + Pn.T)
            Sig = model.likelihood_cov[i]
            logl[i] = -0.5 * (
                p * np.log(2 * np.pi) + np.log(np.linalg.det(Sig)) + r @ np.linalg.solve(Sig, r)
            )
        lw = np.log(np.maximum(pi, floor)) + beta * logl
        lw -= lw.max()
        pi = np.exp(lw) / np.exp(lw).sum()
        pi = np.maximum(pi, floor)
        pi = pi / pi.sum()
        Ab = sum(pi[i] * A[i] for i in range(M))
        Bb = sum(pi[i] * B[i] for i in range(M))
        Qb = sum(pi[i] * model.Q[i] for i in range(M))
        K, _ = dlqr(Ab, Bb, Qb, R)
        xhat = sum(pi[i] * xh[i] for i in range(M))
        u = -K @ xhat
        J += float(x @ x)
        Epi += abs(pi[0] - (1.0 if th == 0 else 0.0)) if M == 2 else 0.5 * np.abs(pi - np.eye(M)[th]).sum()
        EK += float(np.linalg.norm(K - K_true[th]))
        beliefs.append(pi.copy())
        states.append(x.copy())
        inputs.append(u.copy())
        x = A[th] @ x + B[th] @ u + w[k]

    beliefs = np.array(beliefs)
    switch_times, delays = [], []
    ks = [k for k in range(1, T) if modes[k] != modes[k - 1]]
    for j, k_s in enumerate(ks):
        end = ks[j + 1] if j + 1 < len(ks) else T
        delay = np.nan
        for k in range(k_s, end):
            if beliefs[k, modes[k]] >= threshold:
                delay = k - k_s
                break
        switch_times.append(k_s)
        delays.append(delay)
    return {
        "J_total": J,
        "E_pi": Epi,
        "E_K": EK,
        "delays": np.array(delays),
        "switch_times": np.array(switch_times, dtype=int),
        "belief": beliefs,
        "states": np.array(states),
        "inputs": np.array(inputs),
    }
