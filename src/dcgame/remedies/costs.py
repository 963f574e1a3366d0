"""What a remedy spends, from per-step traces: state cost, control energy, probing energy, LQ cost.

All take traces with time on the second axis, as ``simulate(..., traces=True)`` records them
(``state`` (N, T, n), ``input`` (N, T, m), ``mode`` (N, T)), and return one number per
trajectory (N,):

- state cost J_total = Σ_k ‖x_k‖² (the paper's realised cost);
- control energy Σ_k ‖u_k‖²;
- probing energy Σ_k ‖δ_k‖², δ_k the part of u_k the remedy added (δ_k = σ_kξ_k for dither);
- LQ cost Σ_k x_kᵀQ_{θ_k}x_k + u_kᵀRu_k, with the true mode's weight Q_{θ_k} (the cost the
  MJLS controller is optimal for).

A diverged trajectory (``diverged_at`` ≥ 0) gets NaN in every cost, and :func:`trace_costs`
reports it in ``diverged``, so a summary can count it and leave it out of medians rather than
take a median of NaNs.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, NamedTuple

import numpy as np

from ..components.kinds import RunInfo, Setup
from ..components.metrics import PaperMetrics, paper_metrics_step, paper_metrics_workspace

__all__ = [
    "state_cost",
    "control_energy",
    "probe_energy",
    "lq_cost",
    "TraceCosts",
    "trace_costs",
    "COST_FIELDS",
    "FALSE_ALARM_FIELD",
    "false_alarm_step",
    "CostMetrics",
    "cost_summary",
]

# The result fields (SimulationResult.extra) the CostMetrics component adds.
COST_FIELDS = ("control_energy", "probe_energy", "lq_cost")
#: The detection field CostMetrics adds beside them: false alarms counted as
#: :mod:`dcgame.changedetection.metrics` defines them (a float count, NaN for a diverged run).
FALSE_ALARM_FIELD = "false_alarms"
# Integer state of the false-alarm counter: decided mode d_{k-1}, step it was adopted, last
# switch, θ_{k-1}.
_FA_D, _FA_ADOPTED, _FA_SWITCH, _FA_PREV = range(4)


def _flag(values: np.ndarray, diverged_at: np.ndarray | None) -> np.ndarray:
    if diverged_at is None:
        return values
    return np.where(np.asarray(diverged_at) >= 0, np.nan, values)


def _valid(traces: np.ndarray, diverged_at: np.ndarray | None) -> np.ndarray:
    """Zero the steps of diverged trajectories (possibly uninitialised memory) before summing."""
    if diverged_at is None:
        return traces
    bad = np.asarray(diverged_at) >= 0
    return np.where(bad.reshape(-1, *([1] * (traces.ndim - 1))), 0.0, traces)


def state_cost(state: np.ndarray, diverged_at: np.ndarray | None = None) -> np.ndarray:
    """Σ_k ‖x_k‖² for states (N, T, n) → (N,)."""
    x = _valid(state, diverged_at)
    return _flag(np.einsum("nta,nta->n", x, x), diverged_at)


def control_energy(inputs: np.ndarray, diverged_at: np.ndarray | None = None) -> np.ndarray:
    """Σ_k ‖u_k‖² for inputs (N, T, m) → (N,)."""
    u = _valid(inputs, diverged_at)
    return _flag(np.einsum("nta,nta->n", u, u), diverged_at)


def probe_energy(probe: np.ndarray, diverged_at: np.ndarray | None = None) -> np.ndarray:
    """Σ_k ‖δ_k‖² for probes (N, T, m) → (N,)."""
    return control_energy(probe, diverged_at)


def lq_cost(
    state: np.ndarray,
    inputs: np.ndarray,
    mode: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    diverged_at: np.ndarray | None = None,
) -> np.ndarray:
    """Σ_k x_kᵀQ_{θ_k}x_k + u_kᵀRu_k.

    Parameters
    ----------
    state : array (N, T, n)
    inputs : array (N, T, m)
    mode : array (N, T) of int
        θ_k.
    Q : array (M, n, n)
    R : array (N, m, m) or (m, m)
    diverged_at : array (N,) of int, optional

    Returns
    -------
    array (N,)
    """
    x = _valid(state, diverged_at)
    u = _valid(inputs, diverged_at)
    mode = np.where(np.asarray(diverged_at)[:, None] >= 0, 0, mode) if diverged_at is not None else mode
    R = np.broadcast_to(R, (len(u), *np.shape(R)[-2:]))
    state_part = np.einsum("nta,ntab,ntb->n", x, Q[mode], x)
    input_part = np.einsum("nta,nab,ntb->n", u, R, u)
    return _flag(state_part + input_part, diverged_at)


class TraceCosts(NamedTuple):
    """The four costs (N,) and the divergence flag (N,) of a batch."""

    state_cost: np.ndarray
    control_energy: np.ndarray
    probe_energy: np.ndarray
    lq_cost: np.ndarray
    diverged: np.ndarray


def trace_costs(
    traces: dict[str, np.ndarray],
    Q: np.ndarray,
    R: np.ndarray,
    probe: np.ndarray | None = None,
    diverged_at: np.ndarray | None = None,
) -> TraceCosts:
    """All four costs from a traces dict with ``state``, ``input``, ``mode`` (engine layout).

    ``probe`` (N, T, m) defaults to zeros (no remedy). A trajectory whose traces hold a
    non-finite value counts as diverged even without ``diverged_at``.
    """
    state, inputs, mode = traces["state"], traces["input"], traces["mode"]
    N = len(state)
    if probe is None:
        probe = np.zeros_like(inputs)
    finite = np.all(np.isfinite(state), axis=(1, 2)) & np.all(np.isfinite(inputs), axis=(1, 2))
    flagged = ~finite if diverged_at is None else (~finite | (np.asarray(diverged_at) >= 0))
    at = np.where(flagged, 0, -1) if N else np.zeros(0, dtype=int)
    return TraceCosts(
        state_cost(state, at),
        control_energy(inputs, at),
        probe_energy(probe, at),
        lq_cost(state, inputs, mode, Q, R, at),
        flagged,
    )


# The step component: the paper's metrics plus what a remedy spends, accumulated on the fly.


def cost_metrics_workspace(const):
    """The paper metrics' scratch."""
    return paper_metrics_workspace(const[0])


