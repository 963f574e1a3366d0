"""Markov-jump LQR: the coupled Riccati equations of a Markov jump linear system, and three uses.

For the MJLS x_{k+1} = A_{θ_k}x_k + B_{θ_k}u_k + w_k with θ a Markov chain of transition matrix Π
(rows *from*, columns *to*), the mode-known infinite-horizon LQ controller u_k = −K_{θ_k}x_k is
given by the stabilising solution P = (P_0, …, P_{M−1}) of the coupled algebraic Riccati
equations (Costa, Fragoso & Marques, *Discrete-Time Markov Jump Linear Systems*, 2005, ch. 4):

    P_i = Q_i + A_iᵀE_i(P)A_i − A_iᵀE_i(P)B_i (R_i + B_iᵀE_i(P)B_i)⁻¹ B_iᵀE_i(P)A_i,
    E_i(P) = Σ_j Π_ij P_j,     K_i = (R_i + B_iᵀE_i(P)B_i)⁻¹ B_iᵀE_i(P)A_i.

"Stabilising" means mean-square stable: the closed loop's second-moment operator, whose adjoint
is ℒ(X)_i = A_cl,iᵀ E_i(X) A_cl,i with A_cl,i = A_i − B_iK_i, has spectral radius r_σ(ℒ) < 1.

Solver: value iteration P ← 𝓡(P) from P = 0 (monotone, converging to the stabilising solution
when the MJLS is mean-square stabilisable and detectable) until its gain is mean-square
stabilising, then the Lyapunov-based Newton iteration (the coupled form of Kleinman's method:
each step solves the coupled Lyapunov equations of the current gain, quadratically convergent
from any stabilising gain) to the rounding level of the residual. With Π = I the equations
decouple into each mode's own DARE.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..components.kinds import ControlLaw, RunInfo, Setup
from ..errors import DcgameError
from ..linalg import symmetrise
from ..schedules import check_transition_matrix
from ._checks import choice

__all__ = [
    "MarkovJumpLQR",
    "coupled_riccati",
    "coupled_riccati_residual",
    "coupled_lyapunov",
    "mean_square_radius",
    "mjls_gains",
    "map_mode",
    "mode_estimate",
    "mode_input",
    "belief_weighted_input",
]


def _mT(X: np.ndarray) -> np.ndarray:
    return np.swapaxes(X, -1, -2)


def _expect(P: np.ndarray, transition: np.ndarray) -> np.ndarray:
    """E_i(P) = Σ_j Π_ij P_j for P (M, n, n) → (M, n, n)."""
    return np.einsum("ij,jab->iab", transition, P)


def _riccati_map(A, B, Q, R, transition, P):
    """(𝓡(P), K(P)): one application of the coupled Riccati right-hand side, and its gains."""
    E = _expect(P, transition)
    BtE = _mT(B) @ E
    K = np.linalg.solve(R + BtE @ B, BtE @ A)
    AtEB = _mT(A) @ _mT(BtE)
    return symmetrise(Q + _mT(A) @ E @ A - AtEB @ K), K


def _lyapunov_operator(A_cl: np.ndarray, transition: np.ndarray) -> np.ndarray:
    """The matrix (Mn², Mn²) of ℒ(X)_i = A_cl,iᵀ (Σ_j Π_ij X_j) A_cl,i on row-major vec(X_j)."""
    M, n = A_cl.shape[0], A_cl.shape[-1]
    # Row-major vec(XᵀPX) = (Xᵀ ⊗ Xᵀ) vec(P).
    kron = np.einsum("iab,icd->iacbd", _mT(A_cl), _mT(A_cl)).reshape(M, n * n, n * n)
    blocks = transition[:, :, None, None] * kron[:, None]  # (M, M, n², n²): block (i, j)
    return blocks.transpose(0, 2, 1, 3).reshape(M * n * n, M * n * n)


def mean_square_radius(A_cl: np.ndarray, transition: np.ndarray) -> float:
    """r_σ of the second-moment operator of x_{k+1} = A_cl,θ_k x_k (mean-square stable iff < 1).

    Parameters
    ----------
    A_cl : array (M, n, n)
        Closed-loop matrices A_i − B_iK_i (or open-loop A_i).
    transition : array (M, M)
        Π, rows *from*, columns *to*.
    """
    return float(np.max(np.abs(np.linalg.eigvals(_lyapunov_operator(A_cl, transition)))))


def coupled_lyapunov(A_cl: np.ndarray, transition: np.ndarray, S: np.ndarray) -> np.ndarray:
    """The solution X (M, n, n) of X_i = S_i + A_cl,iᵀ E_i(X) A_cl,i (unique when r_σ(ℒ) < 1).

    Solved directly as one linear system of size Mn² (small plants; no iteration).
    """
    M, n = A_cl.shape[0], A_cl.shape[-1]
    lhs = np.eye(M * n * n) - _lyapunov_operator(A_cl, transition)
    return symmetrise(np.linalg.solve(lhs, S.reshape(M * n * n)).reshape(M, n, n))


def coupled_riccati_residual(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, transition: np.ndarray, P: np.ndarray
) -> float:
    """max_i ‖𝓡(P)_i − P_i‖_F / max(1, ‖P_i‖_F), the relative residual of the coupled equations."""
    A, B, Q, R = _shapes(A, B, Q, R)
    rhs, _ = _riccati_map(A, B, Q, R, np.asarray(transition, dtype=float), P)
    res = np.linalg.norm(rhs - P, axis=(-2, -1)) / np.maximum(1.0, np.linalg.norm(P, axis=(-2, -1)))
    return float(np.max(res))


def _shapes(A, B, Q, R):
    A, B, Q, R = (np.asarray(X, dtype=float) for X in (A, B, Q, R))
    M = A.shape[0]
    R = np.broadcast_to(R, (M, *R.shape[-2:])) if R.ndim == 2 else R
    return A, B, Q, R


def coupled_riccati(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    transition: np.ndarray,
    *,
    max_value_iterations: int = 100_000,
    max_newton: int = 50,
) -> tuple[np.ndarray, np.ndarray]:
    """The mean-square stabilising solution of the coupled Riccati equations (module docstring).

    Parameters
    ----------
    A, B, Q : arrays (M, n, n), (M, n, m), (M, n, n)
        Per-mode plant and state weights (Q_i ⪰ 0).
    R : array (m, m) or (M, m, m)
        Input weight (R ≻ 0), shared or per mode.
    transition : array (M, M)
        Π, validated by the caller (see :class:`MarkovJumpLQR`).
    max_value_iterations : int
        Cap on the value iterations spent looking for a stabilising gain.
    max_newton : int
        Cap on the Newton steps.

    Returns
    -------
    P : array (M, n, n)
    K : array (M, m, n)

    Raises
    ------
    DcgameError
        When no mean-square stabilising solution is found (the MJLS is not mean-square
        stabilisable, or not detectable through Q).
    """
    A, B, Q, R = _shapes(A, B, Q, R)
    transition = np.asarray(transition, dtype=float)
    scale = max(1.0, float(np.max(np.linalg.norm(Q, axis=(-2, -1)))))
    P = np.zeros_like(Q)
    radius = np.inf
    for k in range(max_value_iterations):
        P_next, K = _riccati_map(A, B, Q, R, transition, P)
        if not np.all(np.isfinite(P_next)) or np.max(np.abs(P_next)) > 1e15 * scale:
            break
        # Check the gain every few steps (an eigenvalue problem of size Mn²), every step early on.
        if k < 20 or k % 10 == 0:
            radius = mean_square_radius(A - B @ K, transition)
            if radius < 1.0:
                break
        P = P_next
    if not radius < 1.0:
        raise DcgameError(
            "mjls: the coupled Riccati equations have no mean-square stabilising solution "
            f"(closed-loop second-moment spectral radius {radius:.4g} >= 1)"
        )
    # Newton: P_{j+1} solves P = Q + KᵀRK + A_clᵀE(P)A_cl for the gain K_j of P_j.
    best_P, best_res = None, np.inf
    for _ in range(max_newton):
        A_cl = A - B @ K
        P = coupled_lyapunov(A_cl, transition, Q + _mT(K) @ R @ K)
        res = coupled_riccati_residual(A, B, Q, R, transition, P)
        if not np.isfinite(res) or res >= best_res:
            break
        best_P, best_res = P, res
        _, K = _riccati_map(A, B, Q, R, transition, P)
        if res <= 1e-15:
            break
    if best_P is None:
        raise DcgameError(
            "mjls: the coupled Lyapunov equations of a stabilising gain have no finite solution"
        )
    P = best_P
    _, K = _riccati_map(A, B, Q, R, transition, P)
    radius = mean_square_radius(A - B @ K, transition)
    if not radius < 1.0:
        raise DcgameError(
            "mjls: the coupled Riccati equations have no mean-square stabilising solution "
            f"(closed-loop second-moment spectral radius {radius:.4g} >= 1)"
        )
    return P, K


def mjls_gains(model, transition: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K_i for each trajectory's input weight: R (N, m, m) → gains (N, M, m, n).

    Distinct R are solved once each (a batch over r_s needs one solve per r_s).
    """
    R = np.asarray(R, dtype=float)
    unique_R, inverse = np.unique(R.reshape(len(R), -1), axis=0, return_inverse=True)
    gains = np.stack(
        [coupled_riccati(model.A, model.B, model.Q, r.reshape(R.shape[1:]), transition)[1] for r in unique_R]
    )
    return gains[inverse.ravel()]


