"""The simulation contract of each kind of step component.

Every component is a frozen dataclass (its parameters, see :mod:`dcgame.components.base`) with
two forms of the same step maths:

**numpy reference** — readable, batched over N trajectories (batch axis first):

- ``setup(model, run) -> Setup``: once per simulation; ``run`` is a :class:`RunInfo`. The
  :class:`Setup` holds whatever the component derived (constants, initial per-trajectory state).
- ``reference_state(setup) -> Any``: the mutable state of the numpy path;
- ``reference_step(k, setup, state, …) -> (outputs…, state)``, inputs and outputs per kind below.

**compiled form** — for the composed kernel (:mod:`dcgame.engine.compose`):

- ``compiled_step`` and ``compiled_workspace`` (class attributes): plain Python functions, written
  with the lane helpers of :mod:`dcgame.engine.kernels.lanes` on arrays with a trailing lane axis
  of length ``LANES``. The driver calls ``compiled_workspace(const)`` once per lane group and
  time block (it allocates the step's scratch arrays, returned as a tuple ``ws``) and
  ``compiled_step(k, …, const, fs, is_, ws)`` every step. ``compiled_functions``: helpers they
  call. Names must be unique across components (prefix them with the component's name);
  ``compiled_imports``: import lines the functions need (numpy as ``np`` and ``math`` are there).
  ``compiled_constants()``: names the composer folds into the functions as constants, so that a
  parameter choosing code paths compiles only the path chosen (one kernel per value).
- ``Setup.const`` (a tuple of arrays and numbers shared by all trajectories), ``Setup.fstate``
  (N, F) float64 and ``Setup.istate`` (N, G) int64: the per-trajectory state carried between time
  blocks (read-only per-trajectory parameters such as β or R live there too). The driver gathers
  rows into lane arrays (F, LANES), (G, LANES), calls the hook every step, scatters them back.

Per-step data, lane layout (numpy layout: the same with the batch axis first instead of last):

=========== ================================================ =====================================
kind        compiled hook ``f(k, …, const, fs, is_, ws)``         in → out
=========== ================================================ =====================================
observer    ``(k, y, u, x_hat, r, belief, loglik, …)``        y (p,L), u_{k−1} (m,L), π_{k−1} (M,L)
                                                              (read-only) → x̂ bank (M,n,L) in
                                                              place, innovations r (M,p,L), and
                                                              log 𝓛_k (M,L) if ``writes_loglik``
detector    ``(k, r, mode, belief, loglik, …)``               r, θ_k (L,) → π_k (M,L) in place
                                                              (enters as π_{k−1}), log 𝓛_k (M,L)
control     ``(k, mode, belief, x_hat, est, u, K, …)``        θ_k (L,), π_k, x̂ bank → x̂_k (n,L),
                                                              u_k (m,L), K (m,n,L)
excitation  ``(k, belief, loglik, x_hat, xi, u, delta, …)``   π_k, log 𝓛_k, x̂ bank, ξ_k (m,L) →
                                                              u_k += δ_k in place, δ_k (m,L) out
metric      ``(k, x, mode, belief, K, u, delta,               x_k (n,L), θ_k (L,), π_k, K, u_k, δ_k,
            diverged_at, …)``                                 divergence step (L,) → accumulators
=========== ================================================ =====================================

The observer runs before the detector, so ``belief`` holds π_{k−1} when it runs (the IMM's mixing
needs it) and it must not write it. An observer that has its own innovation likelihood (the IMM's
N(r_j; 0, S_j) with a time-varying S_j, :class:`~dcgame.changedetection.imm_components.IMMBank`)
sets ``writes_loglik = True`` and writes log 𝓛_k into ``loglik``; a detector that sets
``observer_loglik = True`` reads it there (compiled: ``loglik`` holds it when the detector hook is
called; numpy: the driver passes it as the keyword ``loglik``) and returns it as its own. Such a
detector names its observer by :meth:`DetectorRule.pair_observer`, which
:func:`~dcgame.engine.resolve_components` uses when no observer is given; a pair that does not
fit is refused with one line. Every other observer ignores both arrays (the driver's ``loglik``
holds nothing meaningful before the detector runs).

The true mode θ_k reaches the control law for oracle bounds only (the MJLS oracle of the
remedies); a real control law ignores it. ξ_k is the excitation's own common-random-number stream
(the dither stream of the trajectory's noise seed, :mod:`dcgame.remedies.probing`), streamed by
the driver beside w and v when the excitation class sets ``uses_dither = True`` (the batch must then
know its seeds), and zero otherwise. δ_k is what the excitation added to the control law's input
(the driver zeroes it once; an excitation that adds nothing may leave it), so the metric can count
the probing energy apart from the control energy.

The parameter names above are the contract: the driver passes the arguments by position, so a
class whose ``compiled_step``, ``compiled_workspace`` or ``reference_step`` takes other names (or
the same in another order) is refused when it is defined (:data:`HOOK_PARAMETERS`,
:data:`REFERENCE_PARAMETERS`). On the numpy path, everything a step only reads (its ``Setup.const``
and ``Setup.data``, θ_k, π_{k−1} for an observer, π_k for a control law, …) is a read-only view
(:mod:`dcgame.engine.reference`); ``dcgame check`` compares the compiled path with it.

After the run, ``finish(setup, fstate, istate)`` (compiled) or ``reference_finish(setup, state)``
(numpy) turns the final state into result fields (a dict merged into the
:class:`~dcgame.engine.SimulationResult`); a control law may raise there (e.g. an unsolvable DARE).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import DcgameError
from .base import Component

__all__ = [
    "RunInfo",
    "Setup",
    "StepComponent",
    "ObserverBank",
    "DetectorRule",
    "ControlLaw",
    "Excitation",
    "MetricSet",
    "empty_state",
    "HOOK_PARAMETERS",
    "REFERENCE_PARAMETERS",
    "check_hook_parameters",
]

# The contract, by parameter name: what the driver passes to each kind's compiled hook and numpy
# ``reference_step`` (after ``self``), in order. The driver calls them by position, so a hook whose
# names differ (``belief`` and ``loglik`` swapped) would silently read the wrong arrays; a class
# whose hooks do not take these names is refused when it is defined.
HOOK_PARAMETERS: dict[str, tuple[str, ...]] = {
    "observer": ("k", "y", "u", "x_hat", "r", "belief", "loglik", "const", "fs", "is_", "ws"),
    "detector": ("k", "r", "mode", "belief", "loglik", "const", "fs", "is_", "ws"),
    "control": ("k", "mode", "belief", "x_hat", "est", "u", "K", "const", "fs", "is_", "ws"),
    "excitation": ("k", "belief", "loglik", "x_hat", "xi", "u", "delta", "const", "fs", "is_", "ws"),
    "metric": ("k", "x", "mode", "belief", "K", "u", "delta", "div", "const", "fs", "is_", "ws"),
}
REFERENCE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "observer": ("k", "setup", "state", "y", "u", "x_hat", "belief", "loglik"),
    "detector": ("k", "setup", "state", "innovation", "modes", "belief"),
    "control": ("k", "setup", "state", "modes", "belief", "x_hat"),
    "excitation": ("k", "setup", "state", "belief", "loglik", "x_hat", "xi", "u"),
    "metric": ("k", "setup", "state", "x", "modes", "belief", "K", "u", "delta", "alive"),
}
WORKSPACE_PARAMETERS = ("const",)


def _where(fn: Callable) -> str:
    try:
        return f"{inspect.getsourcefile(fn)}:{inspect.getsourcelines(fn)[1]}"
    except (OSError, TypeError):
        code = getattr(fn, "__code__", None)
        return f"{code.co_filename}:{code.co_firstlineno}" if code is not None else "?"


def check_hook_parameters(label: str, attribute: str, fn: Callable, expected: tuple[str, ...], *,
                          skip_self: bool = False) -> None:  # fmt: skip
    """Refuse ``fn`` unless its parameters are ``expected`` in order (a name may carry a leading
    ``_`` when unused; parameters after them need defaults), with one line naming the component
    (``label``), the hook and ``file:line``."""
    fn = getattr(fn, "py_func", fn)  # a numba dispatcher: its Python function
    try:
        parameters = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return  # a callable without a signature: nothing to compare
    if skip_self and parameters and parameters[0].name == "self":
        parameters = parameters[1:]
    positional = [p for p in parameters if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    variadic = any(p.kind == p.VAR_POSITIONAL for p in parameters)
    names = [p.name for p in positional]
    head = f"{label}: {attribute} {getattr(fn, '__qualname__', fn)}({', '.join(names)}) at {_where(fn)}"
    contract = f"the contract is ({', '.join(expected)}), passed by position"
    for i, want in enumerate(expected):
        if i >= len(names):
            if variadic:
                return
            raise DcgameError(f"{head}: takes {len(names)} parameters, {contract}")
        if names[i] not in (want, f"_{want}"):
            raise DcgameError(f"{head}: parameter {i + 1} is {names[i]!r} where {contract}")
    extra = [p.name for p in positional[len(expected) :] if p.default is p.empty]
    if extra:
        raise DcgameError(f"{head}: parameter {extra[0]!r} has no default, {contract}")


@dataclass(frozen=True)
class RunInfo:
    """What a component may know about the run when it sets up.

    Attributes
    ----------
    n_trajectories, horizon : int
        N and T.
    R : array (N, m, m)
        Control weights.
    beta : array (N,)
        Configured detector sensitivities β.
    initial_modes : array (N,) of int
        θ_0 of each trajectory.
    max_switches : int
        The largest number of schedule switches of any trajectory.
    """

    n_trajectories: int
    horizon: int
    R: np.ndarray
    beta: np.ndarray
    initial_modes: np.ndarray
    max_switches: int


@dataclass
class Setup:
    """What a component derived for one simulation: constants and initial state.

    ``const`` / ``fstate`` / ``istate`` feed the compiled kernel (see the module docstring);
    ``data`` holds anything else the numpy reference needs.
    """

    const: tuple = ()
    fstate: np.ndarray | None = None
    istate: np.ndarray | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def normalise(self, n_trajectories: int) -> None:
        """Make ``fstate`` / ``istate`` contiguous (N, ·) arrays (empty (N, 0) where none) and
        ``const`` a non-empty tuple, as the kernel's signature wants."""
        fstate, istate = empty_state(n_trajectories)
        if self.fstate is not None:
            fstate = np.ascontiguousarray(self.fstate, dtype=np.float64).reshape(n_trajectories, -1)
        if self.istate is not None:
            istate = np.ascontiguousarray(self.istate, dtype=np.int64).reshape(n_trajectories, -1)
        self.fstate, self.istate = fstate, istate
        self.const = _writable(tuple(self.const)) if self.const else (np.zeros(1),)


