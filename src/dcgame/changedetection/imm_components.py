"""The IMM with mixing in closed loop: the ``imm`` observer bank and the ``imm`` detector rule.

Blom & Bar-Shalom's interacting multiple model filter (:mod:`dcgame.changedetection.imm`) split
into the two components of the step (:mod:`dcgame.components.kinds`), with Π the transition
matrix (rows *from*, columns *to*) and π_{k−1} = μ_{k−1} the belief of the previous step:

**observer** ``imm`` (:class:`IMMBank`), reading π_{k−1} (the driver's belief before the
detector runs):

1. c̄_j = Σ_i Π_ij π_{k−1,i}, ω_ij = Π_ij π_{k−1,i} / c̄_j;
2. x̂⁰_j = Σ_i ω_ij x̂^(i)_{k−1}, P⁰_j = Σ_i ω_ij (P^(i)_{k−1} + (x̂^(i)_{k−1} − x̂⁰_j)(·)ᵀ);
3. per mode j: x⁻ = A_j x̂⁰_j + B_j u_{k−1}, P⁻ = A_j P⁰_j A_jᵀ + Σ_w, r_j = y_k − C_j x⁻,
   S_j = C_j P⁻ C_jᵀ + Σ_v, L_j = P⁻ C_jᵀ S_j⁻¹, x̂^(j)_k = x⁻ + L_j r_j,
   P^(j)_k = (I − L_jC_j) P⁻ (I − L_jC_j)ᵀ + L_j Σ_v L_jᵀ (Joseph form);
4. log 𝓛_j = log N(r_j; 0, S_j) = −½ (p log 2π + log det S_j + r_jᵀ S_j⁻¹ r_j), written to the
   driver's ``loglik``.

x̂^(i)_{−1} = 0 (the driver's bank) and P^(i)_{−1} = I (docs/protocol.md), carried per trajectory
in the component's float state (M·n·n columns, mode-major). With Π = I nothing is mixed and the
bank is the paper's observer bank of time-varying Kalman filters.

**detector** ``imm`` (:class:`IMMDetector`), reading the observer's log 𝓛_j:

    π_k ∝ max((π_{k−1}Π)_j, ε) · 𝓛_j^β,   floored at ε and renormalised (in log space),

the tempered rule's update (:func:`dcgame.detector.tempered_update`) with the transition prior Π
and the IMM's likelihood. β = 1 (the default of every scenario) is the IMM's mode probability μ_k;
another β tempers it as it tempers the paper's rule (β is the scenario's, so a β grid is a grid of
tempered IMMs). ε > 0 keeps every c̄_j > 0 (so ω is defined) when Π has zero entries; with a Π
whose off-diagonal entries exceed ε (the default's are 1/200) the prior floor never binds.

**control**: the belief LQR (:class:`~dcgame.components.control.BeliefLQR`) is unchanged. It acts
on x̂ = Σ_j π_j x̂^(j) with π = μ_k, which is the IMM's combined estimate: certainty-equivalent
control on the mixed estimate with the belief-weighted gain K(μ_k).

Π defaults to :func:`imm_transition` (mean dwell 200 in every mode, as the MJLS remedy's Π).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import numpy as np

from ..components.detectors import predict_lanes, tempered_bayes_workspace, tempered_posterior_lanes
from ..components.kinds import DetectorRule, ObserverBank, RunInfo, Setup
from ..detector import DetectorConfig, initial_belief, predict_belief, tempered_update
from ..errors import DcgameError
from ..schedules import check_transition_matrix
from .imm import imm_filter, imm_mix

__all__ = ["IMM_DWELL", "IMMBank", "IMMDetector", "imm_transition", "checked_imm_transition"]

# Mean dwell of the default Π (steps), as the MJLS remedy's default (the periodic schedule's H).
IMM_DWELL = 200.0


def imm_transition(n_modes: int, dwell: float = IMM_DWELL) -> np.ndarray:
    """The default Π: 1 − 1/dwell on the diagonal, 1/(dwell·(M − 1)) elsewhere."""
    p = 1.0 / float(dwell)
    off = p / (n_modes - 1)
    return np.full((n_modes, n_modes), off) + np.eye(n_modes) * (1.0 - p - off)


def checked_imm_transition(transition: Any, n_modes: int, field: str) -> np.ndarray:
    """Π (M, M) as a writable float array, or :class:`DcgameError` naming ``field``: the default for
    ``None``; refused if not square M×M, with a negative entry, a row not summing to 1 or a zero
    column (a mode that can never be entered: its mixing weights ω_·j would be 0/0)."""
    if transition is None:
        return imm_transition(n_modes)
    P = check_transition_matrix(field, transition)
    if P.shape[0] != n_modes:
        raise DcgameError(
            f"{field}: expected {n_modes}x{n_modes} (one row and column per mode of the plant), "
            f"got {P.shape[0]}x{P.shape[1]}"
        )
    empty = np.flatnonzero(P.sum(axis=0) == 0.0)
    if empty.size:
        raise DcgameError(f"{field}: column {empty[0]} is zero (mode {empty[0]} can never be entered)")
    return np.array(P, dtype=float)


def _check_modes(field: str, model: Any) -> None:
    if int(model.n_modes) < 2:
        raise DcgameError(f"{field}: an imm {field.split('.')[0]} needs at least two modes, the plant has 1")


# --- compiled forms (pasted into the kernel module; LANES and the lane helpers are bound there) ---


def imm_bank_workspace(const):
    """Scratch: c̄ (M, L), ω (M, M, L), x̂⁰ (M, n, L), P⁰ (M·n, n, L) (mode j's rows j·n…), and one
    mode's x⁻, P⁻, products, S (its Cholesky factor in place), S⁻¹CP⁻, L_jΣ_v and the whitened
    innovation."""
    A = const[0]
    M = A.shape[0]
    n = A.shape[1]
    p = const[2].shape[1]
    Lq = LANES  # noqa: F821 - bound in the kernel module
    return (
        np.empty((M, Lq)), np.empty((M, M, Lq)), np.empty((M, n, Lq)), np.empty((M * n, n, Lq)),
        np.empty((n, Lq)), np.empty((n, n, Lq)), np.empty((n, n, Lq)), np.empty((p, n, Lq)),
        np.empty((p, p, Lq)), np.empty((p, n, Lq)), np.empty((n, p, Lq)), np.empty((p, Lq)),
        np.empty((n, n, Lq)),
    )  # fmt: skip


def imm_bank_step(k, y, u, x_hat, r, belief, loglik, const, fs, is_, ws):
    """Compiled IMM observer: mixing with Π and π_{k−1}, the mode-matched Kalman filters (Joseph
    form, P^(j) in fs), innovations r (M, p, L) and log N(r_j; 0, S_j) into loglik (M, L).

    Written with the lane-tuple helpers (sums kept in registers, elementwise IEEE operations), so
    both layouts compute the same numbers."""
    A, B, C, W, V, transition, log_norm_const = const
    cbar, omega, x0, P0, xp, Pp, T1, CP, S, KT, KV, white, T2 = ws
    M = A.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    p = C.shape[1]
    Lq = belief.shape[1]
    P = fs[0 : M * n * n].reshape((M * n, n, Lq))  # P^(i)[a, b] at row i·n + a
    # 1. predicted mode probabilities c̄_j = Σ_i Π_ij π_i and mixing weights ω_ij = Π_ij π_i / c̄_j
    for j in range(M):
        sv = _vfill(0.0)  # noqa: F821
        for i in range(M):
            sv = _vaddcm(sv, transition[i, j], _ld1(belief, i))  # noqa: F821
        _st1(cbar, j, sv)  # noqa: F821
    for i in range(M):
        for j in range(M):
            joint = _vaddcm(_vfill(0.0), transition[i, j], _ld1(belief, i))  # noqa: F821
            _st(omega, i, j, _vdiv(joint, _ld1(cbar, j)))  # noqa: F821
    # 2. mixed initial conditions (all of them before any filter overwrites its posterior)
    for j in range(M):
        for a in range(n):
            sv = _vfill(0.0)  # noqa: F821
            for i in range(M):
                sv = _vaddmul(sv, _ld(omega, i, j), _ld(x_hat, i, a))  # noqa: F821
            _st(x0, j, a, sv)  # noqa: F821
        for a in range(n):
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for i in range(M):
                    da = _vsub(_ld(x_hat, i, a), _ld(x0, j, a))  # noqa: F821
                    db = _vsub(_ld(x_hat, i, b), _ld(x0, j, b))  # noqa: F821
                    sv = _vaddmul(sv, _ld(omega, i, j), _vaddmul(_ld(P, i * n + a, b), da, db))  # noqa: F821
                _st(P0, j * n + a, b, sv)  # noqa: F821
    # 3. the mode-matched Kalman filters
    for j in range(M):
        for a in range(n):  # x⁻ = A_j x̂⁰_j + B_j u
            sv = _vfill(0.0)  # noqa: F821
            for b in range(n):
                sv = _vaddcm(sv, A[j, a, b], _ld(x0, j, b))  # noqa: F821
            vu = _vfill(0.0)  # noqa: F821
            for b in range(m):
                vu = _vaddcm(vu, B[j, a, b], _ld1(u, b))  # noqa: F821
            _st1(xp, a, _vadd(sv, vu))  # noqa: F821
        for a in range(n):  # T1 = A_j P⁰_j
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(n):
                    sv = _vaddcm(sv, A[j, a, c], _ld(P0, j * n + c, b))  # noqa: F821
                _st(T1, a, b, sv)  # noqa: F821
        for a in range(n):  # P⁻ = T1 A_jᵀ + Σ_w
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(n):
                    sv = _vaddcm(sv, A[j, b, c], _ld(T1, a, c))  # noqa: F821
                _st(Pp, a, b, _vaddc(sv, W[a, b]))  # noqa: F821
        for a in range(p):  # r_j = y − C_j x⁻ ; CP = C_j P⁻
            sv = _vfill(0.0)  # noqa: F821
            for b in range(n):
                sv = _vaddcm(sv, C[j, a, b], _ld1(xp, b))  # noqa: F821
            _st(r, j, a, _vsub(_ld1(y, a), sv))  # noqa: F821
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(n):
                    sv = _vaddcm(sv, C[j, a, c], _ld(Pp, c, b))  # noqa: F821
                _st(CP, a, b, sv)  # noqa: F821
        for a in range(p):  # S = CP C_jᵀ + Σ_v
            for b in range(p):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(n):
                    sv = _vaddcm(sv, C[j, b, c], _ld(CP, a, c))  # noqa: F821
                _st(S, a, b, _vaddc(sv, V[a, b]))  # noqa: F821
        for c in range(p):  # Cholesky S = G Gᵀ, G in the lower triangle of S
            sv = _ld(S, c, c)  # noqa: F821
            for t in range(c):
                sv = _vsubmul(sv, _ld(S, c, t), _ld(S, c, t))  # noqa: F821
            _st(S, c, c, sv)  # noqa: F821
            for q in range(Lq):
                S[c, c, q] = math.sqrt(S[c, c, q])
            for a in range(c + 1, p):
                sv = _ld(S, a, c)  # noqa: F821
                for t in range(c):
                    sv = _vsubmul(sv, _ld(S, a, t), _ld(S, c, t))  # noqa: F821
                _st(S, a, c, _vdiv(sv, _ld(S, c, c)))  # noqa: F821
        for b in range(n):  # KT = S⁻¹ CP: G z = CP[:, b], then Gᵀ KT[:, b] = z
            for a in range(p):
                sv = _ld(CP, a, b)  # noqa: F821
                for t in range(a):
                    sv = _vsubmul(sv, _ld(S, a, t), _ld(KT, t, b))  # noqa: F821
                _st(KT, a, b, _vdiv(sv, _ld(S, a, a)))  # noqa: F821
            for a in range(p - 1, -1, -1):
                sv = _ld(KT, a, b)  # noqa: F821
                for t in range(a + 1, p):
                    sv = _vsubmul(sv, _ld(S, t, a), _ld(KT, t, b))  # noqa: F821
                _st(KT, a, b, _vdiv(sv, _ld(S, a, a)))  # noqa: F821
        for a in range(n):  # x̂^(j) = x⁻ + L_j r_j with L_j = KTᵀ
            sv = _vfill(0.0)  # noqa: F821
            for b in range(p):
                sv = _vaddmul(sv, _ld(KT, b, a), _ld(r, j, b))  # noqa: F821
            _st(x_hat, j, a, _vadd(_ld1(xp, a), sv))  # noqa: F821
        for a in range(n):  # T1 = I − L_j C_j ; KV = L_j Σ_v
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(p):
                    sv = _vaddcm(sv, C[j, c, b], _ld(KT, c, a))  # noqa: F821
                _st(T1, a, b, _vsub(_vfill(1.0 if a == b else 0.0), sv))  # noqa: F821
            for b in range(p):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(p):
                    sv = _vaddcm(sv, V[c, b], _ld(KT, c, a))  # noqa: F821
                _st(KV, a, b, sv)  # noqa: F821
        for a in range(n):  # T2 = T1 P⁻
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(n):
                    sv = _vaddmul(sv, _ld(T1, a, c), _ld(Pp, c, b))  # noqa: F821
                _st(T2, a, b, sv)  # noqa: F821
        for a in range(n):  # P^(j) = T2 T1ᵀ + KV L_jᵀ
            for b in range(n):
                sv = _vfill(0.0)  # noqa: F821
                for c in range(n):
                    sv = _vaddmul(sv, _ld(T2, a, c), _ld(T1, b, c))  # noqa: F821
                s2 = _vfill(0.0)  # noqa: F821
                for c in range(p):
                    s2 = _vaddmul(s2, _ld(KV, a, c), _ld(KT, c, b))  # noqa: F821
                _st(P, j * n + a, b, _vadd(sv, s2))  # noqa: F821
        # 4. log N(r_j; 0, S_j) = −½(p log 2π + 2 Σ log G_aa + ‖G⁻¹r_j‖²)
        sq2 = _vfill(0.0)  # noqa: F821
        for a in range(p):
            sv = _ld(r, j, a)  # noqa: F821
            for t in range(a):
                sv = _vsubmul(sv, _ld(S, a, t), _ld1(white, t))  # noqa: F821
            wv = _vdiv(sv, _ld(S, a, a))  # noqa: F821
            _st1(white, a, wv)  # noqa: F821
            sq2 = _vaddmul(sq2, wv, wv)  # noqa: F821
        for q in range(Lq):
            logdet = 0.0
            for a in range(p):
                logdet += math.log(S[a, a, q])
            loglik[j, q] = -0.5 * ((log_norm_const + 2.0 * logdet) + sq2[q])


def imm_detector_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Compiled IMM detector: π_k ∝ max(π_{k−1}Π, ε)·𝓛^β from the observer's log 𝓛 (in loglik),
    floored at ε and renormalised, β = fs[0]."""
    transition, floor = const
    prior, logw, acc, qq, s2 = ws
    predict_lanes(belief, transition, True, prior, acc)
    tempered_posterior_lanes(prior, loglik, fs[0], floor, belief, logw, acc, qq, s2)


# --- the components ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class IMMBank(ObserverBank):
    """The IMM's mode-matched Kalman filters, mixed with Π and π_{k−1} before each prediction.

    Parameters
    ----------
    transition : array (M, M), optional
        Π (rows *from*); ``None``: :func:`imm_transition` (mean dwell 200). It must be the
        ``imm`` detector's Π (the detector brings this observer with its own Π).
    """

    name: ClassVar[str] = "imm"
    writes_loglik: ClassVar[bool] = True
    compiled_step = imm_bank_step
    compiled_workspace = imm_bank_workspace

    transition: Any = None

    def transition_matrix(self, n_modes: int) -> np.ndarray:
        """Π (M, M)."""
        return checked_imm_transition(self.transition, n_modes, "observer.transition")

    def validate(self, model: Any) -> None:
        _check_modes("observer", model)
        self.transition_matrix(model.n_modes)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        M, n, p = model.n_modes, model.n_states, model.n_outputs
        f64 = np.ascontiguousarray
        transition = self.transition_matrix(M)
        # p·log 2π by the same numpy call as the reference's.
        log_norm_const = float(p * np.log(2.0 * np.pi))
        const = (f64(model.A), f64(model.B), f64(model.C), f64(model.W), f64(model.V), f64(transition),
                 log_norm_const)  # fmt: skip
        P0 = np.tile(np.eye(n).ravel(), M)  # P^(j)_{−1} = I (docs/protocol.md), mode-major
        fstate = np.tile(P0, (run.n_trajectories, 1))
        return Setup(const=const, fstate=fstate, data={"model": model, "transition": transition})

    def reference_step(self, k, setup, state, y, u, x_hat, belief, loglik):
        """x̂^(j)_k (N, M, n) and r_j (N, M, p) after y_k with u_{k−1}, mixed with π_{k−1}
        ``belief`` (N, M); log 𝓛_j written into ``loglik`` (N, M); P^(j) in the state."""
        model = setup.data["model"]
        N, M, n = x_hat.shape
        P = state["fstate"].reshape(N, M, n, n)
        x0, P0, _, _ = imm_mix(x_hat, P, belief, setup.data["transition"])
        x_post, P_post, innovation, ll = imm_filter(x0, P0, u, y, model)
        state["fstate"] = P_post.reshape(N, M * n * n)
        loglik[...] = ll
        return x_post, innovation, state


@dataclasses.dataclass(frozen=True, eq=False)
class IMMDetector(DetectorRule):
    """The IMM's mode probability as the belief: π_k ∝ (π_{k−1}Π)_j 𝓛_j^β with the innovation
    likelihood 𝓛_j = N(r_j; 0, S_j) of its observer (:class:`IMMBank`, brought along).

    Parameters
    ----------
    transition : array (M, M), optional
        Π (rows *from*, columns *to*); ``None``: :func:`imm_transition` (mean dwell 200).
    floor : float
        ε in (0, 1/M): the probability floor (as the tempered rule's; 1e-12).
    initial_weight : float
        π_{−1}: uniform, then the initial true mode's entry set to this and renormalised (0.6, as
        the paper's rule).
    """

    name: ClassVar[str] = "imm"
    observer_loglik: ClassVar[bool] = True
    reads_beta: ClassVar[bool] = True  # 𝓛^β: a tempered IMM
    compiled_step = imm_detector_step
    compiled_workspace = tempered_bayes_workspace
    compiled_functions = (predict_lanes, tempered_posterior_lanes)

    transition: Any = None
    floor: float = 1e-12
    initial_weight: float = 0.6

    def transition_matrix(self, n_modes: int) -> np.ndarray:
        """Π (M, M)."""
        return checked_imm_transition(self.transition, n_modes, "detector.transition")

    def validate(self, model: Any) -> None:
        _check_modes("detector", model)
        M = int(model.n_modes)
        floor = self.floor
        if isinstance(floor, bool) or not isinstance(floor, int | float) or not 0.0 < floor < 1.0 / M:
            raise DcgameError(
                f"detector.floor: expected a value in (0, 1/M) = (0, {1.0 / M:.4g}), got {floor!r}"
            )
        weight = self.initial_weight
        if (
            isinstance(weight, bool)
            or not isinstance(weight, int | float)
            or not (math.isfinite(weight) and weight > 0)
        ):
            raise DcgameError(f"detector.initial_weight: expected a positive number, got {weight!r}")
        self.transition_matrix(M)

    def pair_observer(self, observer: ObserverBank | None, model: Any) -> ObserverBank:
        """The :class:`IMMBank` with this rule's Π; a given observer must be one, with the same Π."""
        if observer is None:
            return IMMBank(transition=self.transition)
        if not isinstance(observer, IMMBank):
            got = type(observer).name or type(observer).__name__
            raise DcgameError(
                "observer: the imm detector needs the imm observer (its log-likelihoods and mixing), "
                f"got {got!r}"
            )
        M = int(model.n_modes)
        if not np.array_equal(observer.transition_matrix(M), self.transition_matrix(M)):
            raise DcgameError("observer.transition: differs from the imm detector's transition")
        return observer

    def initial_belief(self, initial_modes: np.ndarray, n_modes: int) -> np.ndarray:
        config = DetectorConfig(floor=self.floor, initial_weight=self.initial_weight)
        return initial_belief(initial_modes, n_modes, config)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        transition = np.ascontiguousarray(self.transition_matrix(model.n_modes))
        beta = np.asarray(run.beta, dtype=float)
        return Setup(const=(transition, float(self.floor)), fstate=beta[:, None],
                     data={"transition": transition, "beta": beta})  # fmt: skip

    def reference_state(self, setup: Setup) -> Any:
        return {}

    def reference_step(self, k, setup, state, innovation, modes, belief, loglik=None):
        """π_k (N, M) from π_{k−1} ``belief`` and the observer's log 𝓛_k ``loglik`` (N, M)."""
        if loglik is None:
            raise DcgameError("detector: the imm detector reads its log-likelihoods from the imm observer")
        prior = predict_belief(belief, setup.data["transition"])
        return tempered_update(prior, loglik, setup.data["beta"], self.floor), loglik, state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {}
