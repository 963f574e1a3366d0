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

from typing import NamedTuple

import numpy as np

__all__ = ["state_cost", "control_energy", "probe_energy", "lq_cost", "TraceCosts", "trace_costs"]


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
