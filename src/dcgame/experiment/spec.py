"""The one experiment specification: frozen dataclasses experiment → parts → scenarios.

:class:`StudyConfig` (the experiment) holds the plant, the observer, the default detector, the
control-weight grid, the horizon, the scenarios and the parts; a :class:`PartConfig` names some
scenarios and seeds and the tables it writes; a :class:`Scenario` is a schedule θ_k, a detector
sensitivity β, detector settings and, optionally, the step components that replace the paper's
(detector rule, control law, excitation, metrics). A :class:`Sweep` is what the runner executes: one part,
resolved (its scenarios, seeds, r_s grid, observer gains …).

Everything derived from a specification — the campaign fingerprint, the manifest, the TOML study
file — walks :func:`dataclasses.fields` (:func:`to_plain`), so a field added to any of these
classes is fingerprinted, written and compared without editing a list of fields anywhere. A
field whose value never changes a number (the compiled kernel family) says so in its metadata
(``metadata={"fingerprint": False}``) and is left out of the fingerprint only.

A field's place in a study file is its name, or ``metadata={"toml": "section.key"}`` when the
file spells it differently (``R0`` is ``controller.R``); :func:`dcgame.experiment.toml.study_data`
reads nothing else.

Component-valued fields (:class:`dcgame.components.base.Component`) serialise as
``{"name": …, "params": {…}}``: a scenario's ``rule``, ``control``, ``excitation`` and
``metrics`` are registered components, written to and read from study files by name
(:func:`dcgame.components.base.build_component`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from ..checks import check_integer, check_positive, is_number, type_text
from ..components.base import Component, component_params
from ..controller import weight_matrices
from ..detector import DetectorConfig
from ..engine import StreamingBatch, TrajectoryBatch
from ..errors import DcgameError
from ..gaintable import GainTable, build_gain_table
from ..model import SwitchedLinearModel
from ..observers import fixed_gains, kalman_gain_sequence, steady_state_kalman_gains
from ..schedules import Schedule

__all__ = [
    "Scenario",
    "ScenarioConfig",
    "Sweep",
    "ObserverConfig",
    "ContinuousTimePlant",
    "SampledPlant",
    "van_loan",
    "ControlFallback",
    "ContinuousNoisePlant",
    "NOISE_FORMS",
    "zero_order_hold",
    "OutputConfig",
    "PartConfig",
    "DetectorEntry",
    "TEMPERED_FAMILY",
    "BETA_RULES",
    "StudyConfig",
    "to_plain",
    "fingerprint",
    "SCENARIO_COMPONENTS",
    "validate_component",
    "field_error",
    "DIGEST_ABOVE",
]

# Arrays with more entries than this are fingerprinted by shape and SHA-256 instead of listed.
DIGEST_ABOVE = 256


# --------------------------------------------------------------------------------------------
# Deriving plain data from the fields


def _array_digest(array: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(array, dtype=np.float64)
    return {"shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}


# Metadata of fields added after 0.2 whose default means "as before": at their default they are
# left out of the fingerprint, so a study that 0.2 could express keeps its 0.2 fingerprint
# (manifests compare; campaign folders also check their format version, which did change).
ADDED_IN_0_3 = {"omit_default": True}


def _is_default(owner: Any, f: dataclasses.Field) -> bool:
    value = getattr(owner, f.name)
    if f.default is not dataclasses.MISSING:
        default = f.default
    elif f.default_factory is not dataclasses.MISSING:
        default = f.default_factory()
    else:
        return False
    return value is default or (type(value) is type(default) and value == default)


def to_plain(value: Any, *, for_fingerprint: bool = False) -> Any:
    """Plain JSON-able data from a specification value, derived from its dataclass fields.

    Dataclasses become ``{field: value}`` over :func:`dataclasses.fields` (plus ``"kind"`` for a
    class that defines one, e.g. schedules); components become ``{"name", "params"}``; arrays
    become nested lists; non-finite floats become ``"nan"``, ``"inf"``, ``"-inf"`` (strict JSON).

    Parameters
    ----------
    for_fingerprint : bool
        Leave out fields marked ``metadata={"fingerprint": False}``, and replace arrays of more
        than :data:`DIGEST_ABOVE` entries by their shape and SHA-256.
    """
    if isinstance(value, Component):
        params = component_params(value)
        if for_fingerprint:  # a parameter added later, at its default: older fingerprints stay
            params = {f.name: params[f.name] for f in dataclasses.fields(value)
                      if not (f.metadata.get("omit_default") and _is_default(value, f))}  # fmt: skip
        return {"name": type(value).name, "params": to_plain(params, for_fingerprint=for_fingerprint)}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out: dict[str, Any] = {}
        kind = getattr(type(value), "kind", None)
        if isinstance(kind, str) and kind:
            out["kind"] = kind
        for f in dataclasses.fields(value):
            if for_fingerprint and not f.metadata.get("fingerprint", True):
                continue
            if for_fingerprint and f.metadata.get("omit_default") and _is_default(value, f):
                continue  # a field added later, at its default: fingerprints of older specs stay
            if not f.metadata.get("plain", True):
                continue
            # A renamed field keeps its old key in fingerprints (older fingerprints stay valid).
            key = f.metadata.get("fingerprint_key", f.name) if for_fingerprint else f.name
            out[key] = to_plain(getattr(value, f.name), for_fingerprint=for_fingerprint)
        return out
    if isinstance(value, np.ndarray):
        if for_fingerprint and value.size > DIGEST_ABOVE:
            return _array_digest(value)
        return to_plain(value.tolist(), for_fingerprint=for_fingerprint)
    if isinstance(value, dict):
        return {str(k): to_plain(v, for_fingerprint=for_fingerprint) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_plain(v, for_fingerprint=for_fingerprint) for v in value]
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        value = float(value)
        return value if math.isfinite(value) else repr(value)
    return value


def canonical_json(data: Any) -> str:
    """Sorted keys, no spaces, ASCII: the text a fingerprint hashes."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)