def cost_metrics_step(k, x, mode, belief, K, u, delta, div, const, fs, is_, ws):
    """Compiled: the paper's accumulators, then Σ‖u‖², Σ‖δ‖², Σ xᵀQ_θx + uᵀRu and the false-alarm
    count in fs[off : off + 4] (R (m·m) read from fs[off + 4 :]); NaN from the step a trajectory
    diverges. The false-alarm counter's integers (d_{k−1}, its adoption step, the last switch,
    θ_{k−1}) are is_[ioff : ioff + 4]."""
    paper_const, Q, off, ioff, threshold = const
    paper_metrics_step(k, x, mode, belief, K, u, delta, div, paper_const, fs, is_, ws)
    n = x.shape[0]
    m = u.shape[0]
    M = belief.shape[0]
    for q in range(x.shape[1]):
        if div[q] >= 0:
            fs[off, q] = np.nan
            fs[off + 1, q] = np.nan
            fs[off + 2, q] = np.nan
            fs[off + 3, q] = np.nan
            continue
        energy = 0.0
        probe = 0.0
        for a in range(m):
            energy += u[a, q] * u[a, q]
            probe += delta[a, q] * delta[a, q]
        theta = mode[q]
        xqx = 0.0
        for a in range(n):
            row = 0.0
            for b in range(n):
                row += Q[theta, a, b] * x[b, q]
            xqx += x[a, q] * row
        uru = 0.0
        for a in range(m):
            row = 0.0
            for b in range(m):
                row += fs[off + 4 + a * m + b, q] * u[b, q]
            uru += u[a, q] * row
        fs[off, q] += energy
        fs[off + 1, q] += probe
        fs[off + 2, q] += xqx + uru
        # False alarms (dcgame.changedetection.metrics): d_{k−1} = θ_k, d_k ≠ θ_k, and no switch
        # after d_{k−1} was adopted.
        if is_[ioff, q] < 0:  # step 0: d_{−1} = θ_0, adopted before step 0, no switch yet
            is_[ioff, q] = theta
            is_[ioff + 1, q] = -1
            is_[ioff + 2, q] = -1
        elif theta != is_[ioff + 3, q]:
            is_[ioff + 2, q] = k
        is_[ioff + 3, q] = theta
        d = is_[ioff, q]
        new = d
        if belief[d, q] < threshold:
            for i in range(M):
                if belief[i, q] >= threshold:
                    new = i
                    break
        if d == theta and new != theta and is_[ioff + 2, q] <= is_[ioff + 1, q]:
            fs[off + 3, q] += 1.0
        if new != d:
            is_[ioff + 1, q] = k
        is_[ioff, q] = new


def false_alarm_step(
    k: int, state: dict[str, np.ndarray], modes: np.ndarray, belief: np.ndarray, threshold: float
) -> np.ndarray:
    """One step of the false-alarm counter (numpy reference), in place on ``state``.

    The definition of :mod:`dcgame.changedetection.metrics`: the detector holds mode i when
    π_{k,i} ≥ c; the decided mode d_k is the mode last held (kept while it is held, else the lowest
    held index, else unchanged), d_{−1} = θ_0; step k is a false alarm when d_{k−1} = θ_k ≠ d_k and
    no switch happened after d_{k−1} was adopted.

    Parameters
    ----------
    k : int
    state : dict
        ``d``, ``adopted``, ``last_switch``, ``prev`` (N,) int arrays (``d`` = −1 before step 0).
    modes : array (N,) of int
        θ_k.
    belief : array (N, M)
        π_k.
    threshold : float
        c.

    Returns
    -------
    array (N,) of bool
        Whether step k is a false alarm.
    """
    rows = np.arange(len(modes))
    first = state["d"] < 0
    state["d"] = np.where(first, modes, state["d"])
    state["adopted"] = np.where(first, -1, state["adopted"])
    state["last_switch"] = np.where(
        ~first & (modes != state["prev"]), k, np.where(first, -1, state["last_switch"])
    )
    state["prev"] = modes.copy()
    d = state["d"]
    holds = belief >= threshold
    new = np.where(holds[rows, d], d, np.where(holds.any(axis=1), np.argmax(holds, axis=1), d))
    alarm = (d == modes) & (new != modes) & (state["last_switch"] <= state["adopted"])
    state["adopted"] = np.where(new != d, k, state["adopted"])
    state["d"] = new
    return alarm


