"""Control law components: belief-weighted LQR (paper eqs. def_LQR_av, riccati_eq, lqr_gain_compact_hatx).

For a belief π: Ā = Σ_i π_i A_i, B̄ = Σ_i π_i B_i, Q̄ = Σ_i π_i Q_i; P(π) solves the DARE on
(Ā, B̄, Q̄, R); K(π) = (R + B̄ᵀPB̄)⁻¹B̄ᵀPĀ; u = −K(π) x̂ with x̂ = Σ_i π_i x̂^(i) (eq. def_mode_est).

- :class:`BeliefLQR` solves the DARE exactly every step. Numpy reference: batched doubling + one
  Newton polish (:func:`dcgame.controller.belief_gain`). Compiled: Newton–Kleinman warm-started
  from P_{k−1}, accepted at relative change ≤ 1e-11 with P positive definite, else doubling from
  scratch plus one Newton polish. Its ``warm_start`` parameter (issue 13): ``"reuse"`` keeps
  P_{k−1} without any iteration when π_k is bitwise equal to the belief at which P_{k−1} was
  accepted (P is a function of π); ``"predict"`` also starts Newton, when the belief moved, from
  P_{k−1} + s·(P_{k−1} − P_{k−2}), the finite-difference derivative of the last two accepted
  solves along their belief step (s: the component of π_k − π_{k−1} along it, at most
  ``PREDICT_MAX_RATIO`` in size); ``"table"`` (two-mode plants) starts Newton, at every step
  including the first, from P(π_k) interpolated on a piecewise-Chebyshev table of the exact DARE
  (:class:`~dcgame.gaintable.GainTable`'s P); ``"previous"`` is the plain warm start of before. State per
  trajectory: R (m·m, read-only), P (n·n), the belief π_k at the first DARE failure (M, NaN until
  one happens), the belief at which P was accepted (M), the previous accepted P (n·n) and its
  belief (M) as floats; warm-start flag, the step of a DARE failure, Newton iterations, doubling
  fallbacks, reused steps and the row of the P table (``"table"``; 0 otherwise) as integers. A failure raises
  :class:`~dcgame.errors.NumericalBreakdown` after the run, naming the trajectory, the step, the
  belief and the field held responsible (:func:`dcgame.controller.dare_failure_cause`).
- :class:`GainTableLQR` reads K(π) from a piecewise-Chebyshev :class:`~dcgame.gaintable.GainTable`
  (two-mode plants; an approximation, its error measured by ``GainTable.max_gain_error``). State:
  the table row of each trajectory's R.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any, ClassVar

import numpy as np

from ..controller import belief_gain, dare_failure_cause
from ..errors import DcgameError, NumericalBreakdown
from ..gaintable import GainTable, build_gain_table
from .kinds import ControlLaw, RunInfo, Setup

__all__ = [
    "BeliefLQR", "GainTableLQR", "HAVE_WARM", "DARE_FAILED_AT", "NEWTON_ITERATIONS", "DOUBLINGS", "REUSED",
    "WARM_STARTS",
]  # fmt: skip

# Integer state columns of BeliefLQR.
HAVE_WARM, DARE_FAILED_AT, NEWTON_ITERATIONS, DOUBLINGS, REUSED, TABLE_ROW = range(6)

# BeliefLQR.warm_start: name -> (reuse P at an unchanged belief, predict the start when it moved).
# "table" starts from the P table instead (compiled in by BELIEF_LQR_TABLE; neither option).
WARM_STARTS = {"previous": (0, 0), "reuse": (1, 0), "predict": (1, 1), "table": (0, 0)}

_KERNEL_IMPORTS = ("from dcgame.engine.kernels.dense import DARE_FAILED, PREDICT_MAX_RATIO, upper_triangle",)


def lqr_input_lanes(belief, x_hat, K, est, u):
    """x̂ = Σ_i π_i x̂^(i) into est (n, L) and u = −K x̂ into u (m, L)."""
    M = x_hat.shape[0]
    n = x_hat.shape[1]
    m = u.shape[0]
    Lq = u.shape[1]
    for a in range(n):
        for q in range(Lq):
            est[a, q] = 0.0
        for i in range(M):
            for q in range(Lq):
                est[a, q] += belief[i, q] * x_hat[i, a, q]
    for a in range(m):
        for q in range(Lq):
            u[a, q] = 0.0
        for j in range(n):
            for q in range(Lq):
                u[a, q] += K[a, j, q] * est[j, q]
        for q in range(Lq):
            u[a, q] = -u[a, q]


def belief_lqr_workspace(const):
    """Scratch of the warm-started DARE: lane arrays, and the scalar ones of the doubling fallback."""
    A = const[0]
    Lq = LANES  # noqa: F821 - bound in the kernel module
    n = A.shape[1]
    m = const[1].shape[2]
    nu = n * (n + 1) // 2
    iu, ju = upper_triangle(n)  # noqa: F821
    averaged = (np.empty((n, n, Lq)), np.empty((n, m, Lq)), np.empty((n, n, Lq)))
    lanes = (
        np.empty((n, n, Lq)), np.empty((m, n, Lq)), np.empty((n, n, Lq)), np.empty((n, n, Lq)),
        np.empty((nu, nu, Lq)), np.empty((nu, 1, Lq)), np.empty((m, m, Lq)), np.empty((m, n, Lq)),
        np.empty((m, n, Lq)), np.zeros((n, n, Lq)), np.empty((8, Lq)), np.empty(Lq, dtype=np.int64),
        np.empty(Lq, dtype=np.bool_), np.empty(Lq, dtype=np.bool_), np.empty(Lq, dtype=np.bool_),
        np.empty(Lq, dtype=np.bool_), np.empty(Lq), np.empty(Lq, dtype=np.bool_),
    )  # fmt: skip
    single = (
        np.empty((n, n)), np.empty((n, m)), np.empty((n, n)), np.empty((m, m)), np.empty((n, n)),
        np.empty((n, n)), np.empty((m, n)), np.empty((n, n)), np.empty((n, n)), np.empty((nu, nu)),
        np.empty((nu, 1)), np.empty((m, m)), np.empty((m, n)), np.empty((m, n)), np.zeros((n, n)),
    )  # fmt: skip
    gain = (np.empty((m, m, Lq)), np.empty((m, n, Lq)), np.empty((m, n, Lq)), np.empty((8, Lq)),
            np.empty(Lq, dtype=np.int64), np.empty(Lq, dtype=np.bool_))  # fmt: skip
    flags = (np.empty(Lq, dtype=np.bool_), np.empty(Lq, dtype=np.int64), np.empty(Lq, dtype=np.bool_))
    return averaged, lanes, single, gain, flags, iu, ju


def belief_lqr_step(k, mode, belief, x_hat, est, u, K, const, fs, is_, ws):
    """Compiled exact belief LQR: averaged model, warm-started DARE (reuse, predictor), gain, input."""
    A, B, Qm, options, table_P = const
    (A_bar, B_bar, Q_bar), sc, single, gain, flags, iu, ju = ws
    sa, sb, sq, sr, sp, sscr, sK, sAcl, sS, sstein, srhs, swmm, swmn, sBtP, schol = single
    wmm, wmn, BtP, ws8, piv, ok = gain
    have_warm, iters, reuse = flags
    M = A.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    Lq = belief.shape[1]
    Rl = fs[0 : m * m].reshape((m, m, Lq))
    P = fs[m * m : m * m + n * n].reshape((n, n, Lq))
    # Float state after R, P and the failure belief: π where P was accepted, the previous P, its π.
    o_acc = m * m + n * n + M
    o_pprev = o_acc + M
    o_prev = o_pprev + n * n
    allow_reuse = options[0] != 0
    allow_predict = options[1] != 0
    # BELIEF_LQR_HISTORY is folded in at composition (BeliefLQR.compiled_constants): False for
    # "previous", whose kernel then holds none of the reuse/predictor bookkeeping below.
    for a in range(n):
        for j in range(n):
            va = _vfill(0.0)  # noqa: F821
            vq = _vfill(0.0)  # noqa: F821
            for i in range(M):
                bi = _ld1(belief, i)  # noqa: F821
                va = _vaddcm(va, A[i, a, j], bi)  # noqa: F821
                vq = _vaddcm(vq, Qm[i, a, j], bi)  # noqa: F821
            _st(A_bar, a, j, va)  # noqa: F821
            _st(Q_bar, a, j, vq)  # noqa: F821
        for j in range(m):
            vb = _vfill(0.0)  # noqa: F821
            for i in range(M):
                vb = _vaddcm(vb, B[i, a, j], _ld1(belief, i))  # noqa: F821
            _st(B_bar, a, j, vb)  # noqa: F821
    for q in range(Lq):
        have_warm[q] = is_[0, q] != 0
        reuse[q] = False
    if BELIEF_LQR_TABLE:  # noqa: F821 - folded in at composition (BeliefLQR.compiled_constants)
        # Newton starts from the tabulated P(π_k), at the first step too (no doubling from scratch).
        _table_gain_lanes(table_P, is_[5], belief, P)  # noqa: F821
        for q in range(Lq):
            have_warm[q] = True
    if BELIEF_LQR_HISTORY and allow_reuse:  # noqa: F821 - "previous" keeps no history: the path of before
        for q in range(Lq):
            if not have_warm[q]:
                continue
            # P(π) is a function of π: at a belief bitwise equal to the one P was accepted at, keep P.
            same = True
            for i in range(M):
                same = same and belief[i, q] == fs[o_acc + i, q]
            reuse[q] = same
            if same or not allow_predict:
                continue
            # Predictor: the component s of π_k − π_{k−1} along the last step u = π_{k−1} − π_{k−2}.
            # NaN beliefs (no second solve yet, or one failed) make uu NaN, so nothing is predicted.
            uu = 0.0
            du = 0.0
            for i in range(M):
                d = fs[o_acc + i, q] - fs[o_prev + i, q]
                uu += d * d
                du += (belief[i, q] - fs[o_acc + i, q]) * d
            s = du / uu if uu > 0.0 else 0.0
            predict = uu > 0.0 and abs(s) <= PREDICT_MAX_RATIO  # noqa: F821
            for i in range(n):
                for j in range(n):
                    p = P[i, j, q]
                    pp = fs[o_pprev + i * n + j, q]
                    fs[o_pprev + i * n + j, q] = p
                    if predict:
                        P[i, j, q] = p + s * (p - pp)
    _dare_lanes(A_bar, B_bar, Q_bar, Rl, P, have_warm, reuse, iters, sc, iu, ju, sa, sb, sq, sr, sp,  # noqa: F821
                sscr, sK, sAcl, sS, sstein, srhs, swmm, swmn, sBtP, schol)  # fmt: skip
    for q in range(Lq):
        if BELIEF_LQR_HISTORY and reuse[q]:  # noqa: F821
            is_[4, q] += 1
            continue
        failed = False
        if iters[q] > 0:
            is_[2, q] += iters[q]
        else:
            is_[3, q] += 1
            if iters[q] == DARE_FAILED:  # noqa: F821
                failed = True
                if is_[1, q] < 0:
                    is_[1, q] = k
                    for i in range(M):  # the belief at the failure, after R and P
                        fs[m * m + n * n + i, q] = belief[i, q]
        if BELIEF_LQR_HISTORY and allow_reuse:  # noqa: F821
            for i in range(M):  # the beliefs of the last two accepted solves (NaN: none accepted)
                fs[o_prev + i, q] = fs[o_acc + i, q]
                fs[o_acc + i, q] = np.nan if failed else belief[i, q]
        is_[0, q] = 1
    _gain_lanes(A_bar, B_bar, Rl, P, K, wmm, wmn, BtP, ok, ws8, piv)  # noqa: F821
    lqr_input_lanes(belief, x_hat, K, est, u)


@dataclasses.dataclass(frozen=True, eq=False)
class BeliefLQR(ControlLaw):
    """Belief-weighted LQR with the exact DARE every step (R comes per trajectory).

    Parameters
    ----------
    warm_start : {"previous", "reuse", "predict", "table"}
        How the compiled Newton–Kleinman solve of the DARE (eq. riccati_eq at π_k) starts; the
        numpy reference ignores it (it solves from scratch). ``"previous"`` (default): from
        P_{k−1}, every step, as before this option existed. ``"reuse"``: no iteration at all
        when π_k is bitwise equal to the belief at which P_{k−1} was accepted (P_k = P_{k−1}),
        else from P_{k−1}.
        ``"predict"``: as ``"reuse"``, and from P_{k−1} + s·(P_{k−1} − P_{k−2}) when the belief
        moved (see the module notes). ``"table"`` (two-mode plants only): from P(π_k) read off a
        piecewise-Chebyshev table of the exact DARE's P (:func:`dcgame.gaintable.build_gain_table`,
        16 intervals of degree 8, built for the run's weights R when the run is set up), at every
        step including the first; the table only chooses where Newton starts, so the solution is
        still the DARE's to the acceptance test, and a belief that moves by 1e-2 per step (the IMM
        rule) needs about one iteration instead of three. The acceptance test (relative change
        ≤ 1e-11, P positive definite) and the doubling fallback are the same for all four; the
        choices differ in
        rounding only, but the closed loop magnifies rounding: on ``examples/motor.toml`` the
        study tables move by up to 6e-12 relative (docs/engine.md), more than the 1e-12 the
        regression fixtures allow, so the default stays ``"previous"``.
    """

    name: ClassVar[str] = "belief_lqr"
    compiled_step = belief_lqr_step
    compiled_workspace = belief_lqr_workspace
    compiled_functions = (lqr_input_lanes,)
    compiled_imports = _KERNEL_IMPORTS

    # Added with issue 13: left out of study fingerprints at its default, so they do not change.
    warm_start: str = dataclasses.field(default="previous", metadata={"omit_default": True})

    def compiled_constants(self) -> dict[str, bool]:
        """``BELIEF_LQR_HISTORY``: whether the kernel keeps the warm-start history (reuse and
        predictor); ``"previous"`` needs none, so its kernel is compiled without that code.
        ``BELIEF_LQR_TABLE``: whether Newton starts from the P table (``"table"``)."""
        return {
            "BELIEF_LQR_HISTORY": self.warm_start in ("reuse", "predict"),
            "BELIEF_LQR_TABLE": self.warm_start == "table",
        }

    def validate(self, model: Any) -> None:
        if self.warm_start not in WARM_STARTS:
            names = ", ".join(map(repr, WARM_STARTS))
            raise DcgameError(f"control.warm_start: expected one of {names}, got {self.warm_start!r}")
        if self.warm_start == "table" and model.n_modes != 2:
            raise DcgameError(
                f"control.warm_start: 'table' needs a two-mode plant (its P table is a function of π_0), "
                f"this model has {model.n_modes} modes"
            )

    def setup(self, model: Any, run: RunInfo) -> Setup:
        N, n, m, M = run.n_trajectories, model.n_states, model.n_inputs, model.n_modes
        nan = np.full((N, M), np.nan)
        P0 = np.zeros((N, n * n))
        fstate = np.concatenate([run.R.reshape(N, m * m), P0, nan, nan, P0, nan], axis=1)
        istate = np.zeros((N, 6), dtype=np.int64)
        istate[:, DARE_FAILED_AT] = -1
        f64 = np.ascontiguousarray
        options = np.array(WARM_STARTS[self.warm_start], dtype=np.int64)
        if self.warm_start == "table":
            table = _p_table(model, run.R)
            table_P = table.P_coeffs
            istate[:, TABLE_ROW] = table.index_of(run.R)
        else:
            table_P = np.zeros((1, 1, 1, n, n))  # the same argument types for every warm start
        const = (f64(model.A), f64(model.B), f64(model.Q), options, f64(table_P))
        return Setup(const=const, fstate=fstate, istate=istate, data={"model": model, "R": run.R})

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        model, R = setup.data["model"], setup.data["R"]
        try:
            K, _ = belief_gain(belief, model, R)
        except DcgameError:
            # Find the trajectories whose equation broke down, one by one (only on failure).
            failed = []
            for t in range(len(belief)):
                try:
                    belief_gain(belief[t : t + 1], model, R[t : t + 1])
                except DcgameError:
                    failed.append(t)
            t = failed[0] if failed else 0
            raise _breakdown(model, belief[t], R[t], t, k, max(1, len(failed))) from None
        estimate = np.einsum("nm,nmi->ni", belief, x_hat)
        return estimate, -(K @ estimate[..., None])[..., 0], K, state

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        at = istate[:, DARE_FAILED_AT]
        failed = np.flatnonzero(at >= 0)
        if failed.size:
            t = int(failed[np.argmin(at[failed])])  # the earliest failure (the lowest index on a tie)
            model = setup.data["model"]
            offset = model.n_inputs**2 + model.n_states**2
            belief = fstate[t, offset : offset + model.n_modes]
            raise _breakdown(model, belief, setup.data["R"][t], t, int(at[t]), failed.size)
        return {"dare_stats": istate[:, [NEWTON_ITERATIONS, DOUBLINGS, REUSED]].copy()}

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {}


_P_TABLES: dict[bytes, GainTable] = {}
_P_TABLES_LOCK = threading.Lock()


def _p_table(model: Any, R: np.ndarray) -> GainTable:
    """The gain table (its P) of ``model`` for the distinct weights in R, built once per process
    for a model and set of weights: a campaign sets up every chunk with the same ones."""
    unique_R = np.unique(np.asarray(R, dtype=float).reshape(len(R), -1), axis=0)
    parts = (model.A, model.B, model.Q, unique_R)
    key = b"|".join(np.ascontiguousarray(a, dtype=float).tobytes() + repr(a.shape).encode() for a in parts)
    with _P_TABLES_LOCK:
        table = _P_TABLES.get(key)
    if table is None:
        try:
            table = build_gain_table(model, unique_R.reshape(-1, *np.shape(R)[1:]))
        except DcgameError as exc:
            raise DcgameError(
                "control.warm_start: 'table' tabulates P(π) on all of π_0 ∈ [0, 1], and the averaged DARE "
                f"has no stabilising solution somewhere there ({exc}); use another warm start"
            ) from None
        with _P_TABLES_LOCK:
            if len(_P_TABLES) >= 16:
                _P_TABLES.pop(next(iter(_P_TABLES)))
            _P_TABLES[key] = table
    return table


def _breakdown(model: Any, belief: np.ndarray, R: np.ndarray, trajectory: int, step: int, affected: int
               ) -> NumericalBreakdown:  # fmt: skip
    """The error of a DARE without a stabilising solution, with its cause at that belief."""
    field, reason = dare_failure_cause(model, belief, R)
    return NumericalBreakdown(field, "the DARE of the belief LQR has no stabilising solution", trajectory,
                              step, belief, reason, affected)  # fmt: skip


def gain_table_lqr_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def gain_table_lqr_step(k, mode, belief, x_hat, est, u, K, const, fs, is_, ws):
    """Compiled gain-table LQR: K(π) by Clenshaw on the trajectory's table row, then the input."""
    table_K = const[0]
    _table_gain_lanes(table_K, is_[0], belief, K)  # noqa: F821
    lqr_input_lanes(belief, x_hat, K, est, u)