def fingerprint(value: Any) -> str:
    """SHA-256 (hex) of the canonical JSON of ``to_plain(value, for_fingerprint=True)``."""
    data = value if isinstance(value, dict) else to_plain(value, for_fingerprint=True)
    return hashlib.sha256(canonical_json(data).encode("ascii")).hexdigest()


# --------------------------------------------------------------------------------------------
# Scenarios and the runnable part


# The component fields of a scenario: field name -> component kind (see dcgame.components.kinds).
SCENARIO_COMPONENTS = {
    "rule": "detector",
    "control": "control",
    "excitation": "excitation",
    "metrics": "metric",
}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A named schedule θ_k with the step components that run on it.

    Parameters
    ----------
    name : str
    schedule : Schedule
    beta : float
        β > 0 of the tempered update π_k ∝ π_{k-1}·𝓛_k^β (read by the tempered-Bayes family of
        detector rules and the ``imm`` rule; other rules ignore it).
    detector : DetectorConfig, optional
        This scenario's detector settings; ``None``: the sweep's. Without ``rule`` they configure
        the default tempered Bayes rule; with ``rule`` only their ``threshold`` is used (the
        delay metric's, unless ``metrics`` is given).
    schedule_name : str
        The name of the schedule in the study file (``""``: its kind).
    redraw_per_seed : bool
        Markov schedules only: each noise seed gets its own realisation of the chain, seeded by
        (schedule seed, noise seed).
    rule : detector component, optional
        The detector rule (e.g. :class:`~dcgame.changedetection.CusumDetector`); ``None``: tempered
        Bayes with β and the detector settings.
    control : control component, optional
        The control law; ``None``: belief LQR, or the study's gain table when it has one.
    excitation : excitation component, optional
        ``None``: no excitation (u_k as the control law computes it).
    metrics : metric component, optional
        One metric component (a richer one extends the paper's, as
        :class:`~dcgame.remedies.CostMetrics` does); ``None``: the paper's metrics with the
        detector settings' threshold.

    The kinds of the component fields are checked here; their parameters are checked against the
    plant (``validate(model)``) when a :class:`Sweep` or a :class:`StudyConfig` is built.
    """

    name: str
    schedule: Schedule
    beta: float = 1.0
    detector: DetectorConfig | None = None
    schedule_name: str = ""
    redraw_per_seed: bool = False
    rule: Component | None = field(default=None, metadata=ADDED_IN_0_3)
    control: Component | None = field(default=None, metadata=ADDED_IN_0_3)
    excitation: Component | None = field(default=None, metadata=ADDED_IN_0_3)
    metrics: Component | None = field(default=None, metadata=ADDED_IN_0_3)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise DcgameError(f"scenario.name: expected a non-empty string, got {type_text(self.name)}")
        if not isinstance(self.schedule, Schedule):
            got = type_text(self.schedule)
            raise DcgameError(f"scenario {self.name!r}: schedule: expected a Schedule, got {got}")
        check_positive(f"scenario {self.name!r}: beta", self.beta)  # as scenarios[i].beta of a study file
        if self.detector is not None and not isinstance(self.detector, DetectorConfig | Component):
            raise DcgameError(
                f"scenario {self.name!r}: detector: expected a DetectorConfig, got {type_text(self.detector)}"
            )
        for name, kind in SCENARIO_COMPONENTS.items():
            value = getattr(self, name)
            if value is not None and (not isinstance(value, Component) or type(value).kind != kind):
                got = type(value).kind if isinstance(value, Component) else type(value).__name__
                raise DcgameError(f"scenario {self.name!r}: {name}: expected a {kind} component, got {got}")

    def components(self) -> dict[str, Component]:
        """The component fields that are set, ``{field: component}``."""
        return {name: getattr(self, name) for name in SCENARIO_COMPONENTS if getattr(self, name) is not None}

    def validate(self, model: SwitchedLinearModel, where: str | None = None) -> None:
        """Check every component field against ``model`` (``validate(model)``), naming the field
        as ``<where>.<field>`` (default ``scenario '<name>'``) in the one-line error."""
        where = where or f"scenario {self.name!r}"
        for name, component in self.components().items():
            validate_component(component, model, f"{where}.{name}")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Scenario) and to_plain(self) == to_plain(other)

    def __hash__(self) -> int:
        return hash(canonical_json(to_plain(self)))


def validate_component(component: Component, model: SwitchedLinearModel, field: str) -> None:
    """``component.validate(model)``, its one-line error naming ``field`` (see :func:`field_error`)."""
    try:
        component.validate(model)
    except DcgameError as exc:
        raise field_error(exc, field, (type(component).kind, type(component).name)) from None


def field_error(exc: DcgameError, field: str, heads: Sequence[str]) -> DcgameError:
    """``exc`` re-worded to name ``field``.

    A component's own messages name its kind or its name (``detector.h: …``, ``mjls.transition:
    …``) or just the parameter (``sigma: …``); a leading kind or name is replaced by ``field``
    (``scenarios[0].rule.h: …``), any other message is prefixed with ``field.`` when it starts
    with a parameter name, else with ``field: ``.
    """
    message = str(exc)
    for head in heads:
        if head and (message.startswith(f"{head}.") or message.startswith(f"{head}:")):
            return DcgameError(field + message[len(head) :])
    first = message.split(":", 1)[0]
    if first.isidentifier():
        return DcgameError(f"{field}.{message}")
    return DcgameError(f"{field}: {message}")


ScenarioConfig = Scenario  # the name study files used in 0.1


@dataclass(frozen=True, eq=False)
class Sweep:
    """One runnable part: scenarios × r_s × seeds on one model.

    Parameters
    ----------
    model : SwitchedLinearModel
    scenarios : sequence of Scenario
    r_s : sequence of float
        Control weights R = r_s·R₀; must contain ``baseline_r_s``.
    seeds : sequence of int
        Noise seeds (common random numbers, see :mod:`dcgame.noise`).
    horizon : int
        T.
    baseline_r_s : float
        The r_s that relative costs are normalised by (paper: 0.25).
    detector : DetectorConfig
        The detector of scenarios that do not set their own.
    observer_gains : array (T_c, M, n, p), optional
        Default: the time-varying Kalman filters.
    gain_table : (intervals, degree), optional
        Approximate K(π) by a piecewise-Chebyshev table (two-mode plants; see
        :mod:`dcgame.gaintable`) instead of solving the DARE at every step. ``None``: exact.
    kernel : {"auto", "lanes", "scalar"}
        The compiled block kernel (see :func:`dcgame.engine.simulate`); it never changes a
        result, only the speed, so it is not part of the fingerprint.
    divergence_bound : float
        ‖x_k‖ above this (or non-finite) marks a trajectory diverged at step k.
    R0 : array (m, m), optional
        Base control weight (positive definite); default I.
    """

    model: SwitchedLinearModel
    scenarios: tuple[Scenario, ...]
    r_s: tuple[float, ...]
    seeds: tuple[int, ...]
    horizon: int
    baseline_r_s: float
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    observer_gains: np.ndarray | None = None
    gain_table: tuple[int, int] | None = None
    kernel: str = field(default="auto", metadata={"fingerprint": False})
    divergence_bound: float = 1e8
    R0: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.model, SwitchedLinearModel):
            raise DcgameError(f"model: expected a SwitchedLinearModel, got {type_text(self.model)}")
        for name, kind in (("scenarios", "scenarios"), ("r_s", "numbers"), ("seeds", "seeds")):
            value = getattr(self, name)
            if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
                raise DcgameError(f"{name}: expected a sequence of {kind}, got {type_text(value)}")
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        for i, scenario in enumerate(self.scenarios):
            if not isinstance(scenario, Scenario):
                raise DcgameError(f"scenarios[{i}]: expected a Scenario, got {type_text(scenario)}")
        r_s = tuple(self.r_s)
        for i, r in enumerate(r_s):
            if not is_number(r):
                raise DcgameError(f"r_s[{i}]: expected a number, got {type_text(r)}")
        object.__setattr__(self, "r_s", tuple(float(r) for r in r_s))
        seeds = tuple(check_integer(f"seeds[{i}]", s, what="an integer") for i, s in enumerate(self.seeds))
        object.__setattr__(self, "seeds", seeds)
        if not is_number(self.horizon) or int(self.horizon) != self.horizon or self.horizon <= 0:
            raise DcgameError(f"horizon: expected a positive integer, got {self.horizon!r}")
        if not is_number(self.baseline_r_s):
            raise DcgameError(f"baseline_r_s: expected a number, got {type_text(self.baseline_r_s)}")
        if not isinstance(self.detector, DetectorConfig):
            raise DcgameError(f"detector: expected a DetectorConfig, got {type_text(self.detector)}")
        if not is_number(self.divergence_bound):
            got = type_text(self.divergence_bound)
            raise DcgameError(f"divergence_bound: expected a positive number, got {got}")
        if not self.scenarios:
            raise DcgameError("scenarios: expected at least one scenario")
        names = [s.name for s in self.scenarios]
        if len(set(names)) != len(names):
            raise DcgameError("scenarios: names must be unique")
        if not self.r_s or any(not np.isfinite(r) or r <= 0 for r in self.r_s):
            raise DcgameError(f"r_s: expected values > 0, got {list(self.r_s)}")
        if self.baseline_r_s not in self.r_s:
            raise DcgameError(f"baseline_r_s: {self.baseline_r_s} is not in r_s {list(self.r_s)}")
        if not self.seeds:
            raise DcgameError("seeds: expected at least one seed")
        if min(self.seeds) < 0 or max(self.seeds) > 2**63 - 1:
            raise DcgameError(
                f"seeds: expected integers from 0 to 2^63 - 1, got {min(self.seeds)}..{max(self.seeds)}"
            )
        if not self.divergence_bound > 0:
            raise DcgameError(f"divergence_bound: expected a positive number, got {self.divergence_bound}")
        for s in self.scenarios:
            if s.schedule.max_mode() >= self.model.n_modes:
                raise DcgameError(
                    f"scenario {s.name!r}: schedule visits mode {s.schedule.max_mode()}, "
                    f"but the model has {self.model.n_modes} modes"
                )
            (s.detector or self.detector).validate(self.model.n_modes)
            s.validate(self.model)
        self.detector.validate(self.model.n_modes)
        if self.R0 is not None:
            R0 = np.asarray(self.R0, dtype=float)
            m = self.model.n_inputs
            if R0.shape != (m, m):
                raise DcgameError(f"R0: expected {m}x{m}, got {'x'.join(map(str, R0.shape))}")
            object.__setattr__(self, "R0", R0)
        if self.gain_table is not None:
            intervals, degree = self.gain_table
            if self.model.n_modes != 2 or intervals < 1 or degree < 0:
                raise DcgameError(
                    "gain_table: needs a two-mode plant, intervals >= 1 and degree >= 0, "
                    f"got {self.model.n_modes} modes and {self.gain_table}"
                )
            object.__setattr__(self, "gain_table", (int(intervals), int(degree)))

    @property
    def n_trajectories(self) -> int:
        """Seeds × scenarios × r_s."""
        return len(self.seeds) * len(self.scenarios) * len(self.r_s)

    def weights(self, r_s: np.ndarray) -> np.ndarray:
        """R = r_s·R₀ for each entry of ``r_s`` (N,), shape (N, m, m)."""
        if self.R0 is None:
            return weight_matrices(r_s, self.model.n_inputs)
        return np.asarray(r_s, dtype=float)[:, None, None] * self.R0

    def build_gain_table(self) -> GainTable | None:
        """The gain table for this sweep's r_s values, or None for the exact engine."""
        if self.gain_table is None:
            return None
        intervals, degree = self.gain_table
        R = self.weights(np.asarray(self.r_s))
        return build_gain_table(self.model, R, intervals=intervals, degree=degree)

    def with_seeds(self, seeds: Sequence[int]) -> Sweep:
        """The same sweep on other seeds (chunks of a campaign)."""
        return replace(self, seeds=tuple(seeds))

    def streaming_batch(self) -> tuple[StreamingBatch, pd.DataFrame]:
        """The engine batch of every scenario (schedules and noise produced block by block) and a
        frame labelling its rows, seed-major, then scenario, then r_s. The runner groups
        scenarios by detector instead; this is the whole sweep as one batch."""
        from .runner import _batch

        return _batch(self, self.scenarios)

    def batch(self) -> tuple[TrajectoryBatch, pd.DataFrame]:
        """Like :meth:`streaming_batch`, with the noise and schedules materialised as arrays."""
        streaming, labels = self.streaming_batch()
        return streaming.materialise(self.model), labels