@dataclasses.dataclass(frozen=True, eq=False)
class CostMetrics(PaperMetrics):
    """The paper's metrics (J_total, E_π, E_K, delays) plus what a remedy spends, per trajectory:
    ``control_energy`` Σ_k ‖u_k‖², ``probe_energy`` Σ_k ‖δ_k‖² and ``lq_cost``
    Σ_k x_kᵀQ_{θ_k}x_k + u_kᵀRu_k (u_k the applied input, δ_k the excitation's part of it, Q_{θ_k} the
    true mode's weight, R the trajectory's), and ``false_alarms``, the number of false alarms of
    the belief at the threshold (:func:`false_alarm_step`), reported in ``SimulationResult.extra``.

    A trajectory that diverges gets NaN in all four (as in J_total), and ``result.diverged`` flags
    it: summaries must count it and leave it out of medians (:func:`cost_summary`).
    """

    name: ClassVar[str] = "costs"
    compiled_step = cost_metrics_step
    compiled_workspace = cost_metrics_workspace
    compiled_functions = (paper_metrics_step, paper_metrics_workspace)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        setup = super().setup(model, run)
        N, m = run.n_trajectories, model.n_inputs
        off = setup.fstate.shape[1]
        ioff = setup.istate.shape[1]
        setup.fstate = np.concatenate([setup.fstate, np.zeros((N, 4)), run.R.reshape(N, m * m)], axis=1)
        setup.istate = np.concatenate([setup.istate, np.full((N, 4), -1, dtype=np.int64)], axis=1)
        setup.const = (
            setup.const,
            np.ascontiguousarray(model.Q, dtype=float),
            off,
            ioff,
            float(self.threshold),
        )
        setup.data.update(offset=off, Q=np.asarray(model.Q, dtype=float), R=np.asarray(run.R, dtype=float))
        return setup

    def reference_state(self, setup: Setup) -> Any:
        state = super().reference_state(setup)
        N = len(setup.data["K_true"])
        counter = {name: np.full(N, -1, dtype=np.int64) for name in ("d", "adopted", "last_switch", "prev")}
        return state | {name: np.zeros(N) for name in (*COST_FIELDS, FALSE_ALARM_FIELD)} | {"fa": counter}

    def reference_step(self, k, setup, state, x, modes, belief, K, u, delta, alive):
        state = super().reference_step(k, setup, state, x, modes, belief, K, u, delta, alive)
        Q, R = setup.data["Q"], setup.data["R"]
        steps = {
            "control_energy": np.sum(u * u, axis=1),
            "probe_energy": np.sum(delta * delta, axis=1),
            "lq_cost": np.einsum("na,nab,nb->n", x, Q[modes], x) + np.einsum("na,nab,nb->n", u, R, u),
            FALSE_ALARM_FIELD: false_alarm_step(k, state["fa"], modes, belief, self.threshold).astype(float),
        }
        for name, value in steps.items():
            state[name] = np.where(alive, state[name] + value, np.nan)
        return state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        names = (*COST_FIELDS, FALSE_ALARM_FIELD)
        return super().reference_finish(setup, state) | {name: state[name].copy() for name in names}

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        off = setup.data["offset"]
        fields = super().finish(setup, fstate, istate)
        names = (*COST_FIELDS, FALSE_ALARM_FIELD)
        return fields | {name: fstate[:, off + i].copy() for i, name in enumerate(names)}


def cost_summary(values: np.ndarray, diverged: np.ndarray) -> dict[str, float | int]:
    """Median and mean of a per-trajectory cost over the runs that did not diverge, with the
    count of diverged runs: a diverged run is counted, never a NaN in a median.

    Parameters
    ----------
    values : array (N,)
    diverged : array (N,) of bool

    Returns
    -------
    dict with ``median``, ``mean`` (NaN if every run diverged), ``n`` (runs used), ``n_diverged``.
    """
    values = np.asarray(values, dtype=float)
    bad = np.asarray(diverged, dtype=bool) | ~np.isfinite(values)
    kept = values[~bad]
    return {
        "median": float(np.median(kept)) if kept.size else float("nan"),
        "mean": float(np.mean(kept)) if kept.size else float("nan"),
        "n": int(kept.size),
        "n_diverged": int(np.sum(bad)),
    }