def map_mode(belief: np.ndarray) -> np.ndarray:
    """θ̂_k = argmax_i π_k(i) for beliefs (N, M) → (N,) int; ties go to the lowest index."""
    return np.argmax(belief, axis=-1)


def mode_estimate(x_hat_bank: np.ndarray, mode: np.ndarray) -> np.ndarray:
    """x̂^(θ)_k, the estimate of the given mode's observer: (N, M, n), (N,) → (N, n)."""
    return x_hat_bank[np.arange(len(mode)), mode]


def _per_trajectory(gains: np.ndarray, N: int) -> np.ndarray:
    return np.broadcast_to(gains, (N, *gains.shape[-3:])) if gains.ndim == 3 else gains


def mode_input(gains: np.ndarray, x_hat: np.ndarray, mode: np.ndarray) -> np.ndarray:
    """u_k = −K_{mode} x̂_k (the oracle with the true mode θ_k, or MAP-MJLS with θ̂_k).

    Parameters
    ----------
    gains : array (M, m, n) or (N, M, m, n)
    x_hat : array (N, n)
    mode : array (N,) of int

    Returns
    -------
    u : array (N, m)
    """
    K = _per_trajectory(gains, len(x_hat))[np.arange(len(x_hat)), mode]
    return -np.einsum("nab,nb->na", K, x_hat)


