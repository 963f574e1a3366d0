"""What the explorer computes, through the same sweep, runner and summary as the CLI.

This is the only module of :mod:`dcgame.explore` that imports the experiment layer
(:mod:`dcgame.experiment`: spec, runner, tables, presets; :mod:`dcgame.study`,
:mod:`dcgame.studyfile`); the server and the page only see plain data.

A *view* is two scenarios on one plant, crossed with an r_s grid and a block of seeds — the
paper's Part II cut down to one switching scenario:

- the reference: a fixed-mode schedule with sensitivity β_fixed (paper: ``fixed_beta1``);
- the switching scenario: a schedule (paper: periodic with period H) with sensitivity β.

Every (scenario, chunk of seeds) is one :func:`~dcgame.experiment.runner.run_sweep` call, cached, so
moving β or H recomputes only the switching scenario, and raising more seeds only the new chunks.
Trajectories are independent and every relative cost is normalised within its own seed and
scenario, so the assembled table (:func:`~dcgame.experiment.runner.assemble`) is the table of
one ``run_sweep`` over the whole view, row for row; the summary is
:func:`~dcgame.experiment.tables.summarise_part2` of it, i.e. the columns of ``part2_summary.csv``.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..changedetection.imm_components import IMM_DWELL, imm_transition
from ..components.base import Component, component_class
from ..detector import DetectorConfig
from ..engine import simulate
from ..errors import DcgameError
from ..experiment.presets import part2_sweep
from ..experiment.runner import assemble, run_sweep, step_components
from ..experiment.runner import warm_up as warm_up_kernels
from ..experiment.spec import Scenario, Sweep, canonical_json, to_plain, validate_component
from ..experiment.tables import PART2_SUMMARY_COLUMNS, SUMMARY_DETECTION_COLUMNS, SweepResult, summarise_part2
from ..model import SwitchedLinearModel
from ..observers import kalman_gain_sequence
from ..schedules import FixedSchedule, PeriodicSchedule, Schedule

__all__ = [
    "LIMITS",
    "CHUNK_SEEDS",
    "Cancelled",
    "ExplorerBase",
    "ViewParams",
    "RunCache",
    "DEFAULT_RUN_CACHE_BYTES",
    "DEFAULT_VIEW_CACHE_BYTES",
    "frame_bytes",
    "paper_base",
    "study_base",
    "parse_params",
    "view_scenarios",
    "view_sweep",
    "compute_runs",
    "compute_summary",
    "summary_json",
    "trajectory",
    "study_toml",
    "command_text",
    "reads_beta",
    "beta_rules",
    "SUMMARY_COLUMNS",
]

SUMMARY_COLUMNS = [*PART2_SUMMARY_COLUMNS, *SUMMARY_DETECTION_COLUMNS]
CHUNK_SEEDS = 50  # seeds per cached engine call: the grain of caching, cancellation and progress
VIEW_FILE = "explorer_view.toml"
VIEW_OUT = "explorer_view"

# What a request may ask for; beyond these it is refused with HTTP 400, not queued.
LIMITS: dict[str, Any] = {
    "seeds": (1, 2000),
    "r_s_values": 20,
    "r_s": (1e-6, 1e6),
    "beta": (0.01, 100.0),
    "floor": (0.0, 0.01),
    "seed_start_max": 2**62,
}


@dataclass(frozen=True)
class Knob:
    """The main parameter of a detector rule or a remedy, as a control and a query parameter.

    Attributes
    ----------
    name : str
        The query parameter and the control's ``data-testid``.
    field : str
        The component's dataclass field it sets.
    label : str
        The control's label (the paper's or the component's symbol).
    kind : {"number", "integer", "choice"}
    low, high : float
        The accepted range (``number``, ``integer``).
    choices : tuple of str
        The accepted values (``choice``).
    step : float
        The control's step (``number``, ``integer``).
    to_field : callable (value, n_modes) -> field value, optional
        For a knob that is not the field itself (the IMM's mean dwell, which sets Π): the field's
        value; ``None``: the knob's value is the field's.
    value : Any, optional
        The knob's default where it is not the field's (with ``to_field``); ``None``: the
        component class's default for the field.
    """

    name: str
    field: str
    label: str
    kind: str
    low: float = 0.0
    high: float = 0.0
    choices: tuple[str, ...] = ()
    step: float = 1.0
    to_field: Callable[[Any, int], Any] | None = None
    value: Any = None

    def default(self, component: type[Component]) -> Any:
        """The knob's default: :attr:`value`, else the component class's own default for the field."""
        if self.value is not None:
            return self.value
        return next(f.default for f in dataclasses.fields(component) if f.name == self.field)

    def field_value(self, value: Any, n_modes: int) -> Any:
        """The component field's value for the knob's ``value`` on a plant with ``n_modes`` modes."""
        return value if self.to_field is None else self.to_field(value, n_modes)

    def parse(self, text: str) -> Any:
        """The value of a query string, or :class:`DcgameError` naming :attr:`name`."""
        if self.kind == "number":
            return _number(self.name, text, self.low, self.high)
        if self.kind == "integer":
            return _integer(self.name, text, int(self.low), int(self.high))
        if text not in self.choices:
            raise DcgameError(f"{self.name}: expected one of {', '.join(self.choices)}, got {text[:40]!r}")
        return text

    def describe(self, component: type[Component]) -> dict[str, Any]:
        out = {"name": self.name, "label": self.label, "kind": self.kind, "default": self.default(component)}
        if self.kind == "choice":
            out["choices"] = list(self.choices)
        else:
            out.update(low=self.low, high=self.high, step=self.step)
        return out


_H = Knob("h", "h", "h (alarm threshold, nats)", "number", 1e-3, 1e3, step=0.5)
# The IMM's Π as one number: the mean dwell of every mode (imm_transition: 1 − 1/dwell on the
# diagonal), default the component's (Π = imm_transition(M), dwell 200).
_DWELL = Knob("dwell", "transition", "mean dwell of Π (steps)", "number", 1.0, 1e5, step=10.0,
              to_field=lambda dwell, n_modes: imm_transition(n_modes, dwell), value=IMM_DWELL)  # fmt: skip
# Detector rules offered (registered names, docs/detectors.md) and their main parameters; the
# floor ε (of the decision belief, or of the IMM's posterior) is the view's ``floor`` for every rule.
DETECTORS: dict[str, tuple[Knob, ...]] = {
    "tempered_bayes": (),
    "cusum": (_H,),
    "shiryaev_roberts": (_H,),
    "window_glr": (_H, Knob("window", "window", "W (window, steps)", "integer", 1, 200)),
    "imm": (_DWELL,),
    "oracle": (),
}
TEMPERED = "tempered_bayes"  # the paper's rule: reads β, β_fixed and the detector settings
# Remedies offered (docs/remedies.md): an excitation or a control law, with its main parameter.
REMEDIES: dict[str, tuple[str, tuple[Knob, ...]]] = {
    "none": ("", ()),
    "dither": ("excitation", (Knob("sigma", "sigma", "σ (dither)", "number", 0.0, 10.0, step=0.01),)),
    "belief_probing": ("excitation", (Knob("sigma_max", "sigma_max", "σ_max (probing)", "number", 0.0, 10.0,
                                           step=0.01),)),
    "active_design": ("excitation", (Knob("delta_max", "delta_max", "δ_max (probe radius)", "number", 0.0,
                                          10.0, step=0.01),)),
    "mjls": ("control", (Knob("use", "use", "gain used", "choice", choices=("belief", "map", "oracle")),)),
    "robust": ("control", (Knob("method", "method", "design", "choice", choices=("minimax", "averaged")),)),
}  # fmt: skip
DETECTOR_KNOBS = {k.name: k for knobs in DETECTORS.values() for k in knobs}
REMEDY_KNOBS = {k.name: k for _, knobs in REMEDIES.values() for k in knobs}
PARAM_NAMES = ("beta", "beta_fixed", "H", "schedule", "seeds", "seed_start", "r_s", "threshold", "floor",
               "detector", *DETECTOR_KNOBS, "remedy", *REMEDY_KNOBS)  # fmt: skip


class Cancelled(Exception):
    """Raised inside a computation whose result nobody wants any more (a superseded job)."""


# --------------------------------------------------------------------------- the base of all views


@dataclass(frozen=True, eq=False)
class ExplorerBase:
    """The plant and settings every view of one explorer session shares.

    Attributes
    ----------
    model : SwitchedLinearModel
    horizon : int
        T.
    baseline_r_s : float
        r_base of the relative cost; every r_s grid must contain it.
    r_s : tuple of float
        The default grid.
    detector : DetectorConfig
        Default floor ε, threshold, initial weight and transition prior.
    observer_gains : array (T_c, M, n, p) or None
        ``None``: the engine's time-varying Kalman bank.
    observer_table : dict
        The ``[observer]`` section that reproduces ``observer_gains`` in a study file.
    reference : (name, Schedule, table)
        The fixed-mode reference schedule and its ``[[schedules]]`` table.
    schedules : dict name -> (Schedule, table)
        The switching schedules offered (study-file order).
    defaults : dict
        Default query parameters of the page.
    title : str
    """

    model: SwitchedLinearModel
    horizon: int
    baseline_r_s: float
    r_s: tuple[float, ...]
    detector: DetectorConfig
    observer_gains: np.ndarray | None
    observer_table: dict[str, Any]
    reference: tuple[str, Schedule, dict[str, Any]]
    schedules: dict[str, tuple[Schedule, dict[str, Any]]]
    defaults: dict[str, Any]
    title: str = "the paper's plant (Section IV)"
    paper: bool = False

    @cached_property
    def engine_observer_gains(self) -> np.ndarray:
        """The observer gains every view's sweep hands the engine, computed once per base.

        ``observer_gains`` itself, or, where it is ``None``, the engine's own default (the
        time-varying Kalman bank of :class:`~dcgame.components.observers.KalmanBank`, by the same
        call with the same arguments, so the numbers are the same bit for bit): the engine would
        otherwise recompute them in every chunk's ``run_sweep`` call (about 85 ms each under load).
        """
        if self.observer_gains is not None:
            return self.observer_gains
        return kalman_gain_sequence(self.model, self.horizon, converged_rtol=1e-15)

    def runs_detector(self, name: str) -> bool:
        """Whether the rule ``name`` can run on this base: a rule that brings its own observer
        (the IMM's) needs the engine's default observer, as a study file does (no gains given)."""
        return self.observer_gains is None or not _brings_observer(name, self.model)

    def describe(self) -> dict[str, Any]:
        """Plain data for the page: schedules offered, defaults, limits."""
        return {
            "title": self.title,
            "horizon": self.horizon,
            "baseline_r_s": self.baseline_r_s,
            "modes": list(self.model.mode_names),
            "reference": self.reference[0],
            "schedules": [
                {"name": name, "kind": s.kind, "H": s.period if isinstance(s, PeriodicSchedule) else None}
                for name, (s, _) in self.schedules.items()
            ],
            "defaults": dict(self.defaults),
            "detectors": [
                {"name": name, "knobs": [k.describe(_component_class("detector", name)) for k in knobs]}
                for name, knobs in DETECTORS.items()
                if self.runs_detector(name)
            ],
            "remedies": [
                {
                    "name": name,
                    "kind": kind,
                    "knobs": [k.describe(_component_class("remedy", name)) for k in knobs],
                }
                for name, (kind, knobs) in REMEDIES.items()
            ],
            "tempered": TEMPERED,
            "beta_rules": [name for name in beta_rules() if self.runs_detector(name)],
            "limits": {
                "seeds": list(LIMITS["seeds"]),
                "r_s_values": LIMITS["r_s_values"],
                "beta": list(LIMITS["beta"]),
                "floor": list(LIMITS["floor"]),
            },  # fmt: skip
        }


def paper_base() -> ExplorerBase:
    """The paper's Part II preset: fixed β = 1 against periodic H = 200 (default β = 4)."""
    sweep = part2_sweep(1)
    fixed = next(s for s in sweep.scenarios if s.schedule.kind == "fixed")
    mode0 = sweep.model.mode_names[0]
    return ExplorerBase(
        model=sweep.model, horizon=sweep.horizon, baseline_r_s=sweep.baseline_r_s, r_s=sweep.r_s,
        detector=sweep.detector, observer_gains=sweep.observer_gains, observer_table={"kind": "kalman"},
        reference=("fixed", fixed.schedule, {"name": "fixed", "kind": "fixed", "mode": mode0}),
        schedules={"periodic": (PeriodicSchedule(200), {"kind": "periodic", "H": 200})},
        defaults={"beta": 4.0, "beta_fixed": fixed.beta, "H": 200, "schedule": "periodic", "seeds": 200,
                  "seed_start": sweep.seeds[0], "r_s": list(sweep.r_s),
                  "threshold": sweep.detector.threshold, "floor": sweep.detector.floor},
        paper=True,
    )  # fmt: skip


def study_base(path: str | Path) -> ExplorerBase:
    """The base of a study file: its plant, observer, detector, r_s grid and named schedules.

    The reference is the study's first fixed schedule (else a fixed schedule in mode 0). Markov
    schedules redrawn per seed are not offered (a sweep shares one schedule across seeds).

    Raises
    ------
    DcgameError
        If the file is invalid, its control weight is not R = r_s·I, or it has no switching
        schedule the explorer can run.
    """
    from ..study import Study

    study = Study.from_toml(path)
    cfg = study.config
    if not np.array_equal(cfg.R0, np.eye(cfg.model.n_inputs)):
        raise DcgameError(f"{path}: controller.R: the explorer supports R = r_s·I only")
    tables = {t.get("name"): dict(t) for t in cfg.source.get("schedules", []) if isinstance(t, Mapping)}
    reference = None
    schedules: dict[str, tuple[Schedule, dict[str, Any]]] = {}
    betas: list[float] = []
    for s in cfg.scenarios:
        name = s.schedule_name
        if name not in tables or s.redraw_per_seed:
            continue
        table = {k: v for k, v in tables[name].items() if k != "name"}
        if s.schedule.kind == "fixed":
            reference = reference or (name, s.schedule, {"name": name, **table})
        elif name not in schedules:
            schedules[name] = (s.schedule, table)
            betas.append(s.beta)
    if not schedules:
        raise DcgameError(
            f"{path}: schedules: no switching schedule the explorer can run (named, not per-seed)"
        )
    if reference is None:
        taken = set(schedules)
        name = next(n for n in ("fixed", "fixed_mode0", "explorer_fixed") if n not in taken)
        reference = (name, FixedSchedule(0), {"name": name, "kind": "fixed", "mode": cfg.model.mode_names[0]})
    first = next(iter(schedules))
    seeds = next((p.seeds for p in cfg.parts if len(p.seeds) > 1), cfg.parts[0].seeds)
    first_schedule = schedules[first][0]
    return ExplorerBase(
        model=cfg.model, horizon=cfg.horizon, baseline_r_s=cfg.baseline_r_s, r_s=cfg.r_s,
        detector=cfg.detector, observer_gains=cfg.observer.gains(cfg.model, cfg.horizon),
        observer_table=dict(cfg.source.get("observer", {"kind": "kalman"})), reference=reference,
        schedules=schedules,
        defaults={"beta": betas[0], "beta_fixed": 1.0,
                  "H": first_schedule.period if isinstance(first_schedule, PeriodicSchedule) else None,
                  "schedule": first, "seeds": min(max(len(seeds), 20), 200), "seed_start": int(seeds[0]),
                  "r_s": list(cfg.r_s), "threshold": cfg.detector.threshold, "floor": cfg.detector.floor},
        title=cfg.title or str(path),
    )  # fmt: skip


# --------------------------------------------------------------------------- the parameters of a view


@dataclass(frozen=True)
class ViewParams:
    """One view: the query parameters of ``/api/summary`` after validation.

    Attributes
    ----------
    beta, beta_fixed : float
        Detector sensitivity β of the switching scenario and of the fixed-mode reference.
    H : int or None
        Period of a periodic switching schedule (``None``: the schedule's own).
    schedule : str
        Name of the switching schedule (a key of :attr:`ExplorerBase.schedules`).
    seeds, seed_start : int
        Noise seeds seed_start … seed_start + seeds − 1.
    r_s : tuple of float
        The control-weight grid; contains the baseline.
    threshold, floor : float
        Detection threshold on π_{k,θ_k} and the probability floor ε (of the tempered posterior,
        or of a change detector's decision belief).
    detector : str
        The detector rule of both scenarios, a key of :data:`DETECTORS` (``tempered_bayes``: the
        paper's step). β and β_fixed are read by the rules of :func:`beta_rules` (tempered Bayes
        and the IMM); for the others they are 1, and not in :meth:`query`.
    detector_params : tuple of (query name, value)
        The rule's main parameters (:data:`DETECTORS`), every one given.
    remedy : str
        The remedy of both scenarios, a key of :data:`REMEDIES` (``none``: the paper's step).
    remedy_params : tuple of (query name, value)
    """

    beta: float
    beta_fixed: float
    H: int | None
    schedule: str
    seeds: int
    seed_start: int
    r_s: tuple[float, ...]
    threshold: float
    floor: float
    detector: str = TEMPERED
    detector_params: tuple[tuple[str, Any], ...] = ()
    remedy: str = "none"
    remedy_params: tuple[tuple[str, Any], ...] = ()

    def query(self) -> dict[str, str]:
        """The parameters as a query (the page's URL and ``/api/summary``)."""
        out = {"schedule": self.schedule, "seeds": str(self.seeds), "seed_start": str(self.seed_start),
               "r_s": ",".join(f"{r:g}" for r in self.r_s), "threshold": repr(self.threshold),
               "floor": repr(self.floor)}  # fmt: skip
        if reads_beta(self.detector):
            out.update(beta=f"{self.beta:g}", beta_fixed=f"{self.beta_fixed:g}")
        if self.H is not None:
            out["H"] = str(self.H)
        out["detector"] = self.detector
        out.update((k, v if isinstance(v, str) else repr(v)) for k, v in self.detector_params)
        out["remedy"] = self.remedy
        out.update((k, v if isinstance(v, str) else repr(v)) for k, v in self.remedy_params)
        return out


def _one(query: Mapping[str, Any], name: str) -> str | None:
    value = query.get(name)
    if isinstance(value, list | tuple):
        if len(value) > 1:
            raise DcgameError(f"{name}: given {len(value)} times, expected once")
        value = value[0] if value else None
    if value is None:
        return None
    text = str(value).strip()
    if not text:
        raise DcgameError(f"{name}: empty value")
    return text


def _number(
    name: str, text: str, low: float, high: float, *, open_low: bool = False, open_high: bool = False
) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DcgameError(f"{name}: expected a number, got {text[:40]!r}") from None
    bad_low = value <= low if open_low else value < low
    bad_high = value >= high if open_high else value > high
    if not math.isfinite(value) or bad_low or bad_high:
        left, right = "(" if open_low else "[", ")" if open_high else "]"
        raise DcgameError(f"{name}: expected a number in {left}{low:g}, {high:g}{right}, got {text[:40]}")
    return value


def _integer(name: str, text: str, low: int, high: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise DcgameError(f"{name}: expected an integer, got {text[:40]!r}") from None
    if value < low or value > high:
        raise DcgameError(f"{name}: expected an integer from {low} to {high}, got {text[:40]}")
    return value


def parse_params(
    query: Mapping[str, Any], base: ExplorerBase, *, allowed_extra: Sequence[str] = ()
) -> ViewParams:
    """Validate query parameters (strings or one-element lists) into a :class:`ViewParams`.

    Missing parameters take the base's defaults. Every problem raises :class:`DcgameError`
    with one line naming the parameter (the server answers it with HTTP 400); absurd sizes
    (more than 2,000 seeds, more than 20 r_s values) are refused here, before any work.
    """
    unknown = [k for k in query if k not in PARAM_NAMES and k not in allowed_extra]
    if unknown:
        raise DcgameError(f"{unknown[0]}: unknown parameter; expected one of {', '.join(PARAM_NAMES)}")
    d = base.defaults

    def get(name: str) -> str | None:
        return _one(query, name)

    b_lo, b_hi = LIMITS["beta"]
    beta = _number("beta", get("beta") or repr(d["beta"]), b_lo, b_hi)
    beta_fixed = _number("beta_fixed", get("beta_fixed") or repr(d["beta_fixed"]), b_lo, b_hi)
    schedule = get("schedule") or d["schedule"]
    if schedule not in base.schedules:
        raise DcgameError(
            f"schedule: no schedule {schedule[:40]!r}; expected one of {', '.join(base.schedules)}"
        )
    periodic = isinstance(base.schedules[schedule][0], PeriodicSchedule)
    H_text = get("H")
    if H_text is not None and not periodic:
        raise DcgameError(f"H: schedule {schedule!r} is not periodic")
    H = _integer("H", H_text, 1, base.horizon) if H_text is not None else None
    if periodic and H is None:
        H = int(base.schedules[schedule][0].period)
    s_lo, s_hi = LIMITS["seeds"]
    seeds = _integer("seeds", get("seeds") or str(d["seeds"]), s_lo, s_hi)
    seed_start = _integer(
        "seed_start", get("seed_start") or str(d["seed_start"]), 0, LIMITS["seed_start_max"]
    )
    r_text = get("r_s")
    if r_text is None:
        r_s = tuple(float(r) for r in d["r_s"])
    else:
        parts = r_text.replace(";", ",").split(",")
        if len(parts) > 1 and not all(p.strip() for p in parts):
            raise DcgameError(f"r_s: empty value in {r_text[:40]!r}; expected comma-separated numbers")
        parts = [p for p in parts if p.strip()]
        if not parts or len(parts) > LIMITS["r_s_values"]:
            raise DcgameError(
                f"r_s: expected 1 to {LIMITS['r_s_values']} comma-separated values, got {len(parts)}"
            )
        r_lo, r_hi = LIMITS["r_s"]
        r_s = tuple(_number("r_s", p.strip(), r_lo, r_hi) for p in parts)
        if len(set(r_s)) != len(r_s):
            raise DcgameError("r_s: values must be distinct")
    if base.baseline_r_s not in r_s:
        raise DcgameError(f"r_s: must contain the baseline r_s = {base.baseline_r_s:g}")
    threshold = _number("threshold", get("threshold") or repr(d["threshold"]), 0.0, 1.0, open_low=True,
                        open_high=True)  # fmt: skip
    f_lo, f_hi = LIMITS["floor"]
    floor = _number("floor", get("floor") or repr(d["floor"]), f_lo, f_hi)
    detector = get("detector") or TEMPERED
    if detector not in DETECTORS:
        raise DcgameError(f"detector: no detector {detector[:40]!r}; expected one of {', '.join(DETECTORS)}")
    if not base.runs_detector(detector):
        raise DcgameError(
            f"detector: the {detector} detector runs its own observer, and this study's [observer] "
            "is not the default Kalman bank"
        )
    if not reads_beta(detector):
        for name in ("beta", "beta_fixed"):
            if get(name) is not None:
                raise DcgameError(
                    f"{name}: only the {' and '.join(beta_rules())} detectors read β, not {detector!r}"
                )
        beta = beta_fixed = 1.0  # this rule reads no β: one value, one cache entry
    remedy = get("remedy") or "none"
    if remedy not in REMEDIES:
        raise DcgameError(f"remedy: no remedy {remedy[:40]!r}; expected one of {', '.join(REMEDIES)}")
    detector_params = _knob_values(query, "detector", detector, DETECTORS[detector], DETECTOR_KNOBS)
    remedy_params = _knob_values(query, "remedy", remedy, REMEDIES[remedy][1], REMEDY_KNOBS)
    params = ViewParams(beta, beta_fixed, H, schedule, seeds, seed_start, r_s, threshold, floor,
                        detector, detector_params, remedy, remedy_params)  # fmt: skip
    rule, remedy_component = view_components(params, base.model.n_modes)
    try:  # parameters that do not fit this plant (a 2 x 2 transition matrix for three modes …)
        if rule is not None:
            validate_component(rule, base.model, "detector")
        if remedy_component is not None:
            validate_component(remedy_component, base.model, "remedy")
    except DcgameError as exc:
        raise DcgameError(str(exc).splitlines()[0]) from None
    return params


def _knob_values(
    query: Mapping[str, Any], what: str, choice: str, knobs: Sequence[Knob], every: Mapping[str, Knob]
) -> tuple[tuple[str, Any], ...]:
    """The values of the chosen component's knobs (defaults where not given); a knob of another
    component in the query is refused, naming it."""
    mine = {k.name for k in knobs}
    for name in every:
        if name not in mine and _one(query, name) is not None:
            owners = [c for c, ks in (DETECTORS if what == "detector" else
                                      {r: v[1] for r, v in REMEDIES.items()}).items()
                      if any(k.name == name for k in ks)]  # fmt: skip
            raise DcgameError(f"{name}: a parameter of {what} {' / '.join(owners)}, not of {choice!r}")
    if not knobs:
        return ()
    cls = _component_class(what, choice)
    out = []
    for knob in knobs:
        text = _one(query, knob.name)
        out.append((knob.name, knob.parse(text) if text is not None else knob.default(cls)))
    return tuple(out)


def _component_class(what: str, choice: str) -> type[Component]:
    from ..experiment.toml import register_components

    register_components()  # the detector rules and remedies register on import
    if what == "detector":
        return component_class("detector", choice)
    return component_class(REMEDIES[choice][0], choice)


def reads_beta(detector: str) -> bool:
    """Whether the detector rule ``detector`` (a key of :data:`DETECTORS`) reads β, by its
    component class (``DetectorRule.reads_beta``): tempered Bayes and the IMM."""
    return bool(getattr(_component_class("detector", detector), "reads_beta", False))


def beta_rules() -> tuple[str, ...]:
    """The offered detector rules that read β (:func:`reads_beta`), in :data:`DETECTORS` order."""
    return tuple(name for name in DETECTORS if reads_beta(name))


def _brings_observer(detector: str, model: SwitchedLinearModel) -> bool:
    """Whether the rule runs its own observer (``DetectorRule.pair_observer`` gives one for
    ``None``, as :func:`~dcgame.engine.simulate` asks it), which takes no observer gains."""
    if detector == TEMPERED:
        return False
    return _component_class("detector", detector)().pair_observer(None, model) is not None


def view_components(
    params: ViewParams, n_modes: int | None = None
) -> tuple[Component | None, Component | None]:
    """(detector rule, remedy) components of a view; ``None`` where it is the paper's step.

    ``n_modes`` (M of the plant) is needed by a knob that is not its field itself (the IMM's mean
    dwell, which sets Π)."""
    rule = None
    if params.detector != TEMPERED:
        cls = _component_class("detector", params.detector)
        fields = {}
        for k, v in params.detector_params:
            knob = DETECTOR_KNOBS[k]
            if knob.to_field is not None and n_modes is None:
                raise DcgameError(f"{k}: the number of modes is needed to build {params.detector!r}")
            fields[knob.field] = knob.field_value(v, n_modes or 0)
        rule = cls(floor=params.floor, **fields)
    remedy = None
    if params.remedy != "none":
        cls = _component_class("remedy", params.remedy)
        remedy = cls(**{REMEDY_KNOBS[k].field: v for k, v in params.remedy_params})
    return rule, remedy


# --------------------------------------------------------------------------- views as sweeps


def _switching(base: ExplorerBase, params: ViewParams) -> tuple[str, Schedule, dict[str, Any]]:
    """Name, schedule and study-file table of the view's switching schedule (H applied)."""
    schedule, table = base.schedules[params.schedule]
    table = dict(table)
    name = params.schedule
    if isinstance(schedule, PeriodicSchedule) and params.H is not None:
        if base.paper:
            name = f"H{params.H}"  # the paper's names: H200_beta4
        elif params.H != schedule.period:
            name = f"{params.schedule}_H{params.H}"
        schedule = replace(schedule, H=params.H)
        table["H"] = params.H
    return name, schedule, {"name": name, **table}


def view_scenarios(base: ExplorerBase, params: ViewParams) -> tuple[Scenario, Scenario]:
    """(reference, switching) scenarios, both with the view's detector rule and remedy.

    Named ``<schedule>_beta<β>`` as study files name them with the paper's tempered Bayes rule,
    ``<schedule>_<rule>_beta<β>`` with another rule that reads β (the IMM), ``<schedule>_<rule>``
    with a rule that reads none, and ``_<remedy>`` appended with a remedy (``H200_beta4``,
    ``H200_imm_beta4``, ``fixed_cusum``, ``H200_beta4_dither``).
    """
    ref_name, ref_schedule, _ = base.reference
    name, schedule, _ = _switching(base, params)
    rule, remedy = view_components(params, base.model.n_modes)
    fields: dict[str, Any] = {"rule": rule}
    if remedy is not None:
        fields[REMEDIES[params.remedy][0]] = remedy
    suffix = "" if remedy is None else f"_{params.remedy}"

    def label(schedule_name: str, beta: float) -> str:
        step = [] if rule is None else [params.detector]
        if reads_beta(params.detector):
            step.append(f"beta{beta:g}")
        return f"{schedule_name}_{'_'.join(step)}{suffix}"

    return (
        Scenario(label(ref_name, params.beta_fixed), ref_schedule, params.beta_fixed, **fields),
        Scenario(label(name, params.beta), schedule, params.beta, **fields),
    )


def _detector(base: ExplorerBase, params: ViewParams) -> DetectorConfig:
    return replace(base.detector, floor=params.floor, threshold=params.threshold)


def view_sweep(base: ExplorerBase, params: ViewParams) -> Sweep:
    """The whole view as one :class:`~dcgame.experiment.spec.Sweep` (what the cached chunks add up to)."""
    seeds = tuple(range(params.seed_start, params.seed_start + params.seeds))
    # A rule with its own observer (the IMM) gets it from simulate's pair_observer, as in a study
    # file's run (whose default observer hands over no gains); every other rule the Kalman bank.
    own = _brings_observer(params.detector, base.model)
    return Sweep(
        base.model, view_scenarios(base, params), params.r_s, seeds, base.horizon, base.baseline_r_s,
        _detector(base, params), observer_gains=None if own else base.engine_observer_gains, kernel="lanes",
    )  # fmt: skip


DEFAULT_RUN_CACHE_BYTES = 256 * 2**20  # the finished chunks kept (``dcgame explore --cache-mb``)
DEFAULT_VIEW_CACHE_BYTES = 32 * 2**20  # the finished views kept


def frame_bytes(frame: pd.DataFrame) -> int:
    """A table's size in memory (pandas' deep memory usage: text columns by their strings)."""
    return int(frame.memory_usage(index=True, deep=True).sum())


class RunCache:
    """A thread-safe LRU store of sweep results per (scenario, seed chunk, grid, detector).

    It also knows which entries are being computed right now (by a job or by the idle
    prefetch), so that two computations never run the same (scenario, chunk): the second one
    waits for the first one's result instead (:meth:`claim`).

    Parameters
    ----------
    max_entries : int
        Entries kept (one entry: one scenario × up to :data:`CHUNK_SEEDS` seeds × the r_s grid).
    """

    def __init__(self, max_entries: int = 4096, max_bytes: int = DEFAULT_RUN_CACHE_BYTES) -> None:
        self._store: OrderedDict[tuple, SweepResult] = OrderedDict()
        self._sizes: dict[tuple, int] = {}
        self._pending: dict[tuple, threading.Event] = {}
        self._lock = threading.Lock()
        self.max_entries = max_entries
        self.max_bytes = int(max_bytes)
        self.bytes = 0  # the entries' size (pandas' deep memory usage of both tables)
        self.hits = 0
        self.misses = 0
        self.shared = 0  # entries a computation waited for instead of computing them again

    def get(self, key: tuple) -> SweepResult | None:
        with self._lock:
            return self._get(key)

    def _get(self, key: tuple) -> SweepResult | None:
        found = self._store.get(key)
        if found is not None:
            self._store.move_to_end(key)
            self.hits += 1
        return found

    def claim(self, key: tuple) -> SweepResult | threading.Event | None:
        """The entry if stored; else, if another computation is producing it, an event that is
        set when it is stored or given up; else ``None``, and the caller now owns the key: it
        must :meth:`put` it or :meth:`release` it."""
        with self._lock:
            found = self._get(key)
            if found is not None:
                return found
            pending = self._pending.get(key)
            if pending is not None:
                return pending
            self.misses += 1
            self._pending[key] = threading.Event()
            return None

    def put(self, key: tuple, value: SweepResult) -> None:
        size = frame_bytes(value.runs) + frame_bytes(value.delays)
        with self._lock:
            self.bytes += size - self._sizes.get(key, 0)
            self._store[key], self._sizes[key] = value, size
            self._store.move_to_end(key)
            while len(self._store) > self.max_entries or (
                self.bytes > self.max_bytes and len(self._store) > 1
            ):
                old, _ = self._store.popitem(last=False)
                self.bytes -= self._sizes.pop(old)
            pending = self._pending.pop(key, None)
        if pending is not None:
            pending.set()

    def release(self, key: tuple) -> None:
        """Give up a claimed key without a result (the computation was cancelled or failed)."""
        with self._lock:
            pending = self._pending.pop(key, None)
        if pending is not None:
            pending.set()

    def pending(self) -> int:
        """Entries being computed now."""
        with self._lock:
            return len(self._pending)

    def __len__(self) -> int:
        with self._lock:
            return len(self._store)


def _chunk_key(sweep: Sweep, scenario: Scenario, seeds: tuple[int, ...]) -> tuple:
    d = sweep.detector
    transition = None if d.transition is None else np.asarray(d.transition).tobytes()
    components = canonical_json(to_plain(scenario.components()))  # rule, control law, excitation
    return (scenario.name, repr(scenario.schedule), scenario.beta, components, sweep.r_s,
            sweep.baseline_r_s, sweep.horizon, d.floor, d.threshold, d.initial_weight, transition,
            seeds)  # fmt: skip


WAIT_POLL_S = 0.02  # how often a computation waiting for another's chunk checks its own cancellation


def compute_runs(
    base: ExplorerBase,
    params: ViewParams,
    *,
    cache: RunCache | None = None,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
) -> SweepResult:
    """The runs and delays tables of a view, equal to ``run_sweep(view_sweep(base, params))``.

    Parameters
    ----------
    cache : RunCache, optional
        Reuse and store the (scenario, seed chunk) results; a chunk another computation is
        producing right now is waited for, not computed twice.
    should_stop : callable, optional
        Polled before each chunk, while waiting for another computation's chunk, and, through
        the engine's ``progress`` callback, after each time block but the last (a chunk whose
        steps are all done is kept, in the cache, whoever wanted it); when it returns True the
        computation raises :class:`Cancelled`.
    progress : callable, optional
        Called with the fraction of chunks done, in [0, 1].

    Raises
    ------
    Cancelled
        When ``should_stop()`` turned True.
    """
    sweep = view_sweep(base, params)
    stop = should_stop or (lambda: False)
    chunks = [sweep.seeds[i : i + CHUNK_SEEDS] for i in range(0, len(sweep.seeds), CHUNK_SEEDS)]
    parts: list[SweepResult] = []
    for done, chunk in enumerate(chunks):
        keys = {s.name: _chunk_key(sweep, s, chunk) for s in sweep.scenarios}
        found: dict[str, SweepResult] = {}
        while len(found) < len(keys):
            waiting: list[threading.Event] = []
            owned: list[Scenario] = []
            for s in sweep.scenarios:
                if s.name in found:
                    continue
                got = cache.claim(keys[s.name]) if cache is not None else None
                if isinstance(got, SweepResult):
                    found[s.name] = got
                elif isinstance(got, threading.Event):
                    waiting.append(got)
                else:
                    owned.append(s)
            if owned:
                try:
                    found.update(_run_chunk(sweep, tuple(owned), chunk, stop))
                finally:
                    for s in owned:  # stored by now, unless cancelled or failed
                        if cache is not None:
                            if s.name in found:
                                cache.put(keys[s.name], found[s.name])
                            else:
                                cache.release(keys[s.name])
            for event in waiting:  # another computation's chunk: wait for it, then look again
                while not event.wait(WAIT_POLL_S):
                    if stop():
                        raise Cancelled
                if cache is not None:
                    cache.shared += 1
        parts.extend(found[s.name] for s in sweep.scenarios)
        if progress is not None:
            progress((done + 1) / len(chunks))
    return assemble(parts, sweep)


def _run_chunk(
    sweep: Sweep, scenarios: tuple[Scenario, ...], chunk: tuple[int, ...], stop: Callable[[], bool]
) -> dict[str, SweepResult]:
    """One ``run_sweep`` of some scenarios on one chunk of seeds, split per scenario."""
    if stop():
        raise Cancelled
    total = len(chunk) * len(scenarios) * len(sweep.r_s) * sweep.horizon
    steps = [0]

    def engine_progress(n: int) -> None:
        steps[0] += n
        if steps[0] < total and stop():  # abandon a run part-way, never a finished one
            raise Cancelled

    # The scenarios share one engine batch; each is cached on its own (rows of a scenario depend
    # on nothing else in the batch).
    result = run_sweep(replace(sweep, scenarios=scenarios, seeds=chunk), progress=engine_progress)
    out = {}
    for scenario in scenarios:
        out[scenario.name] = SweepResult(
            runs=result.runs[result.runs["scenario"] == scenario.name].reset_index(drop=True),
            delays=result.delays[result.delays["scenario"] == scenario.name].reset_index(drop=True),
        )
    return out


def compute_summary(
    runs: pd.DataFrame, base: ExplorerBase, delays: pd.DataFrame | None = None
) -> pd.DataFrame:
    """``part2_summary`` of a view's runs (:func:`~dcgame.experiment.tables.summarise_part2`), with
    the switch-pooled detection columns when the view's ``delays`` are given (as every view does)."""
    if delays is None:
        summary = summarise_part2(runs, baseline_r_s=base.baseline_r_s)
        return summary[[c for c in SUMMARY_COLUMNS if c in summary]].reset_index(drop=True)
    summary = summarise_part2(runs, baseline_r_s=base.baseline_r_s, delays=delays, horizon=base.horizon)
    return summary[SUMMARY_COLUMNS].reset_index(drop=True)


_PRECHECKS: OrderedDict[str, list[str]] = OrderedDict()
_PRECHECK_LOCK = threading.Lock()


def view_precheck(base: ExplorerBase, params: ViewParams) -> list[str]:
    """The detectability pre-check's lines for a view (:func:`~dcgame.experiment.precheck.
    sweep_precheck`: practically undetectable switches, rules it cannot check), cached by what
    they depend on (the plant, r_s grid, scenarios and detector settings; not the seeds)."""
    from ..experiment.precheck import sweep_precheck, undetectable_lines

    sweep = view_sweep(base, params)
    key = canonical_json([id(base), list(sweep.r_s), [to_plain(s) for s in sweep.scenarios],
                          to_plain(sweep.detector)])  # fmt: skip
    with _PRECHECK_LOCK:
        if key in _PRECHECKS:
            return _PRECHECKS[key]
    table, notes = sweep_precheck(sweep)
    lines = [*notes, *undetectable_lines(table, sweep.model.mode_names)]
    with _PRECHECK_LOCK:
        _PRECHECKS[key] = lines
        while len(_PRECHECKS) > 64:
            _PRECHECKS.popitem(last=False)
    return lines


def _plain(value: Any) -> Any:
    if value is None or value is pd.NA:
        return None
    if isinstance(value, np.integer | int) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, np.floating | float):
        return float(value) if math.isfinite(value) else None
    return value


def summary_json(summary: pd.DataFrame) -> dict[str, Any]:
    """The summary as ``{"columns": [...], "rows": [[...], ...]}``; NaN and ``<NA>`` become null."""
    rows = [[_plain(v) for v in row] for row in summary.astype(object).itertuples(index=False, name=None)]
    return {"columns": list(summary.columns), "rows": rows}


def trajectory(base: ExplorerBase, params: ViewParams, seed: int, r_s: float) -> dict[str, Any]:
    """One seed's trajectories of both scenarios at one r_s, with full traces (engine ``traces``).

    Returns per scenario the true mode θ_k, the belief in it π_{k,θ_k}, ‖x_k‖ and ‖K(π_k)‖_F,
    with J_total, the aggregated delay and the relative cost against the baseline r_s.
    """
    if r_s not in params.r_s:
        raise DcgameError(f"traj_r_s: {r_s:g} is not in the r_s grid")
    grid = (base.baseline_r_s,) if r_s == base.baseline_r_s else (base.baseline_r_s, r_s)
    sweep = replace(view_sweep(base, params), r_s=grid, seeds=(int(seed),))
    batch, labels = sweep.batch()
    # both scenarios have the same step components (the view's rule and remedy): one batch
    components = step_components(sweep, sweep.scenarios[0])
    result = simulate(sweep.model, batch, **components, divergence_bound=sweep.divergence_bound,
                      traces=True, kernel="lanes")  # fmt: skip
    tr = result.traces
    out: dict[str, Any] = {"seed": int(seed), "r_s": r_s, "k": list(range(base.horizon)), "scenarios": []}
    for scenario in sweep.scenarios:
        rows = np.flatnonzero(labels["scenario"].to_numpy() == scenario.name)
        row = int(rows[labels["r_s"].to_numpy()[rows] == r_s][0])
        base_row = int(rows[labels["r_s"].to_numpy()[rows] == base.baseline_r_s][0])
        mode = tr["mode"][row]
        belief_true = tr["belief"][row][np.arange(base.horizon), mode]
        out["scenarios"].append({
            "name": scenario.name,
            "mode": mode.tolist(),
            "belief_true": [_plain(v) for v in belief_true],
            "norm_x": [_plain(v) for v in np.linalg.norm(tr["state"][row], axis=-1)],
            "gain_norm": [_plain(v) for v in np.linalg.norm(tr["gain"][row], axis=(-2, -1))],
            "J_total": _plain(result.J_total[row]),
            "relative_cost_pct": _plain(100.0 * result.J_total[row] / result.J_total[base_row]),
            "aggregate_delay": _plain(result.aggregate_delay[row]),
        })  # fmt: skip
    return out


# --------------------------------------------------------------------------- reproducing a view


def _plant_table(model: SwitchedLinearModel) -> dict[str, Any]:
    """The ``[plant]`` section of ``model``, every matrix written out (floats round-trip)."""
    d = model.to_dict()
    keys = ("A", "B", "C", "Q", "likelihood_cov")
    modes = [{"name": name, **{k: d[k][i] for k in keys}} for i, name in enumerate(d["mode_names"])]
    return {"W": d["W"], "V": d["V"], "x0": d["x0"], "modes": modes}


def study_toml(base: ExplorerBase, params: ViewParams) -> str:
    """A study file whose ``dcgame run`` writes the view's summary as ``part2_summary.csv``."""
    from ..studyfile import dumps_toml

    reference, switching = view_scenarios(base, params)
    _, _, ref_table = base.reference
    _, _, sw_table = _switching(base, params)
    detector: dict[str, Any] = {"floor": params.floor, "threshold": params.threshold,
                                "initial_weight": base.detector.initial_weight}  # fmt: skip
    if base.detector.transition is not None:
        detector["transition"] = np.asarray(base.detector.transition).tolist()
    data = {
        "title": f"dcgame explore view: {switching.name} against {reference.name}",
        "horizon": base.horizon,
        "divergence_bound": 1e8,  # the engine's default, which the explorer's sweeps use
        "plant": _plant_table(base.model),
        "observer": base.observer_table,
        "detector": detector,
        "controller": {"r_s": list(params.r_s), "baseline_r_s": base.baseline_r_s},
        "schedules": [ref_table, sw_table],
        "scenarios": [_scenario_table(reference, ref_table["name"]),
                      _scenario_table(switching, sw_table["name"])],
        "parts": [{"name": "part2", "scenarios": [reference.name, switching.name],
                   "seeds": {"start": params.seed_start, "count": params.seeds},
                   "tables": ["summary"], "figure": "none"}],
        "outputs": {"columns": "paper", "figures": False},
    }  # fmt: skip
    return dumps_toml(data)


def _scenario_table(scenario: Scenario, schedule: str) -> dict[str, Any]:
    """The ``[[scenarios]]`` entry of a view's scenario: its schedule, β and components."""
    table: dict[str, Any] = {"schedule": schedule, "beta": scenario.beta}
    if scenario.name != f"{schedule}_beta{scenario.beta:g}":
        table["name"] = scenario.name
    for name, component in scenario.components().items():
        table[name] = to_plain(component)  # {"name": …, "params": {…}}, as dcgame writes them
    return table


def command_text(base: ExplorerBase, params: ViewParams) -> str:
    """Shell text that writes the view's study file and runs it: ``explorer_view/part2_summary.csv``."""
    return (
        f"cat > {VIEW_FILE} <<'EOF'\n{study_toml(base, params)}EOF\n"
        f"dcgame run {VIEW_FILE} --out {VIEW_OUT} --no-figures\n"
    )


@dataclass
class ViewResult:
    """What a finished view job hands to the page."""

    params: ViewParams
    summary: pd.DataFrame
    command: str
    scenarios: tuple[str, str]
    n_trajectories: int
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self, **extra: Any) -> dict[str, Any]:
        """Plain data for the page; ``extra`` entries are added (``elapsed_s``)."""
        return {
            "params": self.params.query(),
            "summary": summary_json(self.summary),
            "command": self.command,
            "scenarios": {"reference": self.scenarios[0], "switching": self.scenarios[1]},
            "n_trajectories": self.n_trajectories,
            **self.extra,
            **extra,
        }


