"""``simulate``: resolve the step components, validate once, run the reference or the compiled path."""

from __future__ import annotations

import numbers
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..components.control import BeliefLQR, GainTableLQR
from ..components.detectors import TemperedBayes, compiled_policy_rule
from ..components.excitation import NoExcitation
from ..components.kinds import (
    ControlLaw,
    DetectorRule,
    Excitation,
    MetricSet,
    ObserverBank,
    RunInfo,
    StepComponent,
)
from ..components.observers import KalmanBank
from ..detector import BetaPolicy, DetectorConfig
from ..errors import DcgameError
from ..gaintable import GainTable
from ..model import SwitchedLinearModel
from .batches import StreamingBatch, TrajectoryBatch
from .compilation import record_compile
from .compiled import batch_seeds, simulate_compiled
from .compose import compile_status, kernel_module
from .kernels.lanes import LANE_WIDTHS
from .reference import simulate_reference
from .results import SimulationResult

__all__ = ["simulate", "resolve_components", "ensure_compiled", "SMALL_RUN_STEPS", "auto_layout",
           "lanes_ready"]  # fmt: skip

# ``auto`` runs the lanes kernel (16 lanes) for a run of at least this many trajectory-steps, and for a
# smaller one whenever that kernel and the C callables it calls are compiled already (loaded or in the
# on-disk cache). A smaller run that would have to compile it (a new installation, a new component
# combination) runs the 1-lane layout instead: its first compile is shorter (the paper's kernel 6.7
# against 8.5 CPU-s, its lane library 3.3 against 4.9; docs/engine.md, "Small runs compile the 1-lane
# kernel") and at that size it runs in a second or two either way. Results are bit-identical in both
# layouts. 10⁷ is about where the 16-lane kernel's speed (10.9 against 3.1 M trajectory-steps/s on the
# paper plant, both cores) repays its longer first compile (2.6 s wall with a compile helper).
SMALL_RUN_STEPS = 10_000_000


def lanes_ready(components: Sequence[StepComponent]) -> bool:
    """Whether the 16-lane kernel for ``components`` and the C callables it calls by symbol need no
    compiling (loaded in this process or cached on disk). A kernel whose source was never
    generated is cold; this is told without generating it."""
    from .compose import generated

    lanes = LANE_WIDTHS["lanes"]
    if not generated(components, lanes):
        return False
    status = compile_status(components, lanes)
    return bool((status["loaded"] or status["cached"]) and status["callables_ready"])


def auto_layout(steps: int, ready: Callable[[], bool]) -> str:
    """The layout ``kernel="auto"`` runs for ``steps`` trajectory-steps: ``"lanes"`` from
    :data:`SMALL_RUN_STEPS` on or when ``ready()`` (the lanes kernels are compiled, e.g.
    :func:`lanes_ready`), else ``"scalar"``. Never changes a number."""
    return "lanes" if steps >= SMALL_RUN_STEPS or ready() else "scalar"


