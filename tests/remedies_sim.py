"""A per-step closed-loop simulation with the remedies, in numpy, kept in tests/ as an oracle.

It composes the library's observer bank, likelihood and detector with the remedies' pure
functions, one time step at a time (batched over trajectories), in the step order of docs/protocol.md:
y_k → observers (with u_{k−1}) → belief → control u_k (+ probe δ_k) → record → x_{k+1}. It is the
validation study the pluggable step will replace; nothing in src/ imports it.

Controllers (``control``):

- ``belief_lqr``: the paper's u = −K(π_k)x̂_k, x̂_k = Σ_i π_k(i)x̂^(i)_k.
- ``mjls_oracle``: u = −K_{θ_k} x̂^(θ_k)_k, the MJLS gain and the filter of the true mode.
- ``mjls_map``: u = −K_{θ̂_k} x̂^(θ̂_k)_k with the MAP mode θ̂_k = argmax π_k.
- ``mjls_belief``: u = −Σ_i π_k(i) K_i x̂_k.
- ``robust``: u = −K_rob x̂_k.

Remedies (``remedy``): a :class:`Dither`, :class:`BeliefProbing` or :class:`ActiveDesign`, added
to the controller's input.
"""

from __future__ import annotations

import numpy as np

from dcgame.controller import belief_gain
from dcgame.detector import (
    DetectorConfig,
    GaussianLikelihood,
    initial_belief,
    predict_belief,
    tempered_update,
)
from dcgame.noise import noise_for_seeds
from dcgame.observers import gain_at, kalman_gain_sequence, observer_step
from dcgame.remedies import (
    ActiveDesign,
    BeliefProbing,
    Dither,
    belief_weighted_input,
    dither_for_seeds,
    excite,
    map_mode,
    mjls_gains,
    mode_estimate,
    mode_input,
    robust_gains,
)

CONTROLS = ("belief_lqr", "mjls_oracle", "mjls_map", "mjls_belief", "robust")


def simulate_closed_loop(
    model,
    seeds,
    modes,
    r_s,
    *,
    control="belief_lqr",
    transition=None,
    remedy=None,
    beta=1.0,
    detector=None,
    robust_method="minimax",
):
    """Simulate one trajectory per seed (noise of docs/protocol.md, dither of the remedies' stream).

    Parameters
    ----------
    model : SwitchedLinearModel
    seeds : sequence of int, length N
    modes : array (N, T) of int
        θ_k per trajectory.
    r_s : float
        R = r_s I.
    control : str
        One of :data:`CONTROLS`.
    transition : array (M, M)
        Π for the MJLS gains (``mjls_*``).
    remedy : Dither | BeliefProbing | ActiveDesign | None

    Returns
    -------
    dict with ``state`` (N,T,n), ``input`` (N,T,m), ``probe`` (N,T,m), ``mode`` (N,T),
    ``belief`` (N,T,M).
    """
    detector = detector or DetectorConfig()
    modes = np.asarray(modes, dtype=np.int64)
    N, T = modes.shape
    M, n, m = model.n_modes, model.n_states, model.n_inputs
    A, B, C = model.A, model.B, model.C
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    xi = dither_for_seeds(seeds, T, m)
    L = kalman_gain_sequence(model, T, converged_rtol=1e-15)
    likelihood = GaussianLikelihood(model.likelihood_cov)
    R = np.broadcast_to(r_s * np.eye(m), (N, m, m))
    if control.startswith("mjls"):
        gains = mjls_gains(model, transition, R)
    elif control == "robust":
        gains = robust_gains(model, R, method=robust_method)
    x = np.broadcast_to(model.x0, (N, n)).copy()
    x_bank = np.zeros((N, M, n))
    u = np.zeros((N, m))
    belief = initial_belief(modes[:, 0], M, detector)
    betas = np.full(N, float(beta))
    probe_state = remedy.initial_state(N, M) if isinstance(remedy, BeliefProbing) else None
    out = {
        "state": np.empty((N, T, n)),
        "input": np.empty((N, T, m)),
        "probe": np.zeros((N, T, m)),
        "mode": modes,
        "belief": np.empty((N, T, M)),
    }
    for k in range(T):
        theta = modes[:, k]
        y = np.einsum("npa,na->np", C[theta], x) + v[:, k]
        x_bank, innovation = observer_step(x_bank, u, y, A, B, C, gain_at(L, k))
        loglik = likelihood(innovation)
        belief = tempered_update(predict_belief(belief, detector.transition), loglik, betas, detector.floor)
        x_hat = np.einsum("ni,nia->na", belief, x_bank)
        if control == "belief_lqr":
            K, _ = belief_gain(belief, model, R)
            u0 = -np.einsum("nab,nb->na", K, x_hat)
        elif control == "mjls_oracle":
            u0 = mode_input(gains, mode_estimate(x_bank, theta), theta)
        elif control == "mjls_map":
            guess = map_mode(belief)
            u0 = mode_input(gains, mode_estimate(x_bank, guess), guess)
        elif control == "mjls_belief":
            u0 = belief_weighted_input(gains, x_hat, belief)
        elif control == "robust":
            u0 = -np.einsum("nab,nb->na", gains, x_hat)
        else:
            raise ValueError(control)
        if remedy is None:
            u, delta = u0, 0.0
        elif isinstance(remedy, Dither):
            u, delta = remedy.input(u0, xi[:, k]), remedy.sigma * xi[:, k]
        elif isinstance(remedy, BeliefProbing):
            sigma, probe_state = remedy.sigma(belief, loglik, probe_state)
            u, delta = excite(u0, sigma, xi[:, k]), sigma[:, None] * xi[:, k]
        elif isinstance(remedy, ActiveDesign):
            u, delta = remedy.input(x_bank, belief, u0, model, R)
        else:
            raise ValueError(remedy)
        out["probe"][:, k] = delta
        out["state"][:, k] = x
        out["input"][:, k] = u
        out["belief"][:, k] = belief
        x = np.einsum("nab,nb->na", A[theta], x) + np.einsum("nab,nb->na", B[theta], u) + w[:, k]
    return out