class ViewCache:
    """A thread-safe LRU store of finished views (:class:`ViewResult`) by their parameters.

    Going back to a view, or stepping to a neighbour the idle prefetch summarised, then costs
    a look-up instead of ``assemble`` + ``summarise_part2`` (about 0.3 s for 2,800 trajectories).
    """

    def __init__(self, max_entries: int = 256, max_bytes: int = DEFAULT_VIEW_CACHE_BYTES) -> None:
        self._store: OrderedDict[ViewParams, ViewResult] = OrderedDict()
        self._sizes: dict[ViewParams, int] = {}
        self._lock = threading.Lock()
        self.max_entries = max_entries
        self.max_bytes = int(max_bytes)
        self.bytes = 0  # the summaries' deep memory usage plus the commands' text
        self.hits = 0

    def get(self, params: ViewParams) -> ViewResult | None:
        with self._lock:
            found = self._store.get(params)
            if found is not None:
                self._store.move_to_end(params)
                self.hits += 1
            return found

    def put(self, params: ViewParams, view: ViewResult) -> None:
        size = frame_bytes(view.summary) + len(view.command.encode("utf-8"))
        with self._lock:
            self.bytes += size - self._sizes.get(params, 0)
            self._store[params], self._sizes[params] = view, size
            self._store.move_to_end(params)
            while len(self._store) > self.max_entries or (
                self.bytes > self.max_bytes and len(self._store) > 1
            ):
                old, _ = self._store.popitem(last=False)
                self.bytes -= self._sizes.pop(old)

    def __contains__(self, params: object) -> bool:
        with self._lock:
            return params in self._store

    def __len__(self) -> int:
        with self._lock:
            return len(self._store)


