"""The one simulation engine: a batch of trajectories advanced in lock-step.

Each step k follows DESIGN §2 exactly:

    y_k = C_{θ_k} x_k + v_k → observer bank → tempered belief update → u_k = −K(π_k) x̂_k
    → record ‖x_k‖², π_{k,θ_k}, ‖K(π_k) − K_true(θ_k)‖_F → x_{k+1} = A_{θ_k}x_k + B_{θ_k}u_k + w_k

Any mix of schedules, r_s (or full R), β and noise seeds can share one batch. A single run is a
batch of one. Reductions (costs, delays, E_π, E_K) are accumulated step by step, so memory is
O(N) plus the noise of the batch; full traces are recorded only when asked for. The compiled
path advances time in blocks with all state carried between them, and a
:class:`StreamingBatch` generates its schedules and noise block by block, so a long horizon
needs memory O(N + block), not O(N·T).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .controller import belief_gain, true_mode_gains
from .detector import (
    BetaPolicy,
    DetectorConfig,
    GaussianLikelihood,
    initial_belief,
    predict_belief,
    tempered_update,
)
from .errors import DcgameError
from .gaintable import GainTable
from .metrics import DelayTracker, aggregate_delay, belief_error_step
from .model import SwitchedLinearModel
from .noise import NoiseStream
from .observers import gain_at, kalman_gain_sequence, observer_step
from .schedules import Schedule

__all__ = [
    "TrajectoryBatch",
    "StreamingBatch",
    "SimulationResult",
    "simulate",
    "TRACE_NAMES",
    "LANES_MIN_STEPS",
]

# From this much work in one call the lanes kernel's longer first compilation (~25 s against
# ~10 s, once per installation) pays for itself; below it the scalar kernel is used.
LANES_MIN_STEPS = 4_000_000

TRACE_NAMES = ("state", "input", "estimate", "belief", "loglik", "gain", "mode")


@dataclass(frozen=True)
class TrajectoryBatch:
    """N trajectories to simulate together.

    Schedules and noise realisations are stored once and referenced by index, because many
    trajectories share them (every r_s of a seed sees the same noise).

    Parameters
    ----------
    schedules : array (S, T) of int
        Distinct mode sequences θ_0..θ_{T-1}.
    schedule_index : array (N,) of int
        Row of ``schedules`` used by each trajectory.
    w : array (Z, T, n)
        Distinct process-noise sequences.
    v : array (Z, T, p)
        Distinct measurement-noise sequences (paired with ``w``).
    noise_index : array (N,) of int
        Row of ``w``/``v`` used by each trajectory.
    R : array (N, m, m)
        Control weight of each trajectory (R = r_s·I in the paper).
    beta : array (N,)
        Detector sensitivity β > 0 of each trajectory.
    """

    schedules: np.ndarray
    schedule_index: np.ndarray
    w: np.ndarray
    v: np.ndarray
    noise_index: np.ndarray
    R: np.ndarray
    beta: np.ndarray

    @property
    def size(self) -> int:
        """N, the number of trajectories."""
        return len(self.beta)

    @property
    def horizon(self) -> int:
        """T, the number of steps."""
        return self.schedules.shape[1]

    def initial_modes(self) -> np.ndarray:
        """θ_0 of each trajectory, (N,)."""
        return self.schedules[self.schedule_index, 0]

    def max_switches(self) -> int:
        """The largest number of switches of any schedule."""
        return int(np.max(np.sum(self.schedules[:, 1:] != self.schedules[:, :-1], axis=1), initial=0))

    def schedule_block(self, start: int, stop: int) -> np.ndarray:
        """θ for steps start..stop-1 of every distinct schedule, (S, stop-start)."""
        return self.schedules[:, start:stop]

    def noise_blocks(self):
        """A callable giving (w, v) for steps start..stop-1, (Z, ·, n) and (Z, ·, p)."""
        return lambda start, stop: (self.w[:, start:stop], self.v[:, start:stop])

    def validate(self, model: SwitchedLinearModel) -> None:
        """Raise :class:`DcgameError` if shapes or values do not fit ``model``."""
        _validate_indices(self)
        N, T = self.size, self.horizon
        n, m, p = model.n_states, model.n_inputs, model.n_outputs
        checks = [
            ("schedule_index", self.schedule_index.shape, (N,)),
            ("noise_index", self.noise_index.shape, (N,)),
            ("R", self.R.shape, (N, m, m)),
            ("w", self.w.shape[1:], (T, n)),
            ("v", self.v.shape[1:], (T, p)),
        ]
        for name, got, want in checks:
            if tuple(got) != want:
                raise DcgameError(f"batch.{name}: expected shape {want}, got {tuple(got)}")
        if self.w.shape[0] != self.v.shape[0]:
            raise DcgameError("batch.v: expected as many noise rows as batch.w")
        if np.any(self.schedules < 0) or np.any(self.schedules >= model.n_modes):
            raise DcgameError(f"batch.schedules: modes must lie in 0..{model.n_modes - 1}")
        _validate_weights(self.R, self.beta)
        for name, index, rows in (
            ("schedule_index", self.schedule_index, len(self.schedules)),
            ("noise_index", self.noise_index, len(self.w)),
        ):
            if N and (index.min() < 0 or index.max() >= rows):
                raise DcgameError(f"batch.{name}: indices must lie in 0..{rows - 1}")


def _validate_indices(batch: TrajectoryBatch | StreamingBatch) -> None:
    """Integer index arrays, one β per trajectory, at least one trajectory and one step."""
    N = len(batch.beta)
    if N < 1:
        raise DcgameError("batch: expected at least one trajectory")
    if np.shape(batch.beta) != (N,):
        raise DcgameError(f"batch.beta: expected shape ({N},), got {np.shape(batch.beta)}")
    if batch.horizon < 1:
        raise DcgameError(f"horizon: expected a positive integer, got {batch.horizon}")
    arrays = [("schedule_index", batch.schedule_index), ("noise_index", batch.noise_index)]
    if isinstance(batch, TrajectoryBatch):
        arrays.append(("schedules", batch.schedules))
    for name, array in arrays:
        if not np.issubdtype(np.asarray(array).dtype, np.integer):
            raise DcgameError(f"batch.{name}: expected integers, got dtype {np.asarray(array).dtype}")


def _validate_weights(R: np.ndarray, beta: np.ndarray) -> None:
    if not np.all(np.isfinite(beta)) or np.any(beta <= 0):
        raise DcgameError("batch.beta: expected finite values > 0")
    if not np.all(np.isfinite(R)):
        raise DcgameError("batch.R: contains non-finite values")
    if np.any(np.linalg.eigvalsh(0.5 * (R + np.swapaxes(R, -1, -2))) <= 0):
        raise DcgameError("batch.R: expected positive definite control weights (r_s > 0)")


@dataclass(frozen=True)
class StreamingBatch:
    """Like :class:`TrajectoryBatch`, but schedules and noise are produced block by block.

    For long horizons: the schedules are :class:`~dcgame.schedules.Schedule` objects and the
    noise comes from seeds through :class:`~dcgame.noise.NoiseStream`, giving exactly the
    numbers a :class:`TrajectoryBatch` built from the same seeds would hold, without storing
    O(T) arrays. Compiled backend only (the numpy reference path materialises it).

    Parameters
    ----------
    schedules : tuple of Schedule
    schedule_index : array (N,) of int
    seeds : tuple of int
        Noise seeds, one per noise row.
    noise_index : array (N,) of int
    R : array (N, m, m)
    beta : array (N,)
    horizon : int
    """

    schedules: tuple[Schedule, ...]
    schedule_index: np.ndarray
    seeds: tuple[int, ...]
    noise_index: np.ndarray
    R: np.ndarray
    beta: np.ndarray
    horizon: int

    @property
    def size(self) -> int:
        """N, the number of trajectories."""
        return len(self.beta)

    def initial_modes(self) -> np.ndarray:
        """θ_0 of each trajectory, (N,)."""
        first = np.array([s.modes_block(0, 1)[0] for s in self.schedules], dtype=np.int64)
        return first[self.schedule_index]

    def max_switches(self) -> int:
        """The largest number of switches of any schedule."""
        return max((s.count_switches(self.horizon) for s in self.schedules), default=0)

    def schedule_block(self, start: int, stop: int) -> np.ndarray:
        """θ for steps start..stop-1 of every schedule, (S, stop-start)."""
        return np.stack([s.modes_block(start, stop) for s in self.schedules]).astype(np.int64)

    def noise_blocks_for(self, model: SwitchedLinearModel):
        """A callable giving (w, v) for consecutive blocks, drawn on demand from the seeds."""
        return NoiseStream(self.seeds, model.W, model.V, self.horizon).block

    def materialise(self, model: SwitchedLinearModel) -> TrajectoryBatch:
        """The equivalent :class:`TrajectoryBatch` (memory O(T))."""
        from .noise import noise_for_seeds

        w, v = noise_for_seeds(self.seeds, model.W, model.V, self.horizon)
        return TrajectoryBatch(
            schedules=np.stack([s.modes(self.horizon) for s in self.schedules]).astype(np.int64),
            schedule_index=self.schedule_index, w=w, v=v, noise_index=self.noise_index,
            R=self.R, beta=self.beta,
        )  # fmt: skip

    def validate(self, model: SwitchedLinearModel) -> None:
        """Raise :class:`DcgameError` if shapes or values do not fit ``model``."""
        _validate_indices(self)
        if any(int(s) != s or s < 0 for s in self.seeds):
            raise DcgameError(f"batch.seeds: expected integers >= 0, got {list(self.seeds)}")
        N, m = self.size, model.n_inputs
        if int(self.horizon) != self.horizon or self.horizon <= 0:
            raise DcgameError(f"horizon: expected a positive integer, got {self.horizon}")
        for name, got, want in (
            ("schedule_index", self.schedule_index.shape, (N,)),
            ("noise_index", self.noise_index.shape, (N,)),
            ("R", self.R.shape, (N, m, m)),
        ):
            if tuple(got) != want:
                raise DcgameError(f"batch.{name}: expected shape {want}, got {tuple(got)}")
        for i, schedule in enumerate(self.schedules):
            if schedule.max_mode() >= model.n_modes:
                raise DcgameError(f"batch.schedules[{i}]: modes must lie in 0..{model.n_modes - 1}")
        _validate_weights(self.R, self.beta)
        for name, index, rows in (
            ("schedule_index", self.schedule_index, len(self.schedules)),
            ("noise_index", self.noise_index, len(self.seeds)),
        ):
            if N and (index.min() < 0 or index.max() >= rows):
                raise DcgameError(f"batch.{name}: indices must lie in 0..{rows - 1}")


@dataclass
class SimulationResult:
    """What the metrics need, per trajectory; traces only if requested.

    Attributes
    ----------
    J_total : array (N,)
        Σ_k ‖x_k‖².
    E_pi : array (N,)
        Σ_k TV(π_k, e_{θ_k}).
    E_K : array (N,)
        Σ_k ‖K(π_k) − K_true(θ_k)‖_F.
    switch_times : array (N, S) of int
        Switch times k_s, −1 padded.
    delays : array (N, S)
        Detection delay per switch, NaN for failure or padding.
    n_switches : array (N,) of int
    switch_from, switch_to : arrays (N, S) of int
        The modes before and after each switch, −1 padded.
    diverged_at : array (N,) of int
        First step k at which x_k was non-finite or ‖x_k‖ exceeded the divergence bound, −1 if
        never. A diverged trajectory is frozen there; its J_total, E_π, E_K and delays are NaN.
    traces : dict of arrays, or None
        ``state`` (N,T,n), ``input`` (N,T,m), ``estimate`` (N,T,n) the belief-weighted x̂,
        ``belief`` (N,T,M), ``loglik`` (N,T,M), ``gain`` (N,T,m,n), ``mode`` (N,T).
    dare_stats : array (N, 2) of int, or None
        Compiled backend only: Newton–Kleinman iterations and doubling fallbacks per trajectory.
    """

    J_total: np.ndarray
    E_pi: np.ndarray
    E_K: np.ndarray
    switch_times: np.ndarray
    delays: np.ndarray
    n_switches: np.ndarray
    diverged_at: np.ndarray
    switch_from: np.ndarray
    switch_to: np.ndarray
    traces: dict[str, np.ndarray] | None = field(default=None)
    dare_stats: np.ndarray | None = field(default=None)

    @property
    def diverged(self) -> np.ndarray:
        """True where the trajectory diverged (its metrics are NaN)."""
        return self.diverged_at >= 0

    @property
    def aggregate_delay(self) -> np.ndarray:
        """T_det^agg per trajectory: Σ of delays, NaN if any switch failed, 0 with no switch."""
        return aggregate_delay(self.delays, self.n_switches)

    @property
    def failed_switches(self) -> np.ndarray:
        """Number of switches never detected, per trajectory (0 for a diverged trajectory, whose
        delays are NaN because it stopped, not because a detection failed)."""
        real = np.arange(self.delays.shape[1])[None, :] < self.n_switches[:, None]
        return np.sum(real & np.isnan(self.delays) & ~self.diverged[:, None], axis=1)


def simulate(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch | StreamingBatch,
    *,
    detector: DetectorConfig | None = None,
    observer_gains: np.ndarray | None = None,
    traces: bool = False,
    divergence_bound: float = 1e8,
    beta_policy: BetaPolicy | None = None,
    backend: str = "auto",
    gain_table: GainTable | None = None,
    block_steps: int = 4096,
    progress: Callable[[int], None] | None = None,
    kernel: str = "auto",
) -> SimulationResult:
    """Simulate every trajectory of ``batch`` on ``model`` in lock-step.

    Parameters
    ----------
    model : SwitchedLinearModel
    batch : TrajectoryBatch or StreamingBatch
    detector : DetectorConfig, optional
        Floor ε, threshold, initial belief and optional transition prior; default the paper's.
    observer_gains : array (T_c, M, n, p), optional
        Observer gain sequence (see :mod:`dcgame.observers`); default the time-varying Kalman
        filters of DESIGN §2 (x̂_0 = 0, P_0 = I), kept until they converge.
    traces : bool
        Record full per-step traces (memory O(N·T)).
    divergence_bound : float
        A trajectory with ‖x_k‖ above this (or non-finite) is marked diverged at step k.
    beta_policy : BetaPolicy, optional
        Context-dependent sensitivity: called every step to give β_k per trajectory from the
        base β, the prior belief and the step's log-likelihoods (see :class:`BetaPolicy`).
        Traces then include ``beta`` (N, T).
    backend : {"auto", "numba", "numpy"}
        ``numba``: the compiled kernels (:mod:`dcgame.kernel`, :mod:`dcgame.kernel_lanes`), which
        release the GIL and run on threads over disjoint slices of the batch;
        ``numpy``: the batched reference path written with array operations. ``auto`` picks
        numba unless a ``beta_policy`` (a Python callable) is given. Both give the same numbers
        to rounding.
    gain_table : GainTable, optional
        Approximate K(π) by the interpolated table of :mod:`dcgame.gaintable` instead of solving
        the DARE each step (two-mode plants, numba backend). An approximation: its error is
        measured by :meth:`GainTable.max_gain_error`.
    block_steps : int
        Compiled path: steps per time block (noise and schedules are produced per block).
    progress : callable, optional
        Called with the number of steps done after each block.
    kernel : {"auto", "lanes", "scalar"}
        Compiled path: ``lanes`` (:mod:`dcgame.kernel_lanes`, eight trajectories per SIMD group)
        or ``scalar`` (:mod:`dcgame.kernel`, one trajectory per loop). Bit-identical results;
        lanes is about 2–3× faster on the exact path but takes about twice as long to compile the
        first time, so ``auto`` uses it from :data:`LANES_MIN_STEPS` trajectory-steps on.

    Returns
    -------
    SimulationResult
    """
    detector = detector or DetectorConfig()
    detector.validate(model.n_modes)
    batch.validate(model)
    if backend not in ("auto", "numba", "numpy"):
        raise DcgameError(f"backend: expected 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and beta_policy is not None:
        raise DcgameError("backend: a beta_policy runs only on the numpy backend")
    if gain_table is not None and (beta_policy is not None or backend == "numpy"):
        raise DcgameError("gain_table: runs only on the numba backend without a beta_policy")
    if not divergence_bound > 0:
        raise DcgameError(f"divergence_bound: expected a positive number, got {divergence_bound}")
    if kernel not in ("auto", "lanes", "scalar"):
        raise DcgameError(f"kernel: expected 'auto', 'lanes' or 'scalar', got {kernel!r}")
    if kernel == "auto":
        kernel = "lanes" if batch.size * batch.horizon >= LANES_MIN_STEPS else "scalar"
    if int(block_steps) != block_steps or block_steps < 1:
        raise DcgameError(f"block_steps: expected a positive integer, got {block_steps}")
    T = batch.horizon
    if observer_gains is None:
        observer_gains = kalman_gain_sequence(model, T, converged_rtol=1e-15)
    else:
        observer_gains = _checked_gains(observer_gains, model)
    K_true = true_mode_gains(model, batch.R)  # (N, M, m, n)
    compiled = backend == "numba" or (backend == "auto" and beta_policy is None)
    if compiled:
        return _simulate_compiled(
            model, batch, detector, observer_gains, K_true, traces, divergence_bound, gain_table,
            int(block_steps), progress, kernel,
        )  # fmt: skip
    if isinstance(batch, StreamingBatch):
        batch = batch.materialise(model)
    result = _simulate_numpy(
        model, batch, detector, observer_gains, K_true, traces, divergence_bound, beta_policy
    )
    if progress is not None:
        progress(T)
    return result


def _simulate_numpy(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch,
    detector: DetectorConfig,
    gains: np.ndarray,
    K_true: np.ndarray,
    traces: bool,
    divergence_bound: float,
    beta_policy: BetaPolicy | None,
) -> SimulationResult:
    """The reference path: every step as batched array operations over the N trajectories."""
    N, T = batch.size, batch.horizon
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    likelihood = GaussianLikelihood(model.likelihood_cov)
    rows = np.arange(N)
    tracker = DelayTracker(N, batch.max_switches(), detector.threshold)

    x = np.broadcast_to(model.x0, (N, n)).copy()
    x_hat = np.zeros((N, M, n))
    u = np.zeros((N, m))
    belief = initial_belief(batch.initial_modes(), M, detector)
    J_total = np.zeros(N)
    E_pi = np.zeros(N)
    E_K = np.zeros(N)
    record = _allocate_traces(N, T, model, beta_policy is not None) if traces else None
    diverged_at = np.full(N, -1, dtype=np.int64)
    policy_state = beta_policy.initial_state(N) if beta_policy is not None else None
    beta = batch.beta

    for k in range(T):
        modes = batch.schedules[batch.schedule_index, k]
        runaway = np.flatnonzero((diverged_at < 0) & ~(np.linalg.norm(x, axis=1) <= divergence_bound))
        if runaway.size:
            # Freeze diverged trajectories at a harmless finite state so that nothing overflows.
            diverged_at[runaway] = k
            x[runaway], x_hat[runaway], u[runaway] = 0.0, 0.0, 0.0
        y = (model.C[modes] @ x[..., None])[..., 0] + batch.v[batch.noise_index, k]
        x_hat, innovation = observer_step(x_hat, u, y, model.A, model.B, model.C, gain_at(gains, k))
        loglik = likelihood(innovation)
        prior = predict_belief(belief, detector.transition)
        if beta_policy is not None:
            beta, policy_state = beta_policy(k, batch.beta, prior, loglik, policy_state)
        belief = tempered_update(prior, loglik, beta, detector.floor)
        K, _ = belief_gain(belief, model, batch.R)
        estimate = np.einsum("nm,nmi->ni", belief, x_hat)
        u = -(K @ estimate[..., None])[..., 0]

        alive = diverged_at < 0
        J_total += np.where(alive, np.sum(x * x, axis=1), 0.0)
        E_pi += belief_error_step(belief, modes)
        E_K += np.linalg.norm(K - K_true[rows, modes], axis=(-2, -1))
        tracker.update(k, modes, belief[rows, modes])
        if record is not None:
            for name, value in (
                ("state", x), ("input", u), ("estimate", estimate), ("belief", belief),
                ("loglik", loglik), ("gain", K), ("mode", modes),
            ):  # fmt: skip
                record[name][:, k] = value
            if "beta" in record:
                record["beta"][:, k] = beta

        x = (model.A[modes] @ x[..., None])[..., 0] + (model.B[modes] @ u[..., None])[..., 0]
        x += batch.w[batch.noise_index, k]

    return _finish(
        J_total, E_pi, E_K, tracker.switch_times, tracker.switch_from, tracker.switch_to, tracker.delays,
        tracker.n_switches, diverged_at, record, None,
    )  # fmt: skip


def _finish(
    J_total,
    E_pi,
    E_K,
    switch_times,
    switch_from,
    switch_to,
    delays,
    n_switches,
    diverged_at,
    record,
    dare_stats,
) -> SimulationResult:
    """Blank the metrics of diverged trajectories and assemble the result."""
    gone = diverged_at >= 0
    for metric in (J_total, E_pi, E_K):
        metric[gone] = np.nan
    delays[gone] = np.nan
    return SimulationResult(
        J_total=J_total, E_pi=E_pi, E_K=E_K, switch_times=switch_times, delays=delays,
        n_switches=n_switches, diverged_at=diverged_at, switch_from=switch_from, switch_to=switch_to,
        traces=record, dare_stats=dare_stats,
    )  # fmt: skip


def _simulate_compiled(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch | StreamingBatch,
    detector: DetectorConfig,
    gains: np.ndarray,
    K_true: np.ndarray,
    traces: bool,
    divergence_bound: float,
    gain_table: GainTable | None,
    block_steps: int,
    progress: Callable[[int], None] | None,
    kernel: str = "lanes",
) -> SimulationResult:
    """Run the batch through the compiled block kernel, one time block after another.

    ``kernel`` picks :func:`dcgame.kernel_lanes.run_block_lanes` or :func:`dcgame.kernel.run_block`
    (same arguments, bit-identical results).
    """
    from . import kernel as scalar_kernel
    from . import kernel_lanes
    from .kernel import DARE_FAILED_AT, DETECTED, DIVERGED_AT, N_SWITCHES, PREV_MODE, STATE_INT_COLUMNS

    run_block = kernel_lanes.run_block_lanes if kernel == "lanes" else scalar_kernel.run_block

    N, T = batch.size, batch.horizon
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    f64 = np.ascontiguousarray
    likelihood = GaussianLikelihood(model.likelihood_cov)
    max_switches = batch.max_switches()
    J_total, E_pi, E_K = np.zeros(N), np.zeros(N), np.zeros(N)
    switch_times = np.full((N, max_switches), -1, dtype=np.int64)
    switch_from = np.full((N, max_switches), -1, dtype=np.int64)
    switch_to = np.full((N, max_switches), -1, dtype=np.int64)
    delays = np.full((N, max_switches), np.nan)
    dare_stats = np.zeros((N, 2), dtype=np.int64)
    # State carried from block to block.
    x = np.array(np.broadcast_to(model.x0, (N, n)), dtype=float, order="C")  # a writable copy
    x_hat = np.zeros((N, M, n))
    u = np.zeros((N, m))
    belief = f64(initial_belief(batch.initial_modes(), M, detector))
    P = np.zeros((N, n, n))
    state_int = np.zeros((N, STATE_INT_COLUMNS), dtype=np.int64)
    state_int[:, PREV_MODE] = -1
    state_int[:, DETECTED] = 1
    state_int[:, DIVERGED_AT] = -1
    state_int[:, DARE_FAILED_AT] = -1

    record = _allocate_traces(N if traces else 0, T if traces else 0, model, False)
    transition = np.eye(M) if detector.transition is None else f64(detector.transition, dtype=float)
    if gain_table is not None:
        table_K, table_index = f64(gain_table.K_coeffs), gain_table.index_of(batch.R)
    else:
        table_K, table_index = np.zeros((1, 1, 1, m, n)), np.zeros(N, dtype=np.int64)
    noise = batch.noise_blocks_for(model) if isinstance(batch, StreamingBatch) else batch.noise_blocks()
    model_arrays = (f64(model.A), f64(model.B), f64(model.C), f64(model.Q), f64(gains),
                    f64(likelihood.whitener), f64(likelihood.log_norm))  # fmt: skip
    # Per-trajectory arrays (axis 0 = trajectory): each thread gets its own contiguous slice.
    per_trajectory = {
        "schedule_index": f64(batch.schedule_index, dtype=np.int64),
        "noise_index": f64(batch.noise_index, dtype=np.int64),
        "R": f64(batch.R, dtype=float), "beta": f64(batch.beta, dtype=float), "K_true": f64(K_true),
        "x": x, "x_hat": x_hat, "u": u, "belief": belief, "P": P, "state_int": state_int,
        "J_total": J_total, "E_pi": E_pi, "E_K": E_K, "switch_times": switch_times,
        "switch_from": switch_from, "switch_to": switch_to, "delays": delays, "dare_stats": dare_stats,
        "table_index": table_index,
    }  # fmt: skip
    trace_arrays = [record[name] for name in ("state", "input", "estimate", "belief", "loglik", "gain")]
    slices = _thread_slices(N, _compiled_threads(), 8 if kernel == "lanes" else 1)

    def call(part: slice, start: int, stop: int, schedules: np.ndarray, w: np.ndarray, v: np.ndarray) -> None:
        a = {name: array[part] for name, array in per_trajectory.items()}
        tr = [array[part] if traces else array for array in trace_arrays]
        run_block(
            start, stop, *model_arrays,
            schedules, a["schedule_index"], w, v, a["noise_index"], a["R"], a["beta"], a["K_true"],
            float(detector.floor), float(detector.threshold), transition, detector.transition is not None,
            float(divergence_bound),
            a["x"], a["x_hat"], a["u"], a["belief"], a["P"], a["state_int"],
            a["J_total"], a["E_pi"], a["E_K"], a["switch_times"], a["switch_from"], a["switch_to"],
            a["delays"], a["dare_stats"],
            traces, *tr, gain_table is not None, table_K, a["table_index"],
        )  # fmt: skip

    # The kernels release the GIL (nogil): threads over disjoint trajectory slices run in parallel.
    with ThreadPoolExecutor(max_workers=len(slices)) if len(slices) > 1 else contextlib.nullcontext() as pool:
        for start in range(0, T, block_steps):
            stop = min(T, start + block_steps)
            schedules = f64(batch.schedule_block(start, stop), dtype=np.int64)
            w, v = (f64(z) for z in noise(start, stop))
            if pool is None:
                call(slices[0], start, stop, schedules, w, v)
            else:
                for future in [pool.submit(call, part, start, stop, schedules, w, v) for part in slices]:
                    future.result()
            if progress is not None:
                progress(stop)
    failed = np.flatnonzero(state_int[:, DARE_FAILED_AT] >= 0)
    if failed.size:
        t = int(failed[0])
        raise DcgameError(
            f"DARE: no stabilising solution for trajectory {t} at step {int(state_int[t, DARE_FAILED_AT])} "
            f"({failed.size} trajectories affected); is the belief-averaged pair (A_bar, B_bar) "
            "stabilisable at every belief?"
        )
    n_switches = state_int[:, N_SWITCHES].copy()
    diverged_at = state_int[:, DIVERGED_AT].copy()
    if traces:
        record["mode"] = np.concatenate(
            [batch.schedule_block(a, min(T, a + block_steps)) for a in range(0, T, block_steps)], axis=1
        )[batch.schedule_index]
    return _finish(
        J_total, E_pi, E_K, switch_times, switch_from, switch_to, delays, n_switches, diverged_at,
        record if traces else None, dare_stats,
    )  # fmt: skip


def _checked_gains(gains: np.ndarray, model: SwitchedLinearModel) -> np.ndarray:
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


def _compiled_threads() -> int:
    """Threads for the compiled kernels: numba's thread count (so ``numba.set_num_threads`` and
    ``NUMBA_NUM_THREADS`` limit it, as the campaign's worker processes do)."""
    import numba

    return max(1, int(numba.get_num_threads()))


def _thread_slices(N: int, threads: int, align: int) -> list[slice]:
    """Split trajectories 0..N-1 into at most ``threads`` contiguous slices of whole ``align`` groups."""
    groups = -(-N // align)
    threads = max(1, min(threads, groups))
    bounds = [min(N, align * (groups * i // threads)) for i in range(threads + 1)]
    return [slice(lo, hi) for lo, hi in zip(bounds, bounds[1:]) if hi > lo] or [slice(0, N)]


def _allocate_traces(N: int, T: int, model: SwitchedLinearModel, with_beta: bool) -> dict[str, np.ndarray]:
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    extra = {"beta": np.empty((N, T))} if with_beta else {}
    return extra | {
        "state": np.empty((N, T, n)),
        "input": np.empty((N, T, m)),
        "estimate": np.empty((N, T, n)),
        "belief": np.empty((N, T, M)),
        "loglik": np.empty((N, T, M)),
        "gain": np.empty((N, T, m, n)),
        "mode": np.empty((N, T), dtype=np.int64),
    }
