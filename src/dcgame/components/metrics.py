"""Metric accumulator component: the paper's Section IV metrics, accumulated step by step.

J_total = Σ_k ‖x_k‖² (diverged steps excluded), E_π = Σ_k TV(π_k, e_{θ_k}), E_K = Σ_k ‖K(π_k) −
K_true(θ_k)‖_F (K_true the LQR gain of the true mode with the trajectory's R), and the per-switch
delay tracker (switch times, the modes before and after, the first k in the segment with
π_{k,θ_k} ≥ threshold, and whether the new mode was already held at k_s − 1: a *pre-held*
switch, :mod:`dcgame.metrics`). Numpy reference: :mod:`dcgame.metrics` (``DelayTracker``,
``belief_error_step``).

State per trajectory, floats: J, E_π, E_K, the S delays (NaN until detected), K_true (M·m·n,
read-only); integers: previous mode, switch count, detected flag, segment start, the modes held
at the previous step (bit i: π_{k−1,i} ≥ threshold), then S switch times, S modes before, S modes
after and S pre-held flags (S = the batch's largest switch count).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from ..controller import true_mode_gains
from ..errors import DcgameError
from ..metrics import DelayTracker, belief_error_step
from .kinds import MetricSet, RunInfo, Setup

__all__ = ["PaperMetrics"]

# Integer state columns (then the switch tables).
PREV_MODE, N_SWITCHES, DETECTED, SEGMENT_START, HELD_MASK = range(5)
_INT_HEAD = 5
#: The held-mode bit mask is one int64: at most this many modes.
MAX_MODES = 62
_FLOAT_HEAD = 3  # J, E_pi, E_K


def paper_metrics_workspace(const):
    """Scratch: one lane vector."""
    return (np.empty(LANES),)  # noqa: F821 - bound in the kernel module


def paper_metrics_step(k, x, mode, belief, K, u, delta, div, const, fs, is_, ws):
    """Compiled accumulators (see the module docstring for the state layout)."""
    threshold, max_sw = const
    acc = ws[0]
    n = x.shape[0]
    M = belief.shape[0]
    m = K.shape[0]
    Lq = x.shape[1]
    kt = 3 + max_sw  # first K_true row
    for q in range(Lq):
        acc[q] = 0.0
    for i in range(n):
        for q in range(Lq):
            acc[q] += x[i, q] * x[i, q]
    for q in range(Lq):
        if div[q] < 0:
            fs[0, q] += acc[q]
    if M == 2:
        for q in range(Lq):
            fs[1, q] += abs(belief[0, q] - (1.0 if mode[q] == 0 else 0.0))
    else:
        for q in range(Lq):
            acc[q] = 0.0
        for i in range(M):
            for q in range(Lq):
                acc[q] += abs(belief[i, q] - (1.0 if mode[q] == i else 0.0))
        for q in range(Lq):
            fs[1, q] += 0.5 * acc[q]
    for q in range(Lq):
        acc[q] = 0.0
    for a in range(m):
        for j in range(n):
            for q in range(Lq):
                d = K[a, j, q] - fs[kt + (mode[q] * m + a) * n + j, q]
                acc[q] += d * d
    for q in range(Lq):
        fs[2, q] += math.sqrt(acc[q])  # noqa: F821 - math is imported in the kernel module
    for q in range(Lq):
        mq = mode[q]
        prev = is_[0, q]
        nsw = is_[1, q]
        if prev >= 0 and mq != prev:
            if nsw < max_sw:
                is_[5 + nsw, q] = k
                is_[5 + max_sw + nsw, q] = prev
                is_[5 + 2 * max_sw + nsw, q] = mq
                is_[5 + 3 * max_sw + nsw, q] = (is_[4, q] >> mq) & 1  # held at k − 1: pre-held
            nsw += 1
            is_[1, q] = nsw
            is_[2, q] = 0
            is_[3, q] = k
        is_[0, q] = mq
        if is_[2, q] == 0 and belief[mq, q] >= threshold:
            if 1 <= nsw <= max_sw:
                fs[3 + nsw - 1, q] = k - is_[3, q]
            is_[2, q] = 1
        held = 0
        for i in range(M):
            if belief[i, q] >= threshold:
                held |= 1 << i
        is_[4, q] = held


@dataclasses.dataclass(frozen=True, eq=False)
class PaperMetrics(MetricSet):
    """J_total, E_π, E_K and per-switch detection delays.

    Parameters
    ----------
    threshold : float
        Detection threshold on π_{k,θ_k}, in (0, 1). Paper preset: 0.99.
    """

    name: ClassVar[str] = "paper"
    compiled_step = paper_metrics_step
    compiled_workspace = paper_metrics_workspace

    threshold: float = 0.99

    def setup(self, model: Any, run: RunInfo) -> Setup:
        N, S = run.n_trajectories, run.max_switches
        if model.n_modes > MAX_MODES:
            raise DcgameError(f"metrics: at most {MAX_MODES} modes, got {model.n_modes}")
        K_true = true_mode_gains(model, run.R)  # (N, M, m, n)
        fstate = np.concatenate(
            [np.zeros((N, _FLOAT_HEAD)), np.full((N, S), np.nan), K_true.reshape(N, -1)], axis=1
        )
        head = np.zeros((N, _INT_HEAD), dtype=np.int64)
        istate = np.concatenate([head, np.full((N, 4 * S), -1, dtype=np.int64)], axis=1)
        istate[:, PREV_MODE] = -1
        istate[:, DETECTED] = 1
        istate[:, HELD_MASK] = 0
        return Setup(const=(float(self.threshold), S), fstate=fstate, istate=istate,
                     data={"K_true": K_true, "max_switches": S})  # fmt: skip

    def reference_state(self, setup: Setup) -> Any:
        N = len(setup.data["K_true"])
        return {"J": np.zeros(N), "E_pi": np.zeros(N), "E_K": np.zeros(N), "held": None,
                "tracker": DelayTracker(N, setup.data["max_switches"], self.threshold)}  # fmt: skip

    def reference_step(self, k, setup, state, x, modes, belief, K, u, delta, alive):
        rows = np.arange(len(modes))
        state["J"] += np.where(alive, np.sum(x * x, axis=1), 0.0)
        state["E_pi"] += belief_error_step(belief, modes)
        state["E_K"] += np.linalg.norm(K - setup.data["K_true"][rows, modes], axis=(-2, -1))
        before = None if state["held"] is None else state["held"][rows, modes]
        state["tracker"].update(k, modes, belief[rows, modes], before)
        state["held"] = belief >= self.threshold
        return state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        tracker = state["tracker"]
        return {
            "J_total": state["J"], "E_pi": state["E_pi"], "E_K": state["E_K"],
            "switch_times": tracker.switch_times, "switch_from": tracker.switch_from,
            "switch_to": tracker.switch_to, "delays": tracker.delays, "n_switches": tracker.n_switches,
            "switch_preheld": tracker.preheld,
        }  # fmt: skip

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        S = setup.data["max_switches"]
        head = _INT_HEAD
        return {
            "J_total": fstate[:, 0].copy(), "E_pi": fstate[:, 1].copy(), "E_K": fstate[:, 2].copy(),
            "delays": fstate[:, 3 : 3 + S].copy(), "n_switches": istate[:, N_SWITCHES].copy(),
            "switch_times": istate[:, head : head + S].copy(),
            "switch_from": istate[:, head + S : head + 2 * S].copy(),
            "switch_to": istate[:, head + 2 * S : head + 3 * S].copy(),
            "switch_preheld": istate[:, head + 3 * S : head + 4 * S] == 1,
        }  # fmt: skip