# --------------------------------------------------------------------------------------------
# The experiment: plant sampling, observer, outputs, parts


def zero_order_hold(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample dx/dt = A_c x + B_c u with a zero-order hold every ``dt``: per mode (M, n, n), (M, n, m).

    A_d = exp(A_c·dt), B_d = ∫_0^dt exp(A_c·s) ds·B_c, through :func:`scipy.signal.cont2discrete`.
    """
    from scipy.signal import cont2discrete

    Ad, Bd = [], []
    for Ac, Bc in zip(A, B):
        n, m = Bc.shape
        a, b, *_ = cont2discrete((Ac, Bc, np.eye(n), np.zeros((n, m))), dt, method="zoh")
        Ad.append(a)
        Bd.append(b)
    return np.stack(Ad), np.stack(Bd)


def van_loan(A: np.ndarray, W: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Van Loan's discretisation of dx = A_c x dt + dβ, E[dβ dβᵀ] = W_c dt, over one sample ``dt``.

    With the block matrix F = expm([[−A_c, W_c], [0, A_cᵀ]]·dt) = [[·, F_12], [0, F_22]]
    (Van Loan 1978): A_d = F_22ᵀ = exp(A_c·dt) and W_d = F_22ᵀ F_12 = ∫_0^dt e^{A_c s} W_c
    e^{A_cᵀ s} ds, the covariance of the noise accumulated over one sample.

    Parameters
    ----------
    A : array (n, n)
        A_c.
    W : array (n, n)
        W_c, the intensity (spectral density) of the continuous-time process noise.
    dt : float

    Returns
    -------
    (A_d, W_d) : arrays (n, n); W_d symmetrised.
    """
    from scipy.linalg import expm

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -A
    block[:n, n:] = W
    block[n:, n:] = A.T
    F = expm(block * dt)
    Ad = F[n:, n:].T
    Wd = Ad @ F[:n, n:]
    return Ad, 0.5 * (Wd + Wd.T)


NOISE_FORMS = ("sampled", "continuous")


@dataclass(frozen=True, eq=False)
class ContinuousTimePlant:
    """Continuous-time mode dynamics dx/dt = A_c,i x + B_c,i u, sampled every ``dt`` (zero-order hold).

    ``A`` (M, n, n) and ``B`` (M, n, m) are the continuous-time matrices as given (``plant.dt``
    in a study file); the model of the study holds their samples (:meth:`discretise`). The
    covariances Σ_w, Σ_v and weights Q_i of the model are per sample, as given (not converted):
    ``plant.noise = "sampled"``, the default. :class:`ContinuousNoisePlant` converts them.
    """

    A: np.ndarray
    B: np.ndarray
    dt: float
    noise = "sampled"

    def discretise(self) -> tuple[np.ndarray, np.ndarray]:
        """(A_d, B_d) per mode (see :func:`zero_order_hold`)."""
        return zero_order_hold(self.A, self.B, self.dt)


@dataclass(frozen=True, eq=False)
class ContinuousNoisePlant(ContinuousTimePlant):
    """A :class:`ContinuousTimePlant` with continuous-time noise (``plant.noise = "continuous"``).

    ``W`` (n, n) is the intensity W_c of the process noise (dx = A_c x dt + B_c u dt + dβ,
    E[dβ dβᵀ] = W_c dt) and ``V`` (p, p) the intensity V_c of white measurement noise averaged
    over each sample by an ideal anti-aliasing (integrate-and-dump) filter. The model holds
    Σ_w = W_d by Van Loan's method (:func:`van_loan`) and Σ_v = V_c / dt (:meth:`discretise_noise`).
    The manifest keeps W_c, V_c here (``resolved.continuous_time``) and Σ_w, Σ_v in
    ``resolved.model``.
    """

    W: np.ndarray = None  # type: ignore[assignment]
    V: np.ndarray = None  # type: ignore[assignment]
    noise: str = "continuous"

    def __post_init__(self) -> None:
        if self.noise != "continuous":
            raise DcgameError(f"plant.noise: expected 'continuous' here, got {self.noise!r}")

    def discretise_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """(Σ_w, Σ_v) per sample from the continuous-time intensities.

        Σ_w = ∫_0^dt e^{A_c s} W_c e^{A_cᵀ s} ds (:func:`van_loan`) with each mode's A_c; the
        plant has one Σ_w for all modes, so the modes must give the same one (equal A_c, as
        for actuator and sensor faults), else :class:`DcgameError` naming ``plant.noise``.
        Σ_v = V_c / dt.
        """
        Ws = [van_loan(Ac, self.W, self.dt)[1] for Ac in self.A]
        scale = max(1.0, float(np.max(np.abs(Ws[0]))))
        for i, Wi in enumerate(Ws[1:], start=1):
            if not np.allclose(Wi, Ws[0], rtol=1e-12, atol=1e-14 * scale):
                raise DcgameError(
                    f"plant.noise: 'continuous' gives mode {i} another sampled W than mode 0 (their A "
                    "differ; one W for all modes needs equal A), or give noise = 'sampled'"
                )
        return Ws[0], np.asarray(self.V, dtype=float) / self.dt


SampledPlant = ContinuousTimePlant  # the name before 0.3


@dataclass(frozen=True, eq=False)
class ControlFallback:
    """``controller.unstabilisable = "mjls"``: the control law where the belief-averaged plant is
    not stabilisable, instead of refusing the plant.

    Every scenario without its own ``control`` runs the belief-weighted Markov-jump LQR
    (:class:`dcgame.remedies.mjls.MarkovJumpLQR`, ``use = "belief"``: u = −Σ_i π_i K_i x̂ with the
    coupled-Riccati gains K_i of the design transition matrix Π), which needs the plant to be
    mean-square stabilisable under Π, not every averaged pair (Ā(π), B̄(π)) stabilisable.

    Parameters
    ----------
    transition : array (M, M)
        Π of the MJLS design (``controller.mjls_transition``; default a mean dwell of 200 steps).
    region : array (G, M)
        The beliefs of the simplex grid (:func:`dcgame.experiment.toml.belief_grid`) where
        (Ā(π), B̄(π)) is not stabilisable: where the belief LQR would have had no gain (derived
        from the plant; in the manifest, not in fingerprints).
    """

    transition: np.ndarray
    region: np.ndarray = field(default=None, metadata={"fingerprint": False})  # type: ignore[assignment]
    kind = "mjls"


@dataclass(frozen=True, eq=False)
class ObserverConfig:
    """Observer bank (paper eq. mode_observer): ``kind`` and, for fixed gains, L_i (M, n, p).

    ``kalman``: time-varying Kalman filters from P_0 (default I); ``steady_kalman``: their
    steady-state gains; ``fixed``: user gains L_i with (I − L_iC_i)A_i Schur stable.
    """

    kind: str = "kalman"
    L: np.ndarray | None = None
    P0: np.ndarray | None = None

    def gains(self, model: SwitchedLinearModel, horizon: int) -> np.ndarray | None:
        """The gain sequence (T_c, M, n, p) for the engine; ``None`` is the engine's default Kalman bank."""
        if self.kind == "kalman":
            return None if self.P0 is None else kalman_gain_sequence(model, horizon, P0=self.P0)
        if self.kind == "steady_kalman":
            return steady_state_kalman_gains(model)
        return fixed_gains(model, self.L)


# Detector rules that read β and the detector settings (floor, initial weight, transition prior).
TEMPERED_FAMILY = ("tempered_bayes", "weak_evidence", "entropy")
# Detector rules that read β (a [[detectors]] entry may set it): the tempered family and the IMM,
# whose mode probability is tempered by β (docs/detectors.md); the IMM has its own settings.
BETA_RULES = (*TEMPERED_FAMILY, "imm")


@dataclass(frozen=True, eq=False)
class DetectorEntry:
    """One entry of a study's ``[[detectors]]`` table: a named detector rule that every scenario
    is also run with (on the same noise, common random numbers).

    Parameters
    ----------
    name : str
        The entry's name: the ``detector`` column of the tables.
    rule : str
        A registered detector rule (``tempered_bayes``, ``cusum``, ``shiryaev_roberts``,
        ``window_glr``, ``oracle``, …; :func:`dcgame.components.base.component_names`).
    params : dict
        The rule's parameters given in the file; the others take the rule's defaults, except
        for the tempered-Bayes family, whose ``floor``, ``initial_weight`` and ``transition``
        default to each scenario's detector settings.
    beta : float, optional
        β of the tempered-Bayes family and of ``imm`` (replaces the scenarios' β); ``None``: the
        scenarios' β.
    curve : str
        The operating curve the entry is a point of: the name of the study-file entry whose
        threshold grid (``h = [..]`` or ``h = {start, stop, num}``) it was expanded from; ``""``
        for an entry written with one threshold.
    """

    name: str
    rule: str
    params: dict[str, Any] = field(default_factory=dict)
    beta: float | None = None
    curve: str = field(default="", metadata=ADDED_IN_0_3)

    def component(self, settings: DetectorConfig) -> Component | None:
        """The rule for a scenario with detector ``settings``; ``None`` is the default step
        (tempered Bayes with exactly the scenario's settings)."""
        from ..components.base import build_component

        if self.rule in TEMPERED_FAMILY:
            if self.rule == "tempered_bayes" and not self.params:
                return None
            inherited = {"floor": settings.floor, "initial_weight": settings.initial_weight,
                         "transition": settings.transition}  # fmt: skip
            return build_component("detector", self.rule, {**inherited, **self.params}, field="detectors")
        return build_component("detector", self.rule, self.params, field="detectors")

    def expand(self, scenario: Scenario, settings: DetectorConfig) -> Scenario:
        """``scenario`` run with this detector: named ``<scenario>@<entry>``, its rule replaced,
        its metrics the ``detection`` set (false alarms counted) unless it has its own."""
        from ..changedetection.runmetrics import DetectionMetrics

        config = scenario.detector or settings
        metrics = scenario.metrics or DetectionMetrics(threshold=config.threshold)
        beta = scenario.beta if self.beta is None else self.beta
        return replace(scenario, name=f"{scenario.name}@{self.name}", rule=self.component(config),
                       beta=beta, metrics=metrics)  # fmt: skip

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DetectorEntry) and to_plain(self) == to_plain(other)

    def __hash__(self) -> int:
        return hash(canonical_json(to_plain(self)))