def _writable(value: Any) -> Any:
    """``value`` with read-only arrays (a frozen model's) copied: numba types read-only arrays
    differently, and one kernel signature per combination means one compilation, not two."""
    if isinstance(value, tuple):
        return tuple(_writable(v) for v in value)
    if isinstance(value, np.ndarray) and not value.flags.writeable:
        return np.array(value, order="C")
    return value


def empty_state(n_trajectories: int) -> tuple[np.ndarray, np.ndarray]:
    """Float and integer per-trajectory state arrays with no columns, (N, 0)."""
    return np.zeros((n_trajectories, 0)), np.zeros((n_trajectories, 0), dtype=np.int64)


@dataclasses.dataclass(frozen=True)
class StepComponent(Component):
    """Common simulation interface of the five kinds (abstract; see the module docstring)."""

    compiled_step: ClassVar[Callable | None] = None
    compiled_workspace: ClassVar[Callable | None] = None
    compiled_functions: ClassVar[tuple[Callable, ...]] = ()
    compiled_imports: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        cls._check_hooks()  # before registering: a refused class is never named by a study
        super().__init_subclass__(**kwargs)

    @classmethod
    def _check_hooks(cls) -> None:
        """The hooks this class defines take the contract's parameters (:data:`HOOK_PARAMETERS`)."""
        kind = cls.kind
        if kind not in HOOK_PARAMETERS:
            return
        label = f"{kind} {cls.__dict__['name']!r} ({cls.__qualname__})" if cls.__dict__.get("name") else (
            f"{kind} {cls.__qualname__}")  # fmt: skip
        own = cls.__dict__
        if own.get("compiled_step") is not None:
            check_hook_parameters(label, "compiled_step", own["compiled_step"], HOOK_PARAMETERS[kind])
        if own.get("compiled_workspace") is not None:
            workspace = own["compiled_workspace"]
            check_hook_parameters(label, "compiled_workspace", workspace, WORKSPACE_PARAMETERS)
        if callable(own.get("reference_step")):
            check_hook_parameters(label, "reference_step", own["reference_step"], REFERENCE_PARAMETERS[kind],
                                  skip_self=True)  # fmt: skip

    def setup(self, model: Any, run: RunInfo) -> Setup:
        """Constants and initial state for one simulation (default: none)."""
        return Setup()

    def reference_state(self, setup: Setup) -> Any:
        """The numpy path's mutable state (default: copies of the initial state arrays, which the
        engine has normalised to (N, F) and (N, G) arrays)."""
        return {
            "fstate": np.array(setup.fstate, dtype=float),
            "istate": np.array(setup.istate, dtype=np.int64),
        }

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        """Result fields from the final compiled state (default: none)."""
        return {}

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        """Result fields from the final numpy state (default: :meth:`finish` on its arrays)."""
        return self.finish(setup, state["fstate"], state["istate"])

    def compiled_constants(self) -> dict[str, bool | int | float]:
        """Compile-time constants of the compiled functions (default: none).

        Each name, read in the component's compiled functions as a global, is replaced by its
        value when the kernel is composed, and an ``if`` on it keeps only the branch taken
        (:func:`dcgame.engine.inline.fold_constants`). So a parameter that picks code paths
        can be compiled only into the path it picks: each value gives its own kernel module
        (and cached kernel), composed from the same source. Other parameters are data (in
        ``Setup``) and share one kernel. Names must be unique across components (prefix them
        with the component's name). The composer asks a component class passed for composition
        in place of an instance for the constants of its default parameters.
        """
        return {}

    def compiled_key(self) -> tuple:
        """What selects this component's compiled code: its class and its compiled constants."""
        return (type(self).__module__, type(self).__qualname__, *sorted(self.compiled_constants().items()))


