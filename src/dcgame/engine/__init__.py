"""The simulation engine: a batch of trajectories advanced in lock-step, composed of step components.

Each step k follows docs/protocol.md exactly:

    y_k = C_{θ_k} x_k + v_k → observer bank → detector rule → control law → excitation
    → metric accumulators → x_{k+1} = A_{θ_k}x_k + B_{θ_k}u_k + w_k

The components (:mod:`dcgame.components`) each hold their parameters, a numpy reference and a
compiled form. :func:`simulate` runs either the numpy reference driver
(:mod:`dcgame.engine.reference`) or the kernel composed from the components' compiled forms
(:mod:`dcgame.engine.compose`, driven by :mod:`dcgame.engine.compiled`), in time blocks with all
state carried between them, so memory is O(N + block) with a :class:`StreamingBatch`.

Modules: ``batches`` (what to simulate), ``results`` (what comes back), ``api`` (``simulate``,
``ensure_compiled``), ``reference`` and ``compiled`` (the two drivers), ``compose`` (the kernel
generator), ``compilation`` (the cache folder, compile estimates and notices, compiling ahead),
``kernels/`` (the driver loop, lane helpers and the dense algebra they share).
"""

from .api import SMALL_RUN_STEPS, auto_layout, ensure_compiled, lanes_ready, resolve_components, simulate
from .batches import StreamingBatch, TrajectoryBatch
from .compiled import thread_slices
from .compose import compile_status
from .kernels.dense import flops_per_step, numba_threads
from .kernels.lanes import LANE_WIDTHS
from .results import TRACE_NAMES, SimulationResult

__all__ = [
    "TrajectoryBatch",
    "StreamingBatch",
    "SimulationResult",
    "simulate",
    "resolve_components",
    "ensure_compiled",
    "compile_status",
    "flops_per_step",
    "numba_threads",
    "thread_slices",
    "TRACE_NAMES",
    "SMALL_RUN_STEPS",
    "auto_layout",
    "lanes_ready",
    "LANE_WIDTHS",
]