@dataclasses.dataclass(frozen=True, eq=False)
class GainTableLQR(ControlLaw):
    """Belief-weighted LQR with K(π) from an interpolated gain table (two-mode plants).

    Parameters
    ----------
    table : GainTable
        Built by :func:`dcgame.gaintable.build_gain_table` for every R of the batch.
    """

    name: ClassVar[str] = "gain_table_lqr"
    compiled_step = gain_table_lqr_step
    compiled_workspace = gain_table_lqr_workspace
    compiled_functions = (lqr_input_lanes,)

    table: GainTable | None = None

    def validate(self, model: Any) -> None:
        if not isinstance(self.table, GainTable):
            raise DcgameError("control.table: expected a GainTable (dcgame.gaintable.build_gain_table)")
        if model.n_modes != 2:
            raise DcgameError(f"gain_table: only for two-mode plants, this model has {model.n_modes} modes")

    def setup(self, model: Any, run: RunInfo) -> Setup:
        index = self.table.index_of(run.R)
        return Setup(
            const=(np.ascontiguousarray(self.table.K_coeffs),), istate=index[:, None], data={"index": index}
        )

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        index = setup.data["index"]
        K = np.empty((len(belief), *self.table.K_coeffs.shape[-2:]))
        for row in np.unique(index):
            rows = np.flatnonzero(index == row)
            K[rows] = self.table.evaluate(belief[rows, 0], int(row))[0]
        estimate = np.einsum("nm,nmi->ni", belief, x_hat)
        return estimate, -(K @ estimate[..., None])[..., 0], K, state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {}
