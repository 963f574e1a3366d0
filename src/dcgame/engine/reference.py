"""The numpy reference driver: every step as batched array operations over the N trajectories.

Readable, and the oracle the compiled kernels are tested against. It calls each component's
``reference_step`` in the order of docs/protocol.md (see :mod:`dcgame.components.kinds`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..components.kinds import RunInfo, Setup, StepComponent
from ..model import SwitchedLinearModel
from .batches import TrajectoryBatch
from .compiled import batch_seeds
from .results import SimulationResult, allocate_traces, assemble_result

__all__ = ["simulate_reference"]


def simulate_reference(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch,
    components: Sequence[StepComponent],
    setups: Sequence[Setup],
    run: RunInfo,
    traces: bool,
    divergence_bound: float,
) -> SimulationResult:
    """Simulate ``batch`` with (observer, detector, control, excitation, metric) ``components``."""
    observer, detector, control, excitation, metric = components
    s_obs, s_det, s_ctl, s_exc, s_met = setups
    N, T = batch.size, batch.horizon
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    x = np.broadcast_to(model.x0, (N, n)).copy()
    x_hat = np.zeros((N, M, n))
    u = np.zeros((N, m))
    belief = detector.initial_belief(run.initial_modes, M)
    states = [c.reference_state(s) for c, s in zip(components, setups, strict=True)]
    st_obs, st_det, st_ctl, st_exc, st_met = states
    with_beta = isinstance(st_det, dict) and bool(st_det.get("records_beta"))
    record = allocate_traces(N, T, model, with_beta) if traces else None
    diverged_at = np.full(N, -1, dtype=np.int64)
    # The excitation's stream ξ (the dither stream of each noise seed), or zeros if it uses none.
    if getattr(excitation, "uses_dither", False):
        from ..remedies.probing import dither_for_seeds

        xi, noise_rows = dither_for_seeds(batch_seeds(batch), T, m), batch.noise_index
    else:
        xi, noise_rows = np.zeros((1, T, m)), np.zeros(N, dtype=np.int64)

    observer_loglik = bool(getattr(detector, "observer_loglik", False))
    for k in range(T):
        modes = batch.schedules[batch.schedule_index, k]
        runaway = np.flatnonzero((diverged_at < 0) & ~(np.linalg.norm(x, axis=1) <= divergence_bound))
        if runaway.size:
            # Freeze diverged trajectories at a harmless finite state so that nothing overflows.
            diverged_at[runaway] = k
            x[runaway], x_hat[runaway], u[runaway] = 0.0, 0.0, 0.0
        y = (model.C[modes] @ x[..., None])[..., 0] + batch.v[batch.noise_index, k]
        # The observer sees π_{k−1} and may write its own innovation log-likelihoods (the IMM's).
        loglik = np.full((N, M), np.nan)
        x_hat, innovation, st_obs = observer.reference_step(k, s_obs, st_obs, y, u, x_hat, belief, loglik)
        if observer_loglik:
            belief, loglik, st_det = detector.reference_step(
                k, s_det, st_det, innovation, modes, belief, loglik=loglik
            )
        else:
            belief, loglik, st_det = detector.reference_step(k, s_det, st_det, innovation, modes, belief)
        estimate, u, K, st_ctl = control.reference_step(k, s_ctl, st_ctl, modes, belief, x_hat)
        u, delta, st_exc = excitation.reference_step(
            k, s_exc, st_exc, belief, loglik, x_hat, xi[noise_rows, k], u
        )
        st_met = metric.reference_step(k, s_met, st_met, x, modes, belief, K, u, delta, diverged_at < 0)
        if record is not None:
            for name, value in (
                ("state", x), ("input", u), ("estimate", estimate), ("belief", belief),
                ("loglik", loglik), ("gain", K), ("mode", modes),
            ):  # fmt: skip
                record[name][:, k] = value
            if with_beta:
                record["beta"][:, k] = st_det["beta"]
        x = (model.A[modes] @ x[..., None])[..., 0] + (model.B[modes] @ u[..., None])[..., 0]
        x += batch.w[batch.noise_index, k]

    fields: dict = {}
    for component, setup, state in zip(
        components, setups, (st_obs, st_det, st_ctl, st_exc, st_met), strict=True
    ):
        fields.update(component.reference_finish(setup, state))
    return assemble_result(N, fields, diverged_at, record)
