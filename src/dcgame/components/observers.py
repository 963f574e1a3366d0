"""Observer bank component: one mode-conditioned Kalman observer per mode (paper eq. mode_observer).

For each mode i, x̂⁻ = A_i x̂ + B_i u_{k−1}, r^(i)_k = y_k − C_i x̂⁻, x̂ = x̂⁻ + L_{i,k} r^(i)_k, with
the data-independent gains L_{i,k} precomputed once per (model, horizon) by
:func:`dcgame.observers.kalman_gain_sequence` (docs/protocol.md: x̂_0 = 0, P_0 = I, kept until they
converge) or given as a sequence (T_c, M, n, p); step k uses entry min(k, T_c − 1).

State: the x̂ bank is the driver's (it is reset on divergence); the component carries nothing.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from typing import Any, ClassVar

import numpy as np

from ..errors import DcgameError
from ..observers import gain_at, kalman_gain_sequence, observer_step
from .kinds import ObserverBank, RunInfo, Setup

__all__ = ["KalmanBank", "checked_gains", "default_gain_sequence"]

_GAIN_CACHE: OrderedDict[tuple, np.ndarray] = OrderedDict()
_GAIN_CACHE_SIZE = 16
_GAIN_CACHE_LOCK = threading.Lock()


def default_gain_sequence(model: Any, horizon: int) -> np.ndarray:
    """The default observer gains, :func:`kalman_gain_sequence` of ``model`` for ``horizon``
    steps (kept until they converge), computed once per plant and horizon in this process.

    A campaign sets up every chunk with the same plant; the recursion (T small matrix steps per
    call, about 17 ms for the paper's T = 600) is then repeated for nothing. The cache is keyed
    by the bytes of A, C, Σ_w, Σ_v (all the recursion reads) and T, so an equal plant built
    anew hits it and a changed one misses; each caller gets its own writable copy.
    """
    arrays = (model.A, model.C, model.W, model.V)
    key = (int(horizon), *((a.shape, a.dtype.str, a.tobytes()) for a in arrays))
    with _GAIN_CACHE_LOCK:
        cached = _GAIN_CACHE.get(key)
        if cached is not None:
            _GAIN_CACHE.move_to_end(key)
            return cached.copy()
    # C order, as every later (cached) call returns it: the numpy path's matrix products follow
    # the operands' memory layout, so a first call in another layout would differ in the last bits.
    gains = np.ascontiguousarray(kalman_gain_sequence(model, horizon, converged_rtol=1e-15))
    with _GAIN_CACHE_LOCK:
        _GAIN_CACHE[key] = gains.copy()
        while len(_GAIN_CACHE) > _GAIN_CACHE_SIZE:
            _GAIN_CACHE.popitem(last=False)
    return gains


def kalman_bank_workspace(const):
    """Scratch of the compiled step: the predicted state of one mode, (n, LANES)."""
    A = const[0]
    return (np.empty((A.shape[1], LANES)),)  # noqa: F821 - bound in the kernel module


def kalman_bank_step(k, y, u, x_hat, r, belief, loglik, const, fs, is_, ws):
    """Compiled observer bank: x̂^(i) (M, n, L) in place, innovations r (M, p, L); π_{k−1} and
    log 𝓛 are not used (the gains do not depend on the data)."""
    A, B, C, gains = const
    x_pred = ws[0]
    M = A.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    p = C.shape[1]
    Tc = gains.shape[0]
    kg = k if k < Tc else Tc - 1
    for i in range(M):
        for a in range(n):
            sv = _vfill(0.0)  # noqa: F821
            for j in range(n):
                sv = _vaddcm(sv, A[i, a, j], _ld(x_hat, i, j))  # noqa: F821
            vu = _vfill(0.0)  # noqa: F821
            for j in range(m):
                vu = _vaddcm(vu, B[i, a, j], _ld1(u, j))  # noqa: F821
            _st1(x_pred, a, _vadd(sv, vu))  # noqa: F821
        for a in range(p):
            sv = _vfill(0.0)  # noqa: F821
            for j in range(n):
                sv = _vaddcm(sv, C[i, a, j], _ld1(x_pred, j))  # noqa: F821
            _st(r, i, a, _vsub(_ld1(y, a), sv))  # noqa: F821
        for a in range(n):
            sv = _vfill(0.0)  # noqa: F821
            for j in range(p):
                sv = _vaddcm(sv, gains[kg, i, a, j], _ld(r, i, j))  # noqa: F821
            _st(x_hat, i, a, _vadd(_ld1(x_pred, a), sv))  # noqa: F821


def checked_gains(gains: Any, model: Any) -> np.ndarray:
    """Observer gains as a finite float array (T_c ≥ 1, M, n, p), or :class:`DcgameError`."""
    want = (model.n_modes, model.n_states, model.n_outputs)
    array = np.asarray(gains, dtype=float)
    if array.ndim != 4 or array.shape[1:] != want or array.shape[0] < 1:
        raise DcgameError(
            f"observer_gains: expected shape (T_c >= 1, {want[0]}, {want[1]}, {want[2]}), got {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise DcgameError("observer_gains: contains non-finite values")
    return array


@dataclasses.dataclass(frozen=True, eq=False)
class KalmanBank(ObserverBank):
    """The bank of mode-conditioned observers with precomputed gains.

    Parameters
    ----------
    gains : array (T_c, M, n, p), optional
        Observer gain sequence; default the time-varying Kalman filters of docs/protocol.md.
    """

    name: ClassVar[str] = "kalman"
    compiled_step = kalman_bank_step
    compiled_workspace = kalman_bank_workspace

    gains: np.ndarray | None = None

    def validate(self, model: Any) -> None:
        if self.gains is not None:
            checked_gains(self.gains, model)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        if self.gains is None:
            gains = default_gain_sequence(model, run.horizon)
        else:
            gains = checked_gains(self.gains, model)
        f64 = np.ascontiguousarray
        return Setup(const=(f64(model.A), f64(model.B), f64(model.C), f64(gains)), data={"gains": gains})

    def reference_step(self, k, setup, state, y, u, x_hat, belief, loglik):
        """x̂ bank (N, M, n) and innovations (N, M, p) after y_k (N, p) with u_{k−1} (N, m);
        π_{k−1} ``belief`` and ``loglik`` are not used."""
        model_A, model_B, model_C, _ = setup.const
        x_hat, innovation = observer_step(
            x_hat, u, y, model_A, model_B, model_C, gain_at(setup.data["gains"], k)
        )
        return x_hat, innovation, state