def belief_weighted_input(gains: np.ndarray, x_hat: np.ndarray, belief: np.ndarray) -> np.ndarray:
    """u_k = −Σ_i π_k(i) K_i x̂_k: gains (M, m, n) or (N, M, m, n), x̂ (N, n), π (N, M) → (N, m)."""
    K = np.einsum("ni,niab->nab", belief, _per_trajectory(gains, len(x_hat)))
    return -np.einsum("nab,nb->na", K, x_hat)


# Compiled form (lane layout, see dcgame.components.kinds): the gains K_i of each trajectory's R
# are read-only float state, fs = K (M·m·n, L); const = (use code,), 0 oracle, 1 map, 2 belief.
MJLS_USES = ("oracle", "map", "belief")


def mjls_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def mjls_step(k, mode, belief, x_hat, est, u, K, const, fs, is_, ws):
    """Compiled MJLS law: oracle u = −K_θ x̂^(θ), MAP u = −K_θ̂ x̂^(θ̂), belief u = −Σ_i π_i K_i x̂."""
    use = const[0]
    M = x_hat.shape[0]
    n = x_hat.shape[1]
    m = u.shape[0]
    for q in range(u.shape[1]):
        if use == 2:
            for a in range(n):
                est[a, q] = 0.0
                for i in range(M):
                    est[a, q] += belief[i, q] * x_hat[i, a, q]
            for a in range(m):
                for j in range(n):
                    acc = 0.0
                    for i in range(M):
                        acc += belief[i, q] * fs[(i * m + a) * n + j, q]
                    K[a, j, q] = acc
        else:
            sel = mode[q]
            if use == 1:  # argmax π_k, ties to the lowest index
                sel = 0
                for i in range(1, M):
                    if belief[i, q] > belief[sel, q]:
                        sel = i
            for a in range(n):
                est[a, q] = x_hat[sel, a, q]
            for a in range(m):
                for j in range(n):
                    K[a, j, q] = fs[(sel * m + a) * n + j, q]
        for a in range(m):
            acc = 0.0
            for j in range(n):
                acc += K[a, j, q] * est[j, q]
            u[a, q] = -acc


