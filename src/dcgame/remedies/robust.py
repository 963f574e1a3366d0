"""A robust / cautious baseline: one mode-independent gain K that stabilises every mode.

Two designs, both checked by :func:`check_stabilises` (ρ(A_i − B_iK) < 1 for every i, else refused):

- ``minimax`` (default): the gain minimising the worst mode's LQ cost,

      K* = argmin_K max_i tr P_i(K),   P_i(K) = (A_i − B_iK)ᵀP_i(K)(A_i − B_iK) + Q_i + KᵀRK,

  i.e. the worst expected cost Σ_k x_kᵀQ_ix_k + u_kᵀRu_k of the frozen mode i from x_0 ~ N(0, I)
  (equivalently, per unit of white process noise, the worst stationary cost). The objective is
  +∞ where some mode is not stabilised, so the minimisation stays inside the set of gains that
  stabilise every mode. If mode i is the worst mode under its own LQR gain K_i, K_i is the
  minimax gain exactly (no gain does better on mode i) and is returned. Otherwise the objective,
  non-smooth (a max), is minimised by Nelder–Mead (scipy; at most 5000 evaluations) from
  the best of the candidate gains below that stabilises every mode; if none does, the largest
  closed-loop spectral radius max_i ρ(A_i − B_iK) is minimised first to find one.
- ``averaged``: the LQR gain of the uniformly averaged model (Ā, B̄, Q̄) = (1/M)Σ_i(A_i, B_i, Q_i)
  — the paper's belief LQR frozen at the uniform belief.

Candidates: the averaged gain and every mode's own LQR gain. A minimax gain is a design for
frozen modes; stability under arbitrary fast switching is not implied (for Markov switching,
:func:`~dcgame.remedies.mjls.mean_square_radius` of the closed loop tells).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.optimize

from ..components.control import lqr_input_lanes
from ..components.kinds import ControlLaw, RunInfo, Setup
from ..errors import DcgameError
from ..linalg import lqr_gain, solve_dare
from ._checks import choice

__all__ = [
    "RobustGain",
    "closed_loop_radii",
    "check_stabilises",
    "worst_case_cost",
    "robust_gain",
    "robust_gains",
]


def closed_loop_radii(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """ρ(A_i − B_iK) per mode: A (M, n, n), B (M, n, m), K (m, n) → (M,)."""
    return np.max(np.abs(np.linalg.eigvals(A - B @ K)), axis=-1)


def check_stabilises(A: np.ndarray, B: np.ndarray, K: np.ndarray, *, field: str = "robust") -> np.ndarray:
    """The radii of :func:`closed_loop_radii`, or DcgameError naming the first unstabilised mode."""
    radii = closed_loop_radii(A, B, K)
    bad = np.flatnonzero(~(radii < 1.0))
    if bad.size:
        i = int(bad[0])
        raise DcgameError(
            f"{field}: the gain does not stabilise mode {i} (spectral radius of A - B K is {radii[i]:.4g})"
        )
    return radii


def _mode_costs(A, B, Q, R, K) -> np.ndarray:
    """tr P_i(K) per mode (the closed-loop Lyapunov solutions), +∞ where mode i is not stabilised.

    The M Stein equations are solved together in Kronecker form (n² unknowns each): the
    optimiser calls this thousands of times on small plants.
    """
    M, n = A.shape[0], A.shape[-1]
    if not np.all(np.isfinite(K)):
        return np.full(M, np.inf)
    A_cl = A - B @ K
    stable = np.max(np.abs(np.linalg.eigvals(A_cl)), axis=-1) < 1.0
    costs = np.full(M, np.inf)
    if not np.any(stable):
        return costs
    Ac = A_cl[stable]
    At = np.swapaxes(Ac, -1, -2)
    # Row-major vec(A_clᵀ P A_cl) = (A_clᵀ ⊗ A_clᵀ) vec(P).
    kron = np.einsum("iab,icd->iacbd", At, At).reshape(-1, n * n, n * n)
    rhs = (Q[stable] + K.T @ R @ K).reshape(-1, n * n, 1)
    P = np.linalg.solve(np.eye(n * n) - kron, rhs)[..., 0]
    costs[stable] = P[:, :: n + 1].sum(axis=-1)  # the diagonal of each row-major P
    return costs


def worst_case_cost(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, K: np.ndarray) -> float:
    """max_i tr P_i(K) (module docstring); +∞ if K leaves some mode unstable."""
    return float(np.max(_mode_costs(A, B, Q, np.asarray(R, dtype=float), K)))


def _averaged_gain(A, B, Q, R) -> np.ndarray:
    A_bar, B_bar, Q_bar = A.mean(axis=0), B.mean(axis=0), Q.mean(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):  # a non-stabilisable model overflows, then raises
        return lqr_gain(A_bar, B_bar, R, solve_dare(A_bar, B_bar, Q_bar, R))


def _candidates(A, B, Q, R) -> list[np.ndarray]:
    out = []
    for A_i, B_i, Q_i in [(A, B, Q), *zip(A[:, None], B[:, None], Q[:, None])]:
        try:
            out.append(_averaged_gain(A_i, B_i, Q_i, R))
        except DcgameError:  # a mode that is not stabilisable on its own has no LQR gain
            continue
    return out


def robust_gain(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *, method: str = "minimax"
) -> np.ndarray:
    """One gain K (m, n) that stabilises every mode (module docstring), or DcgameError.

    Parameters
    ----------
    A, B, Q : arrays (M, n, n), (M, n, m), (M, n, n)
    R : array (m, m)
    method : {"minimax", "averaged"}
    """
    A, B, Q, R = (np.asarray(X, dtype=float) for X in (A, B, Q, R))
    m, n = B.shape[-1], A.shape[-1]
    if method == "averaged":
        try:
            K = _averaged_gain(A, B, Q, R)
        except DcgameError as exc:
            raise DcgameError(f"robust: the averaged model has no LQR gain ({exc})") from None
        check_stabilises(A, B, K)
        return K
    starts = _candidates(A, B, Q, R)
    # Exact shortcut: if mode i is the worst mode under its own LQR gain K_i, then K_i is the
    # minimax gain, since max_j J_j(K) ≥ J_i(K) ≥ J_i(K_i) = max_j J_j(K_i) for every K.
    for i in range(A.shape[0]):
        try:
            K_i = _averaged_gain(A[i : i + 1], B[i : i + 1], Q[i : i + 1], R)
        except DcgameError:
            continue
        costs = _mode_costs(A, B, Q, R, K_i)
        if np.all(np.isfinite(costs)) and np.argmax(costs) == i:
            return K_i
    scored = [(worst_case_cost(A, B, Q, R, K), K) for K in starts]
    finite = [(c, K) for c, K in scored if np.isfinite(c)]
    if finite:
        K0 = min(finite, key=lambda item: item[0])[1]
    else:  # find a gain that stabilises every mode: minimise the largest closed-loop radius
        best = None
        for K in starts or [np.zeros((m, n))]:
            found = scipy.optimize.minimize(
                lambda k: float(np.max(closed_loop_radii(A, B, k.reshape(m, n)))),
                K.ravel(), method="Nelder-Mead",
                options={"xatol": 1e-10, "fatol": 1e-12, "maxfev": 5_000},
            )  # fmt: skip
            if best is None or found.fun < best.fun:
                best = found
        if not best.fun < 1.0:
            raise DcgameError(
                "robust: no single gain stabilises every mode (smallest largest spectral radius "
                f"found {best.fun:.4g})"
            )
        K0 = best.x.reshape(m, n)
    result = scipy.optimize.minimize(
        lambda k: worst_case_cost(A, B, Q, R, k.reshape(m, n)),
        K0.ravel(), method="Nelder-Mead",
        options={"xatol": 1e-10, "fatol": 1e-12, "maxfev": 5_000, "adaptive": m * n > 3},
    )  # fmt: skip
    K = result.x.reshape(m, n)
    if not worst_case_cost(A, B, Q, R, K) <= worst_case_cost(A, B, Q, R, K0):
        K = K0
    check_stabilises(A, B, K)
    return K


def robust_gains(model, R: np.ndarray, *, method: str = "minimax") -> np.ndarray:
    """The robust gain per trajectory: R (N, m, m) → K (N, m, n), one solve per distinct R."""
    R = np.asarray(R, dtype=float)
    unique_R, inverse = np.unique(R.reshape(len(R), -1), axis=0, return_inverse=True)
    gains = np.stack(
        [robust_gain(model.A, model.B, model.Q, r.reshape(R.shape[1:]), method=method) for r in unique_R]
    )
    return gains[inverse.ravel()]


def robust_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def robust_step(k, mode, belief, x_hat, est, u, K, const, fs, is_, ws):
    """Compiled robust law: K from the read-only state fs (m·n, L), x̂_k = Σ π_i x̂^(i), u = −K x̂_k."""
    m = K.shape[0]
    n = K.shape[1]
    for a in range(m):
        for j in range(n):
            for q in range(K.shape[2]):
                K[a, j, q] = fs[a * n + j, q]
    lqr_input_lanes(belief, x_hat, K, est, u)


@dataclass(frozen=True)
class RobustGain(ControlLaw):
    """The robust / cautious baseline control law u_k = −K x̂_k with one gain for every mode.

    A step component (control law): the gain is designed in ``setup``, once per distinct R of the
    batch (refused there, before any simulation, if some mode is not stabilised); x̂_k is the
    belief-weighted estimate, as for the paper's law.

    Parameters
    ----------
    method : {"minimax", "averaged"}
        The design (module docstring).
    """

    kind: ClassVar[str] = "control"
    name: ClassVar[str] = "robust"
    compiled_step = robust_step
    compiled_workspace = robust_workspace
    compiled_functions = (lqr_input_lanes,)

    method: str = "minimax"

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", choice("robust.method", self.method, ("minimax", "averaged")))

    def gains(self, model, R: np.ndarray) -> np.ndarray:
        """K (N, m, n) for input weights R (N, m, m); DcgameError if some mode is not stabilised."""
        return robust_gains(model, R, method=self.method)

    @staticmethod
    def input(gains: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
        """u_k = −K x̂_k: gains (N, m, n), x̂ (N, n) → (N, m)."""
        return -np.einsum("nab,nb->na", gains, x_hat)

    def setup(self, model, run: RunInfo) -> Setup:
        gains = self.gains(model, run.R)  # (N, m, n)
        return Setup(fstate=gains.reshape(run.n_trajectories, -1), data={"gains": gains})

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        gains = setup.data["gains"]
        estimate = np.einsum("nm,nmi->ni", belief, x_hat)
        return estimate, self.input(gains, estimate), gains, state

    def reference_finish(self, setup: Setup, state) -> dict:
        return {}