@dataclasses.dataclass(frozen=True)
class ObserverBank(StepComponent):
    """``reference_step(k, setup, state, y (N,p), u (N,m), x_hat (N,M,n), belief (N,M), loglik
    (N,M)) -> (x_hat, innovation (N,M,p), state)``.

    ``belief`` is π_{k−1} (read-only). ``writes_loglik``: the observer writes its innovation
    log-likelihoods log 𝓛_k into ``loglik`` in place, for a detector with ``observer_loglik``.
    """

    kind: ClassVar[str] = "observer"
    writes_loglik: ClassVar[bool] = False


@dataclasses.dataclass(frozen=True)
class DetectorRule(StepComponent):
    """``reference_step(k, setup, state, innovation (N,M,p), modes (N,), belief (N,M)) -> (belief,
    loglik (N,M), state)``; ``initial_belief(initial_modes, n_modes) -> (N, M)``.

    ``modes`` (compiled: ``mode`` (L,)) are the true θ_k of the step. They are there for the oracle
    detector (the lower bound: the true mode handed to the controller); a real detector ignores
    them and sees the plant only through the innovations.

    ``observer_loglik``: the rule reads log 𝓛_k from its observer instead of computing it; the
    numpy driver then calls ``reference_step(…, belief, loglik=loglik)``.

    ``reads_beta``: the rule's update reads the scenario's sensitivity β (``RunInfo.beta``); for
    any other rule β changes nothing (the explorer shows its β controls only for these)."""

    kind: ClassVar[str] = "detector"
    observer_loglik: ClassVar[bool] = False
    reads_beta: ClassVar[bool] = False

    def pair_observer(self, observer: ObserverBank | None, model: Any) -> ObserverBank | None:
        """The observer this rule runs with: ``observer`` as given (``None``: the engine's default
        bank). A rule that needs its own observer returns it for ``None`` and refuses, with
        :class:`~dcgame.errors.DcgameError` naming ``observer``, one that does not fit."""
        if observer is not None and type(observer).writes_loglik and not self.observer_loglik:
            raise DcgameError(
                f"observer: the {type(observer).name or type(observer).__name__} observer writes its own "
                f"log-likelihoods for a detector that reads them; detector "
                f"{type(self).name or type(self).__name__!r} does not"
            )
        return observer

    def initial_belief(self, initial_modes: np.ndarray, n_modes: int) -> np.ndarray:
        """π_{−1}: uniform by default."""
        return np.full((len(initial_modes), n_modes), 1.0 / n_modes)


@dataclasses.dataclass(frozen=True)
class ControlLaw(StepComponent):
    """``reference_step(k, setup, state, modes (N,), belief (N,M), x_hat (N,M,n)) -> (estimate
    (N,n), u (N,m), K (N,m,n), state)``; ``modes`` are the true θ_k (for oracle bounds only)."""

    kind: ClassVar[str] = "control"


@dataclasses.dataclass(frozen=True)
class Excitation(StepComponent):
    """``reference_step(k, setup, state, belief (N,M), loglik (N,M), x_hat (N,M,n), xi (N,m),
    u (N,m)) -> (u, delta (N,m), state)``: the excited input u_k and the probe δ_k it added.

    ``uses_dither``: the driver delivers ξ_k from the dither stream of each noise seed (else 0)."""

    kind: ClassVar[str] = "excitation"
    uses_dither: ClassVar[bool] = False


@dataclasses.dataclass(frozen=True)
class MetricSet(StepComponent):
    """``reference_step(k, setup, state, x (N,n), modes (N,), belief (N,M), K (N,m,n), u (N,m),
    delta (N,m), alive (N,)) -> state``."""

    kind: ClassVar[str] = "metric"
