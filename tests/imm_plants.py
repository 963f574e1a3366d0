"""A random two-mode plant shared by the IMM tests (open loop and closed loop)."""

from __future__ import annotations

import numpy as np

from dcgame.model import SwitchedLinearModel


def random_two_mode(rng: np.random.Generator, *, mode1_weight: float = 1.0) -> SwitchedLinearModel:
    """n = 3, m = 1, p = 2, both modes stable (spectral radius 0.95); Q₁ = ``mode1_weight``·I."""
    n, m, p = 3, 1, 2
    A = rng.standard_normal((2, n, n))
    A /= np.max(np.abs(np.linalg.eigvals(A)), axis=-1)[:, None, None] / 0.95
    G = rng.standard_normal((n, n))
    H = rng.standard_normal((p, p))
    return SwitchedLinearModel(
        A=A, B=rng.standard_normal((2, n, m)), C=rng.standard_normal((2, p, n)),
        W=0.05 * G @ G.T + 0.01 * np.eye(n), V=0.1 * H @ H.T + 0.05 * np.eye(p),
        likelihood_cov=np.stack([np.eye(p)] * 2), Q=np.stack([np.eye(n), mode1_weight * np.eye(n)]),
        x0=np.ones(n),
    )  # fmt: skip