@dataclass(frozen=True)
class PartConfig:
    """One block of output tables: some scenarios on some seeds (``part1`` of the paper, say)."""

    name: str
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    tables: tuple[str, ...]
    figure: str


@dataclass(frozen=True)
class OutputConfig:
    """What ``dcgame run`` writes: figures, the column set (``extended`` or ``paper``), the format."""

    figures: bool = True
    columns: str = "extended"
    format: str = "csv"
    manifest: bool = True


@dataclass(frozen=True, eq=False)
class StudyConfig:
    """A fully validated experiment (from a study file: :func:`dcgame.experiment.toml.parse_study`).

    Attributes
    ----------
    model : SwitchedLinearModel
        The plant (A_i, B_i, C_i, Σ_w, Σ_v, Σ_i, Q_i, x_0).
    observer : ObserverConfig
    detector : DetectorConfig
        Default detector (ε, threshold, initial weight, transition prior Π).
    r_s : tuple of float
        Control-weight grid: R = r_s·R₀.
    baseline_r_s : float
        r_base of the relative cost 𝒥(r_s) = 100·J_total(r_s)/J_total(r_base).
    R0 : array (m, m)
        Positive definite base control weight (paper: I).
    horizon : int
        T.
    divergence_bound : float
        ‖x_k‖ above this (or non-finite) marks a trajectory diverged at step k.
    scenarios : tuple of Scenario
    parts : tuple of PartConfig
    outputs : OutputConfig
    title : str
    gain_table : (intervals, degree), optional
        Run with the interpolated gain table instead of the exact DARE (an approximation).
    continuous_time : ContinuousTimePlant, optional
        The continuous-time plant the model was sampled from (``plant.dt`` in a study file):
        its A_c,i, B_c,i and dt; ``model`` then holds the zero-order-hold matrices that are
        simulated. The manifest keeps both, under ``resolved.continuous_time`` and
        ``resolved.model``. (Fingerprints name this field ``sampled``, its name in 0.2.)
    detectors : tuple of DetectorEntry
        ``[[detectors]]``: every scenario of every part is run once per entry (see
        :meth:`part_scenarios`); empty: each scenario once, with its own detector.
    plugins : tuple of str
        ``plugins = [...]``: the plug-in modules (names or ``.py`` paths) loaded before the study
        was read (:mod:`dcgame.components.plugins`), as the file gives them.
    source : dict
        The parsed study file (for manifests); not part of the specification's plain data.
    """

    model: SwitchedLinearModel = field(metadata={"toml": "plant"})
    observer: ObserverConfig
    detector: DetectorConfig
    r_s: tuple[float, ...] = field(metadata={"toml": "controller.r_s"})
    baseline_r_s: float = field(metadata={"toml": "controller.baseline_r_s"})
    R0: np.ndarray = field(metadata={"toml": "controller.R"})
    horizon: int
    divergence_bound: float
    scenarios: tuple[Scenario, ...]
    parts: tuple[PartConfig, ...]
    outputs: OutputConfig = field(default_factory=OutputConfig)
    title: str = ""
    gain_table: tuple[int, int] | None = field(default=None, metadata={"toml": "controller.gain_table"})
    continuous_time: ContinuousTimePlant | None = field(
        default=None, metadata={"toml": "plant", "fingerprint_key": "sampled"}
    )
    detectors: tuple[DetectorEntry, ...] = field(default=(), metadata=ADDED_IN_0_3)
    plugins: tuple[str, ...] = field(default=(), metadata=ADDED_IN_0_3)
    control_fallback: ControlFallback | None = field(default=None, metadata=ADDED_IN_0_3)
    source: dict[str, Any] = field(default_factory=dict, metadata={"plain": False, "fingerprint": False})

    def __post_init__(self) -> None:
        object.__setattr__(self, "detectors", tuple(self.detectors))
        object.__setattr__(self, "plugins", tuple(self.plugins))
        for scenario in self.scenarios:  # the component fields against the plant, once
            scenario.validate(self.model)
        names = [d.name for d in self.detectors]
        if len(set(names)) != len(names):
            raise DcgameError("detectors: names must be unique")
        for i, entry in enumerate(self.detectors):
            for scenario in self.scenarios:
                try:
                    rule = entry.component(scenario.detector or self.detector)
                except DcgameError as exc:
                    raise field_error(exc, f"detectors[{i}]", ("detectors",)) from None
                if rule is not None:
                    validate_component(rule, self.model, f"detectors[{i}]")
                    self._check_own_observer(rule, f"detectors[{i}]")
        for i, scenario in enumerate(self.scenarios):
            if scenario.rule is not None:
                self._check_own_observer(scenario.rule, f"scenarios[{i}].rule")

    def _check_own_observer(self, rule: Component, where: str) -> None:
        """A rule that runs its own observer (``observer_loglik``: the IMM) needs the study's
        observer left at the default Kalman bank (no gains to hand over)."""
        if not getattr(type(rule), "observer_loglik", False):
            return
        bad = "kind" if self.observer.kind != "kalman" else "P0" if self.observer.P0 is not None else None
        if bad is not None:
            raise DcgameError(
                f"observer.{bad}: the {type(rule).name} detector of {where} runs its own observer "
                "(mode-matched Kalman filters with mixing, P0 = I); leave [observer] at its default"
            )

    @property
    def sampled(self) -> ContinuousTimePlant | None:
        """The name of :attr:`continuous_time` before 0.3."""
        return self.continuous_time

    def part_scenarios(self, part: PartConfig | str) -> tuple[Scenario, ...]:
        """The scenarios a part runs: its own, or with ``[[detectors]]`` each scenario once per
        listed detector (scenario-major, named ``<scenario>@<detector>``)."""
        part = self.part(part) if isinstance(part, str) else part
        scenarios = tuple(self.scenario(name) for name in part.scenarios)
        if not self.detectors:
            return scenarios
        return tuple(entry.expand(s, self.detector) for s in scenarios for entry in self.detectors)

    def detector_labels(self, part: PartConfig | str) -> dict[str, tuple[str, str]]:
        """``{run scenario name: (scenario, detector)}`` of a part run with ``[[detectors]]``."""
        part = self.part(part) if isinstance(part, str) else part
        return {f"{s}@{d.name}": (s, d.name) for s in part.scenarios for d in self.detectors}

    def scenario(self, name: str) -> Scenario:
        """The scenario called ``name``."""
        for s in self.scenarios:
            if s.name == name:
                return s
        raise DcgameError(f"scenarios: no scenario named {name!r}")

    def part(self, name: str) -> PartConfig:
        """The part called ``name``."""
        for p in self.parts:
            if p.name == name:
                return p
        raise DcgameError(f"parts: no part named {name!r}")

    def sweep(self, part: PartConfig | str) -> Sweep:
        """The runnable :class:`Sweep` of one part (validated once, here)."""
        part = self.part(part) if isinstance(part, str) else part
        return Sweep(
            model=self.model,
            scenarios=self.part_scenarios(part),
            r_s=self.r_s,
            seeds=part.seeds,
            horizon=self.horizon,
            baseline_r_s=self.baseline_r_s,
            detector=self.detector,
            observer_gains=self.observer.gains(self.model, self.horizon),
            gain_table=self.gain_table,
            divergence_bound=self.divergence_bound,
            R0=self.R0,
        )

    def to_plain(self) -> dict[str, Any]:
        """The whole specification as plain data (the manifest's ``resolved`` entry)."""
        return to_plain(self)

    def fingerprint(self) -> str:
        """SHA-256 of the specification (see :func:`fingerprint`)."""
        return fingerprint(self)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, StudyConfig) and to_plain(self) == to_plain(other)

    __hash__ = None  # type: ignore[assignment]