@dataclass(frozen=True, eq=False)
class MarkovJumpLQR(ControlLaw):
    """Markov-jump LQR control law with gains from :func:`coupled_riccati`.

    A step component (control law): the coupled Riccati equations are solved in ``setup``, once
    per distinct R of the batch (refused there, before any simulation, without a mean-square
    stabilising solution). ``oracle`` and ``map`` act on that mode's own filter estimate x̂^(i),
    ``belief`` on the belief-weighted x̂_k; ``oracle`` reads the true θ_k the engine hands to the
    control law for bounds.

    Parameters
    ----------
    transition : array (M, M)
        Π the design assumes (rows *from*, columns *to*, entries ≥ 0, rows sum to 1).
    use : {"oracle", "map", "belief"}
        Which mode's gain acts: ``oracle`` the true mode θ_k (a bound, not implementable),
        ``map`` the detector's MAP mode argmax π_k, ``belief`` the belief-weighted
        u = −Σ π_k(i) K_i x̂_k.
    """

    kind: ClassVar[str] = "control"
    name: ClassVar[str] = "mjls"
    compiled_step = mjls_step
    compiled_workspace = mjls_workspace

    transition: np.ndarray = field(default_factory=lambda: np.array([[0.99, 0.01], [0.01, 0.99]]))
    use: str = "belief"

    def __post_init__(self) -> None:
        object.__setattr__(self, "transition", check_transition_matrix("mjls.transition", self.transition))
        object.__setattr__(self, "use", choice("mjls.use", self.use, ("oracle", "map", "belief")))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, MarkovJumpLQR)
            and self.use == other.use
            and np.array_equal(self.transition, other.transition)
        )

    def __hash__(self) -> int:
        return hash((self.use, self.transition.tobytes()))

    def validate(self, model) -> None:
        """The transition matrix must be M × M for the plant's M modes."""
        M = model.n_modes
        if self.transition.shape != (M, M):
            got = "x".join(map(str, self.transition.shape))
            raise DcgameError(f"mjls.transition: expected {M}x{M} for {M} modes, got {got}")

    def gains(self, model, R: np.ndarray) -> np.ndarray:
        """K_i per trajectory, (N, M, m, n), for input weights R (N, m, m)."""
        self.validate(model)
        return mjls_gains(model, self.transition, R)

    def input(
        self, gains: np.ndarray, x_hat: np.ndarray, belief: np.ndarray, mode: np.ndarray | None = None
    ) -> np.ndarray:
        """u_k (N, m) from the gains, the estimate x̂_k (N, n), π_k (N, M) and, for ``oracle``, θ_k."""
        if self.use == "belief":
            return belief_weighted_input(gains, x_hat, belief)
        if self.use == "map":
            return mode_input(gains, x_hat, map_mode(belief))
        if mode is None:
            raise DcgameError("mjls.use: 'oracle' needs the true mode θ_k")
        return mode_input(gains, x_hat, mode)

    def setup(self, model, run: RunInfo) -> Setup:
        gains = self.gains(model, run.R)  # (N, M, m, n); DcgameError without a stabilising solution
        N = run.n_trajectories
        return Setup(const=(MJLS_USES.index(self.use),), fstate=gains.reshape(N, -1), data={"gains": gains})

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        gains = setup.data["gains"]
        rows = np.arange(len(belief))
        if self.use == "belief":
            estimate = np.einsum("ni,nia->na", belief, x_hat)
            K = np.einsum("ni,niab->nab", belief, gains)
            return estimate, belief_weighted_input(gains, estimate, belief), K, state
        sel = modes if self.use == "oracle" else map_mode(belief)
        estimate = mode_estimate(x_hat, sel)
        return estimate, mode_input(gains, estimate, sel), gains[rows, sel], state

    def reference_finish(self, setup: Setup, state) -> dict:
        return {}