def compute_view(
    base: ExplorerBase,
    params: ViewParams,
    *,
    cache: RunCache | None = None,
    views: ViewCache | None = None,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
) -> ViewResult:
    """Runs → summary → reproducing command, for one view (see :func:`compute_runs`).

    ``views``: reuse and store the finished view (its summary is a function of the parameters).
    """
    if views is not None:
        found = views.get(params)
        if found is not None:
            if progress is not None:
                progress(1.0)
            return found
    runs = compute_runs(base, params, cache=cache, should_stop=should_stop, progress=progress)
    if should_stop is not None and should_stop():
        raise Cancelled
    summary = compute_summary(runs.runs, base, runs.delays)
    reference, switching = view_scenarios(base, params)
    view = ViewResult(params, summary, command_text(base, params), (reference.name, switching.name),
                      len(runs.runs), {"precheck": view_precheck(base, params)})  # fmt: skip
    if views is not None:
        views.put(params, view)
    return view


def warm_up(base: ExplorerBase) -> None:
    """Compile the engine's kernels (once per installation) on a one-seed view of ``base``: the
    runner's warm-up, so a cold kernel compiles on the spare cores as in ``dcgame run``."""
    params = parse_params({"seeds": "1"}, base)
    warm_up_kernels(view_sweep(base, params))
    trajectory(base, params, params.seed_start, params.r_s[-1])


__all__ += ["ViewResult", "ViewCache", "compute_view", "warm_up"]
