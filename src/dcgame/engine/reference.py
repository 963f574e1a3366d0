"""The numpy reference driver: every step as batched array operations over the N trajectories.

Readable, and the oracle the compiled kernels are tested against. It calls each component's
``reference_step`` in the order of docs/protocol.md (see :mod:`dcgame.components.kinds`).

A component's read-only inputs reach it as read-only views (``setflags(write=False)``): its
``Setup.const`` and the arrays of ``Setup.data``, and per step what the contract gives it to read
(θ_k, y_k, u_{k−1} and π_{k−1} for an observer; θ_k and the innovations for a detector; θ_k, π_k
and the observer bank for a control law; …). A write into one raises a one-line
:class:`~dcgame.errors.DcgameError` naming the component and the array, instead of changing the
plant (θ_k), the next step (a constant) or another component's input silently.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..components.kinds import REFERENCE_PARAMETERS, RunInfo, Setup, StepComponent
from ..errors import DcgameError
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
    states = [c.reference_state(s) for c, s in zip(components, setups, strict=True)]
    setups = [_protected_setup(s) for s in setups]  # what a step reads: constants and data
    s_obs, s_det, s_ctl, s_exc, s_met = setups
    N, T = batch.size, batch.horizon
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    x = np.broadcast_to(model.x0, (N, n)).copy()
    x_hat = np.zeros((N, M, n))
    u = np.zeros((N, m))
    belief = detector.initial_belief(run.initial_modes, M)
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
        x_hat, innovation, st_obs = _guarded(observer, k, s_obs, st_obs, y, u, x_hat, belief, loglik)
        extra = {"loglik": loglik} if observer_loglik else {}
        belief, loglik, st_det = _guarded(detector, k, s_det, st_det, innovation, modes, belief, **extra)
        estimate, u, K, st_ctl = _guarded(control, k, s_ctl, st_ctl, modes, belief, x_hat)
        u, delta, st_exc = _guarded(excitation, k, s_exc, st_exc, belief, loglik, x_hat, xi[noise_rows, k], u)
        alive = diverged_at < 0
        st_met = _guarded(metric, k, s_met, st_met, x, modes, belief, K, u, delta, alive)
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


# --------------------------------------------------------------------------------------------
# Read-only inputs


def _read_only(value: Any) -> Any:
    """``value`` with every array (inside tuples, lists and dicts too) replaced by a read-only view."""
    if isinstance(value, np.ndarray):
        view = value.view()
        view.setflags(write=False)
        return view
    if isinstance(value, tuple):
        return tuple(_read_only(v) for v in value)
    if isinstance(value, list):
        return [_read_only(v) for v in value]
    if isinstance(value, dict):
        return {key: _read_only(v) for key, v in value.items()}
    return value


def _protected_setup(setup: Setup) -> Setup:
    """The setup with its constants and data read-only (its initial state stays as it is)."""
    return dataclasses.replace(setup, const=_read_only(setup.const), data=_read_only(setup.data))


def _label(component: StepComponent) -> str:
    cls = type(component)
    return f"{cls.kind} {cls.name!r} ({cls.__qualname__})" if cls.name else f"{cls.kind} {cls.__qualname__}"


# What each kind's reference_step may write into (the rest of its inputs it only reads): the observer
# bank it updates and the log-likelihoods an IMM bank writes, the input an excitation adds to, and a
# detector's keyword ``loglik`` (the observer's, which it returns as its own).
WRITABLE = {"observer": ("x_hat", "loglik"), "excitation": ("u",)}


def _guarded(component: StepComponent, k: int, setup: Setup, state: Any, *args: Any, **keywords: Any) -> Any:
    """``component.reference_step(k, setup, state, *args, **keywords)`` with the inputs it only reads
    as read-only views; a write into one raises one line naming the component and the array."""
    kind = type(component).kind
    names = REFERENCE_PARAMETERS[kind][3:]
    writable = WRITABLE.get(kind, ())
    guarded = [a if name in writable else _read_only(a) for name, a in zip(names, args, strict=True)]
    try:
        return component.reference_step(k, setup, state, *guarded, **keywords)
    except ValueError as exc:
        if "read-only" not in str(exc):
            raise
        which = _which_write(
            component, k, setup, state, dict(zip(names, args, strict=True)), writable, keywords
        )
        raise DcgameError(
            f"{_label(component)}: reference_step wrote into its read-only input {which} at step {k} "
            "(the inputs a component only reads are write-protected; change a copy: np.array(...))"
        ) from None


def _which_write(
    component: StepComponent,
    k: int,
    setup: Setup,
    state: Any,
    arrays: Mapping[str, Any],
    writable: Sequence[str],
    keywords: Mapping[str, Any],
) -> str:
    """Which read-only array the step wrote into: on the error path only, the step is called again
    (on a copy of the state) with one candidate at a time protected and every other array a copy."""
    plain = _writable_setup(setup)
    trials: list[tuple[str, Setup, str | None]] = [(repr(n), plain, n) for n in arrays if n not in writable]
    for i, value in enumerate(setup.const):
        if isinstance(value, np.ndarray):
            const = tuple(_read_only(v) if j == i else v for j, v in enumerate(plain.const))
            trials.append((f"Setup.const[{i}]", dataclasses.replace(plain, const=const), None))
    for key, value in setup.data.items():
        if isinstance(value, np.ndarray):
            data = {**plain.data, key: _read_only(value)}
            trials.append((f"Setup.data[{key!r}]", dataclasses.replace(plain, data=data), None))
    for label, trial, protected in trials:
        args = [_read_only(a) if name == protected else _writable(a) for name, a in arrays.items()]
        try:
            component.reference_step(k, trial, copy.deepcopy(state), *args, **_writable(dict(keywords)))
        except ValueError as exc:
            if "read-only" in str(exc):
                return label
        except Exception:  # noqa: BLE001 - a diagnosis only: try the next candidate
            continue
    return (
        "(one of "
        + ", ".join([*(repr(n) for n in arrays if n not in writable), "Setup.const", "Setup.data"])
        + ")"
    )


def _writable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return np.array(value)
    if isinstance(value, tuple):
        return tuple(_writable(v) for v in value)
    if isinstance(value, list):
        return [_writable(v) for v in value]
    if isinstance(value, dict):
        return {key: _writable(v) for key, v in value.items()}
    return value


def _writable_setup(setup: Setup) -> Setup:
    return dataclasses.replace(setup, const=_writable(setup.const), data=_writable(setup.data))