def resolve_components(
    model: SwitchedLinearModel,
    *,
    detector: DetectorConfig | DetectorRule | None = None,
    observer_gains: Any = None,
    beta_policy: BetaPolicy | None = None,
    gain_table: GainTable | None = None,
    observer: ObserverBank | None = None,
    control: ControlLaw | None = None,
    excitation: Excitation | None = None,
    metrics: MetricSet | None = None,
    compiled_policies: bool = True,
) -> tuple[StepComponent, ...]:
    """(observer, detector, control, excitation, metric) from :func:`simulate`'s arguments, each
    validated against ``model``. The keyword arguments of version 0.1 (``detector`` as a
    :class:`DetectorConfig`, ``observer_gains``, ``beta_policy``, ``gain_table``) map onto the
    default components; a component given explicitly wins. With ``compiled_policies``, a
    :class:`~dcgame.policies.WeakEvidenceBeta` or :class:`~dcgame.policies.EntropyBeta` policy
    becomes its compiled detector component (:class:`WeakEvidenceBayes`, :class:`EntropyBayes`).
    Without an ``observer``, a rule that needs its own (the ``imm`` detector) brings it
    (:meth:`~dcgame.components.kinds.DetectorRule.pair_observer`)."""
    if observer is not None and observer_gains is not None:
        raise DcgameError("observer_gains: give either observer_gains or an observer component, not both")
    if control is not None and gain_table is not None:
        raise DcgameError("gain_table: give either gain_table or a control component, not both")
    config = detector if isinstance(detector, DetectorConfig) else DetectorConfig()
    if isinstance(detector, DetectorConfig) or detector is None:
        config.validate(model.n_modes)
        rule: StepComponent = (compiled_policies and compiled_policy_rule(config, beta_policy)) or (
            TemperedBayes.from_config(config, beta_policy)
        )
    elif isinstance(detector, DetectorRule):
        if beta_policy is not None:
            raise DcgameError("beta_policy: give the policy to the detector component, not to simulate")
        rule = detector
    else:
        raise DcgameError(
            f"detector: expected a DetectorConfig or a detector component, got {type(detector).__name__}"
        )
    # A rule that needs its own observer (the IMM's) brings it; an unfit pair is refused.
    rule.validate(model)  # first, so that a bad parameter is named on the rule, not on its observer
    paired = rule.pair_observer(observer, model)
    if paired is not None and observer is None and observer_gains is not None:
        raise DcgameError(
            f"observer_gains: the {type(rule).name} detector runs its own observer "
            f"({type(paired).name}), which takes no observer gains"
        )
    components = (
        paired or KalmanBank(gains=observer_gains),
        rule,
        control or (GainTableLQR(table=gain_table) if gain_table is not None else BeliefLQR()),
        excitation or NoExcitation(),
        metrics or _default_metrics(config.threshold),
    )
    for kind, component in zip(
        ("observer", "detector", "control", "excitation", "metric"), components, strict=True
    ):
        if not isinstance(component, StepComponent) or type(component).kind != kind:
            raise DcgameError(f"{kind}: expected a {kind} component, got {type(component).__name__}")
        component.validate(model)
    return components


def _default_metrics(threshold: float) -> StepComponent:
    """The metrics of a step that names none: the paper's, plus false alarms counted (the
    ``detection`` set), so that every summary can report them."""
    from ..changedetection.runmetrics import DetectionMetrics

    return DetectionMetrics(threshold=threshold)


def _compilable(components: tuple[StepComponent, ...]) -> bool:
    return (
        all(type(c).compiled_step is not None for c in components)
        and getattr(components[1], "beta_policy", None) is None
    )


