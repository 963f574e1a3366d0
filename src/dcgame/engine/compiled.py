"""The compiled path: state setup, threads over trajectory slices, time blocks; the composed kernel.

The kernel (:mod:`dcgame.engine.compose`) advances a slice of trajectories through one time block
and releases the GIL, so slices run on threads in parallel. Everything a trajectory carries
between blocks — x, the x̂ bank, u_{k−1}, π, the divergence step and each component's state
arrays — lives in per-trajectory arrays (axis 0 = trajectory), so a run split into blocks or
slices of any size equals the one-block run bit for bit.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from ..components.kinds import RunInfo, Setup, StepComponent
from ..errors import DcgameError
from ..model import SwitchedLinearModel
from .batches import StreamingBatch, TrajectoryBatch
from .collector import collector_paused
from .compose import kernel_module
from .kernels.lanes import SLP_LOCK, slp_vectorizer
from .results import SimulationResult, allocate_traces, assemble_result

__all__ = ["simulate_compiled", "compiled_threads", "thread_slices", "excitation_blocks", "batch_seeds"]


def simulate_compiled(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch | StreamingBatch,
    components: Sequence[StepComponent],
    setups: Sequence[Setup],
    run: RunInfo,
    traces: bool,
    divergence_bound: float,
    block_steps: int,
    progress: Callable[[int], None] | None,
    lanes: int,
) -> SimulationResult:
    """Run ``batch`` through the kernel composed of ``components`` at lane width ``lanes``."""
    module = kernel_module(components, lanes)
    N, T = batch.size, batch.horizon
    n, m, M = model.n_states, model.n_inputs, model.n_modes
    f64 = np.ascontiguousarray
    x = np.array(np.broadcast_to(model.x0, (N, n)), dtype=float, order="C")  # a writable copy
    x_hat = np.zeros((N, M, n))
    u = np.zeros((N, m))
    belief = f64(components[1].initial_belief(run.initial_modes, M), dtype=float)
    diverged_at = np.full(N, -1, dtype=np.int64)
    consts = [s.const for s in setups]
    record = allocate_traces(N if traces else 0, T if traces else 0, model, False)
    trace_arrays = [record[name] for name in ("state", "input", "estimate", "belief", "loglik", "gain")]
    per_trajectory = [f64(batch.schedule_index, dtype=np.int64), f64(batch.noise_index, dtype=np.int64),
                      x, x_hat, u, belief, diverged_at]  # fmt: skip
    for s in setups:
        per_trajectory += [s.fstate, s.istate]
    noise = batch.noise_blocks_for(model) if isinstance(batch, StreamingBatch) else batch.noise_blocks()
    excitation_stream = excitation_blocks(batch, components[3], m)
    A, B, C = (
        np.array(a, dtype=float, order="C") for a in (model.A, model.B, model.C)
    )  # writable: one signature
    slices = thread_slices(N, compiled_threads(), lanes)
    kernel = _loaded(module.run_block, lanes)

    def call(part: slice, start: int, stop: int, schedules: np.ndarray, w: np.ndarray, v: np.ndarray,
             xi: np.ndarray) -> None:  # fmt: skip
        si, zi, xs, xh, us, bs, dv, *states = (array[part] for array in per_trajectory)
        tr = [array[part] if traces else array for array in trace_arrays]
        kernel(
            start, stop, A, B, C, schedules, si, w, v, xi, zi, float(divergence_bound), xs, xh, us, bs, dv,
            consts[0], states[0], states[1], consts[1], states[2], states[3], consts[2], states[4], states[5],
            consts[3], states[6], states[7], consts[4], states[8], states[9], traces, *tr,
        )  # fmt: skip

    # The kernel releases the GIL (nogil): threads over disjoint trajectory slices run in parallel.
    with ThreadPoolExecutor(max_workers=len(slices)) if len(slices) > 1 else contextlib.nullcontext() as pool:
        for start in range(0, T, block_steps):
            stop = min(T, start + block_steps)
            schedules = f64(batch.schedule_block(start, stop), dtype=np.int64)
            w, v = (f64(z) for z in noise(start, stop))
            xi = f64(excitation_stream(start, stop), dtype=float)
            if pool is None:
                call(slices[0], start, stop, schedules, w, v, xi)
            else:
                for future in [pool.submit(call, part, start, stop, schedules, w, v, xi) for part in slices]:
                    future.result()
            if progress is not None:
                progress(stop)
    fields: dict = {}
    for component, setup in zip(components, setups, strict=True):
        fields.update(component.finish(setup, setup.fstate, setup.istate))
    if traces:
        record["mode"] = np.concatenate(
            [batch.schedule_block(a, min(T, a + block_steps)) for a in range(0, T, block_steps)], axis=1
        )[batch.schedule_index]
    return assemble_result(N, fields, diverged_at, record if traces else None)


def excitation_blocks(batch: TrajectoryBatch | StreamingBatch, excitation: StepComponent, n_inputs: int):
    """A callable giving the excitation's stream ξ for steps start..stop−1, (Z, stop − start, m),
    in consecutive blocks: the dither stream of each noise seed
    (:class:`~dcgame.remedies.probing.DitherStream`) if the excitation ``uses_dither``, else an
    empty (0, 1, m) array (the kernel then passes ξ_k = 0)."""
    if not getattr(excitation, "uses_dither", False):
        empty = np.zeros((0, 1, n_inputs))
        return lambda start, stop: empty
    from ..remedies.probing import DitherStream

    return DitherStream(batch_seeds(batch), n_inputs).block


def batch_seeds(batch: TrajectoryBatch | StreamingBatch) -> tuple[int, ...]:
    """The noise seed of each noise row of ``batch``, or DcgameError if it does not know them."""
    seeds = batch.seeds
    if seeds is None:
        raise DcgameError(
            "batch.seeds: the excitation draws from the dither stream of each noise seed; "
            "build the batch with seeds=(one seed per noise row)"
        )
    return tuple(int(s) for s in seeds)


# Set in a process that only compiles kernels for another (:mod:`dcgame.engine.background`): the
# first call of an entry point compiles it for the call's argument types (and numba caches it on
# disk), then raises KernelCompiled instead of running it.
COMPILE_ONLY = False


class KernelCompiled(Exception):
    """Raised, in a compile-only process, once the kernel a call needs is compiled and cached."""


def _loaded(dispatcher, lanes: int):
    """``dispatcher``, with LLVM's SLP vectoriser switched on while it is first compiled or loaded
    for lane widths > 1 (numba leaves it off by default; it packs the lane tuples into SIMD
    instructions and, without reassociation or contraction, cannot change a result) and Python's
    cyclic garbage collector paused meanwhile (:mod:`dcgame.engine.collector`); the call itself
    then runs with the collector as it was."""
    if COMPILE_ONLY:
        return lambda *args: _compile_only(dispatcher, lanes, args)
    if dispatcher.signatures:
        return dispatcher

    def first_call(*args):
        if not dispatcher.signatures:
            with SLP_LOCK:
                if not dispatcher.signatures:
                    # For the call's argument types, as the call would (numba's own dispatch).
                    signature = tuple(dispatcher.typeof_pyval(a) for a in args)
                    with slp_vectorizer(lanes), collector_paused():
                        dispatcher.compile(signature)
        return dispatcher(*args)

    return first_call


def _compile_only(dispatcher, lanes: int, args: tuple) -> None:
    """Compile (or load) ``dispatcher`` for the types of ``args`` as a call would, never run it."""
    signature = tuple(dispatcher.typeof_pyval(a) for a in args)
    with slp_vectorizer(lanes), collector_paused():
        dispatcher.compile(signature)
    raise KernelCompiled


def compiled_threads() -> int:
    """Threads for the compiled kernel: numba's thread count (so ``numba.set_num_threads`` and
    ``NUMBA_NUM_THREADS`` limit it, as the campaign's worker processes do)."""
    return max(1, int(numba.get_num_threads()))


def thread_slices(N: int, threads: int, align: int) -> list[slice]:
    """Split trajectories 0..N-1 into at most ``threads`` contiguous slices of whole ``align`` groups."""
    groups = -(-N // align)
    threads = max(1, min(threads, groups))
    bounds = [min(N, align * (groups * i // threads)) for i in range(threads + 1)]
    return [slice(lo, hi) for lo, hi in zip(bounds, bounds[1:]) if hi > lo] or [slice(0, N)]
