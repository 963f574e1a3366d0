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

from ..changedetection.runmetrics import (
    FALSE_ALARM_FIELDS,
    DetectionMetrics,
    detection_metrics_step,
    detection_metrics_workspace,
)
from ..components.kinds import RunInfo, Setup
from ..components.metrics import paper_metrics_step, paper_metrics_workspace

__all__ = [
    "state_cost",
    "control_energy",
    "probe_energy",
    "lq_cost",
    "TraceCosts",
    "trace_costs",
    "COST_FIELDS",
    "FALSE_ALARM_FIELD",
    "CostMetrics",
    "cost_summary",
]

# The result fields (SimulationResult.extra) the CostMetrics component adds.
COST_FIELDS = ("control_energy", "probe_energy", "lq_cost")
#: The false-alarm fields it reports as the ``detection`` metrics do (``n_false_alarms``,
#: ``first_false_alarm``: :class:`dcgame.changedetection.runmetrics.DetectionMetrics`).
FALSE_ALARM_FIELD = FALSE_ALARM_FIELDS[0]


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
    """The detection (paper) metrics' scratch."""
    return detection_metrics_workspace(const[0])


def cost_metrics_step(k, x, mode, belief, K, u, delta, div, const, fs, is_, ws):
    """Compiled: the detection metrics (the paper's accumulators and the false-alarm counter),
    then Σ‖u‖², Σ‖δ‖², Σ xᵀQ_θx + uᵀRu in fs[off : off + 3] (R (m·m) read from fs[off + 3 :]);
    NaN from the step a trajectory diverges."""
    detection_const, Q, off = const
    detection_metrics_step(k, x, mode, belief, K, u, delta, div, detection_const, fs, is_, ws)
    n = x.shape[0]
    m = u.shape[0]
    for q in range(x.shape[1]):
        if div[q] >= 0:
            fs[off, q] = np.nan
            fs[off + 1, q] = np.nan
            fs[off + 2, q] = np.nan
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
                row += fs[off + 3 + a * m + b, q] * u[b, q]
            uru += u[a, q] * row
        fs[off, q] += energy
        fs[off + 1, q] += probe
        fs[off + 2, q] += xqx + uru


@dataclasses.dataclass(frozen=True, eq=False)
class CostMetrics(DetectionMetrics):
    """The paper's metrics (J_total, E_π, E_K, delays) plus what a remedy spends, per trajectory:
    ``control_energy`` Σ_k ‖u_k‖², ``probe_energy`` Σ_k ‖δ_k‖² and ``lq_cost``
    Σ_k x_kᵀQ_{θ_k}x_k + u_kᵀRu_k (u_k the applied input, δ_k the excitation's part of it, Q_{θ_k} the
    true mode's weight, R the trajectory's), reported in ``SimulationResult.extra`` beside the
    false alarms of the ``detection`` metrics it extends (``n_false_alarms``,
    ``first_false_alarm``; :class:`~dcgame.changedetection.runmetrics.DetectionMetrics`).

    A trajectory that diverges gets NaN in the three costs (as in J_total) and ``result.diverged``
    flags it (its false alarms are counted until it diverges): summaries must count it and leave
    it out of medians (:func:`cost_summary`).
    """

    name: ClassVar[str] = "costs"
    compiled_step = cost_metrics_step
    compiled_workspace = cost_metrics_workspace
    compiled_functions = (
        detection_metrics_step,
        detection_metrics_workspace,
        paper_metrics_step,
        paper_metrics_workspace,
    )

    def setup(self, model: Any, run: RunInfo) -> Setup:
        setup = super().setup(model, run)
        N, m = run.n_trajectories, model.n_inputs
        off = setup.fstate.shape[1]
        setup.fstate = np.concatenate([setup.fstate, np.zeros((N, 3)), run.R.reshape(N, m * m)], axis=1)
        setup.const = (setup.const, np.ascontiguousarray(model.Q, dtype=float), off)
        setup.data.update(
            cost_offset=off, Q=np.asarray(model.Q, dtype=float), R=np.asarray(run.R, dtype=float)
        )
        return setup

    def reference_state(self, setup: Setup) -> Any:
        state = super().reference_state(setup)
        N = len(setup.data["K_true"])
        return state | {name: np.zeros(N) for name in COST_FIELDS}

    def reference_step(self, k, setup, state, x, modes, belief, K, u, delta, alive):
        state = super().reference_step(k, setup, state, x, modes, belief, K, u, delta, alive)
        Q, R = setup.data["Q"], setup.data["R"]
        steps = {
            "control_energy": np.sum(u * u, axis=1),
            "probe_energy": np.sum(delta * delta, axis=1),
            "lq_cost": np.einsum("na,nab,nb->n", x, Q[modes], x) + np.einsum("na,nab,nb->n", u, R, u),
        }
        for name, value in steps.items():
            state[name] = np.where(alive, state[name] + value, np.nan)
        return state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return super().reference_finish(setup, state) | {name: state[name].copy() for name in COST_FIELDS}

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        off = setup.data["cost_offset"]
        fields = super().finish(setup, fstate, istate)
        return fields | {name: fstate[:, off + i].copy() for i, name in enumerate(COST_FIELDS)}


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