def simulate(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch | StreamingBatch,
    *,
    detector: DetectorConfig | DetectorRule | None = None,
    observer_gains: Any = None,
    traces: bool = False,
    divergence_bound: float = 1e8,
    beta_policy: BetaPolicy | None = None,
    backend: str = "auto",
    gain_table: GainTable | None = None,
    block_steps: int = 4096,
    progress: Callable[[int], None] | None = None,
    kernel: str = "auto",
    observer: ObserverBank | None = None,
    control: ControlLaw | None = None,
    excitation: Excitation | None = None,
    metrics: MetricSet | None = None,
) -> SimulationResult:
    """Simulate every trajectory of ``batch`` on ``model`` in lock-step (docs/protocol.md).

    Parameters
    ----------
    model : SwitchedLinearModel
    batch : TrajectoryBatch or StreamingBatch
    detector : DetectorConfig or detector component, optional
        A :class:`DetectorConfig` (floor ε, threshold, initial belief, optional transition prior)
        configures the default :class:`~dcgame.components.detectors.TemperedBayes` rule (its
        threshold goes to the delay metric); a detector component replaces the rule.
    observer_gains : array (T_c, M, n, p), optional
        Gains of the default :class:`~dcgame.components.observers.KalmanBank`; default the
        time-varying Kalman filters of docs/protocol.md (x̂_0 = 0, P_0 = I), kept until they converge.
    traces : bool
        Record full per-step traces (memory O(N·T)).
    divergence_bound : float
        A trajectory with ‖x_k‖ above this (or non-finite) is marked diverged at step k.
    beta_policy : BetaPolicy, optional
        A context-dependent β for the default rule. :class:`~dcgame.policies.WeakEvidenceBeta` and
        :class:`~dcgame.policies.EntropyBeta` run compiled (as the detector components
        ``weak_evidence``, ``entropy``); other Python callables, and any policy with
        ``traces=True`` (whose traces then include ``beta``), run on the numpy path.
    backend : {"auto", "numba", "numpy"}
        ``numba``: the kernel composed of the components (:mod:`dcgame.engine.compose`);
        ``numpy``: the batched reference driver. ``auto``: numba whenever every component has a
        compiled form (every default one has). Both agree to rounding.
    gain_table : GainTable, optional
        Use the :class:`~dcgame.components.control.GainTableLQR` control law with this table (an
        approximation; its error is measured by :meth:`GainTable.max_gain_error`).
    block_steps : int
        Compiled path: steps per time block (noise and schedules are produced per block).
    progress : callable, optional
        Called with the number of steps done after each block.
    kernel : {"auto", "lanes", "scalar"}
        Compiled layout: ``lanes`` advances 16 trajectories per SIMD group, ``scalar`` one; both
        are generated from the same component code and give bit-identical results. ``lanes`` is
        about 3.5× as fast on the exact path; ``scalar`` compiles in about a fifth less time.
        ``auto`` (:func:`auto_layout`) runs ``lanes`` from :data:`SMALL_RUN_STEPS` trajectory-steps
        on and whenever its kernel is compiled already, else ``scalar``.
    observer, control, excitation, metrics : step components, optional
        Replace the default :class:`KalmanBank`, :class:`BeliefLQR`, :class:`NoExcitation`,
        the ``detection`` metrics (the paper's, plus false alarms; see :mod:`dcgame.components`).

    Returns
    -------
    SimulationResult
    """
    _check_simulate_arguments(model, batch, divergence_bound, block_steps, traces)
    # A known β policy runs compiled, except where its per-step β trace is asked for (numpy path).
    components = resolve_components(
        model, detector=detector, observer_gains=observer_gains, beta_policy=beta_policy,
        gain_table=gain_table, observer=observer, control=control, excitation=excitation, metrics=metrics,
        compiled_policies=backend != "numpy" and not traces,
    )  # fmt: skip
    batch.validate(model)
    if getattr(components[3], "uses_dither", False):
        batch_seeds(batch)  # refuse before any work if the dither stream has no seeds
    if backend not in ("auto", "numba", "numpy"):
        raise DcgameError(f"backend: expected 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and not _compilable(components) and beta_policy is not None:
        raise DcgameError("backend: this beta_policy (a Python callable, or with traces) runs only on numpy")
    if backend == "numba" and not _compilable(components):
        raise DcgameError("backend: a component has no compiled form; use backend='numpy'")
    if not divergence_bound > 0:
        raise DcgameError(f"divergence_bound: expected a positive number, got {divergence_bound}")
    if kernel not in ("auto", "lanes", "scalar"):
        raise DcgameError(f"kernel: expected 'auto', 'lanes' or 'scalar', got {kernel!r}")
    if int(block_steps) != block_steps or block_steps < 1:
        raise DcgameError(f"block_steps: expected a positive integer, got {block_steps}")
    run = RunInfo(
        n_trajectories=batch.size, horizon=batch.horizon, R=batch.R, beta=batch.beta,
        initial_modes=batch.initial_modes(), max_switches=batch.max_switches(),
    )  # fmt: skip
    setups = [c.setup(model, run) for c in components]
    for setup in setups:
        setup.normalise(batch.size)
    if backend == "numba" or (backend == "auto" and _compilable(components)):
        lanes = LANE_WIDTHS[_layout(kernel, batch.size * batch.horizon, components)]
        return simulate_compiled(
            model, batch, components, setups, run, traces, divergence_bound, int(block_steps), progress, lanes
        )
    if isinstance(batch, StreamingBatch):
        batch = batch.materialise(model)
    result = simulate_reference(model, batch, components, setups, run, traces, divergence_bound)
    if progress is not None:
        progress(batch.horizon)
    return result


def _check_simulate_arguments(model: Any, batch: Any, divergence_bound: Any, block_steps: Any,
                              traces: Any) -> None:  # fmt: skip
    """The types of :func:`simulate`'s plain arguments, before anything else reads them."""
    if not isinstance(model, SwitchedLinearModel):
        raise DcgameError(f"model: expected a SwitchedLinearModel, got {type(model).__name__}")
    if not isinstance(batch, TrajectoryBatch | StreamingBatch):
        got = type(batch).__name__
        raise DcgameError(f"batch: expected a TrajectoryBatch or a StreamingBatch, got {got}")
    for name, value, what in (("divergence_bound", divergence_bound, "a positive number"),
                              ("block_steps", block_steps, "a positive integer")):  # fmt: skip
        if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
            raise DcgameError(f"{name}: expected {what}, got {type(value).__name__}")
    if not isinstance(traces, bool | np.bool_):
        raise DcgameError(f"traces: expected True or False, got {type(traces).__name__}")


def _layout(kernel: str, steps: int, components: Sequence[StepComponent]) -> str:
    if kernel != "auto":
        return kernel
    return auto_layout(steps, lambda: lanes_ready(components))


def ensure_compiled(
    model: SwitchedLinearModel,
    components: tuple[StepComponent, ...] | None = None,
    *,
    kernel: str = "scalar",
    steps: int = 0,
    announce: Callable[[str, float], None] | None = None,
) -> dict[str, Any]:
    """Make sure the kernel a run needs is compiled before the run starts (so its time can be
    announced and left out of an ETA).

    Parameters
    ----------
    model : SwitchedLinearModel
    components : tuple, optional
        (observer, detector, control, excitation, metric); default the paper's
        (:func:`resolve_components` with no arguments).
    kernel : {"auto", "lanes", "scalar"}
        The layout; with ``auto``, ``steps`` (trajectory-steps of the run) picks it as
        :func:`simulate` does.
    announce : callable, optional
        Called as ``announce(message, estimate_seconds)`` before a compilation that is not cached,
        e.g. to print "compiling kernels, once per installation: ~30 s".

    Returns
    -------
    dict
        :func:`~dcgame.engine.compose.compile_status` after the call, plus ``compiled_s``: the
        seconds spent compiling or loading (0 when it was already loaded).
    """
    import time

    import numpy as np

    components = components or resolve_components(model)
    lanes = LANE_WIDTHS[_layout(kernel, steps, components)]
    status = compile_status(components, lanes)
    if status["loaded"]:
        return status | {"compiled_s": 0.0}
    if not status["cached"] and announce is not None:
        announce(
            f"compiling kernels, once per installation: ~{status['estimate_s']:.0f} s", status["estimate_s"]
        )
    # A one-trajectory, two-step batch compiles (or loads) the kernel with the run's types.
    R = np.eye(model.n_inputs)[None]
    tiny = TrajectoryBatch(
        schedules=np.zeros((1, 2), dtype=np.int64), schedule_index=np.zeros(1, dtype=np.int64),
        w=np.zeros((1, 2, model.n_states)), v=np.zeros((1, 2, model.n_outputs)),
        noise_index=np.zeros(1, dtype=np.int64), R=R, beta=np.ones(1), seeds=(0,),
    )  # fmt: skip
    control = components[2]
    if isinstance(control, GainTableLQR):
        tiny = TrajectoryBatch(**{**tiny.__dict__, "R": np.ascontiguousarray(control.table.R[:1])})
    start = time.perf_counter()
    kernel_module(components, lanes)
    simulate(model, tiny, detector=components[1], observer=components[0], control=control,
             excitation=components[3], metrics=components[4], backend="numba",
             kernel="lanes" if lanes > 1 else "scalar")  # fmt: skip
    compiled_s = time.perf_counter() - start
    if not status["cached"]:  # the next notice on this installation uses the speed measured here
        record_compile(status["estimate_s"], compiled_s)
    return compile_status(components, lanes) | {"compiled_s": compiled_s}
