"""A MAP-mode LQR control law, as a dcgame plug-in (docs/extending.md)."""

import dataclasses
from typing import ClassVar

import numpy as np

from dcgame.components.kinds import ControlLaw, Setup
from dcgame.controller import true_mode_gains


def map_lqr_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def map_lqr_step(k, mode, belief, x_hat, est, u, K, const, fs, is_, ws):
    """Compiled: i = argmax π_k; x̂ = x̂^(i), K = K_i (the row of fs), u = −K x̂, lane by lane."""
    M = belief.shape[0]
    m = K.shape[0]
    n = K.shape[1]
    for q in range(belief.shape[1]):
        i = 0
        for j in range(1, M):
            if belief[j, q] > belief[i, q]:
                i = j
        for a in range(n):
            est[a, q] = x_hat[i, a, q]
        for b in range(m):
            acc = 0.0
            for a in range(n):
                K[b, a, q] = fs[(i * m + b) * n + a, q]
                acc += K[b, a, q] * est[a, q]
            u[b, q] = -acc


@dataclasses.dataclass(frozen=True)
class MapLQR(ControlLaw):
    """u_k = −K_i x̂^(i)_k for the most probable mode i = argmax π_k (K_i: mode i's own LQR gain)."""

    name: ClassVar[str] = "map_lqr"
    compiled_step = map_lqr_step
    compiled_workspace = map_lqr_workspace

    def setup(self, model, run):
        gains = true_mode_gains(model, run.R)  # (N, M, m, n), one DARE per mode and distinct R
        return Setup(fstate=gains.reshape(run.n_trajectories, -1))

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        N, M = belief.shape
        gains = state["fstate"].reshape(N, M, -1, x_hat.shape[2])
        rows, i = np.arange(N), np.argmax(belief, axis=1)
        estimate, K = x_hat[rows, i], gains[rows, i]
        u = -np.einsum("nba,na->nb", K, estimate)
        return estimate, u, K, state
