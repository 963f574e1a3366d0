"""The remedies study (issue 11): the remedy set, its scenarios and its refusals before any work.

A :class:`Remedy` is one entry of the set the study ranks: a label (``name``), the registered
component it builds (``remedy``: an excitation such as ``dither`` or a control law such as
``mjls``, or ``none``) and that component's parameters. A study file lists them in a
``[[remedies]]`` table (:func:`remedies_from_table`); a ``grid`` key expands one entry into one
remedy per value (``grid = {sigma = [0.05, 0.1, 0.2]}``). Without a table the study runs
:func:`default_remedies`.

:func:`remedy_scenarios` turns base scenarios (schedule θ_k and β) × remedies into the scenarios
the one runner runs: every scenario carries the remedy's component and
:class:`~dcgame.remedies.costs.CostMetrics`, so the remedy-free rows are run with the same metric
as every other row, and σ = 0 / δ_max = 0 rows equal them bit for bit.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..components.base import Component, build_component, component_class, plain
from ..errors import DcgameError
from .costs import CostMetrics

__all__ = [
    "NONE",
    "Remedy",
    "build_remedy",
    "remedies_from_table",
    "default_remedies",
    "default_transition",
    "check_remedies",
    "remedy_scenarios",
    "DESIGN_COLUMNS",
]

#: The name of the remedy-free entry (the paper's belief LQR, no excitation).
NONE = "none"
#: Columns of the design frame of :func:`remedy_scenarios` (scenario name → what it runs).
DESIGN_COLUMNS = ["scenario", "remedy", "params", "schedule"]
_KINDS = ("excitation", "control")


def _format(value: Any) -> str:
    value = plain(value)
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ",".join(_format(v) for v in value) + "]"
    return str(value)


@dataclass(frozen=True)
class Remedy:
    """One remedy of the study: a label, a registered component (or none) and its parameters.

    Attributes
    ----------
    name : str
        The label in the tables (``remedy`` column), e.g. ``dither``.
    component : Component or None
        The excitation or control-law component; ``None`` for the remedy-free loop.
    params : dict
        The parameters the entry set (plain values), in the component's field order: the
        ``params`` column (so the label does not depend on how a study file orders them).
    """

    name: str
    component: Component | None = None
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str | None:
        """``excitation``, ``control`` or ``None``."""
        return None if self.component is None else type(self.component).kind

    @property
    def label(self) -> str:
        """The ``params`` column: ``sigma=0.05, ...`` ("" without parameters)."""
        return ", ".join(f"{k}={_format(v)}" for k, v in self.params.items())

    @property
    def key(self) -> str:
        """``name`` or ``name(label)``: unique within a study."""
        return f"{self.name}({self.label})" if self.label else self.name


def build_remedy(name: str, remedy: str, params: Mapping[str, Any], *, field: str) -> Remedy:
    """A :class:`Remedy` from a registered excitation or control-law name and its parameters.

    Raises
    ------
    DcgameError
        One line naming ``field``: an unknown remedy (with a close match), an unknown parameter,
        or a bad value (the component's own check, e.g. ``dither.sigma: expected a non-negative
        number, got -0.5``).
    """
    if not isinstance(name, str) or not name.strip():
        raise DcgameError(f"{field}.name: expected a non-empty string, got {name!r}")
    if not isinstance(params, Mapping):
        raise DcgameError(f"{field}.params: expected a table of parameters, got {params!r}")
    if remedy == NONE:
        if params:
            raise DcgameError(f"{field}.params: the remedy 'none' takes no parameters")
        return Remedy(name)
    kind = next((k for k in _KINDS if _registered(k, remedy)), None)
    if kind is None:
        component_class("excitation", remedy, field=f"{field}.remedy")  # raises with a close match
    try:
        component = build_component(kind, remedy, params, field=f"{field}.params")
    except DcgameError as exc:
        if str(exc).startswith(field):  # names the field already (an unknown parameter)
            raise
        raise DcgameError(f"{field}: {exc}") from None
    order = [f.name for f in dataclasses.fields(component) if f.name in params]  # the component's order
    return Remedy(name, component, {k: plain(params[k]) for k in order})


def _registered(kind: str, name: str) -> bool:
    try:
        component_class(kind, name)
    except DcgameError:
        return False
    return True


def remedies_from_table(entries: Any, *, field: str = "remedies") -> tuple[Remedy, ...]:
    """The remedies of a study file's ``[[remedies]]`` table.

    Each entry has ``name`` (the label), ``remedy`` (a registered excitation or control law, or
    ``none``), optionally ``params`` (a table of the component's parameters) and ``grid`` (a table
    of parameter → list of values: one remedy per point of the Cartesian product, in order).
    Exactly one entry must be ``remedy = "none"``: the remedy-free loop every relative cost is
    normalised by.
    """
    if not isinstance(entries, list) or not entries:
        raise DcgameError(f"{field}: expected a non-empty array of tables [[{field}]]")
    out: list[Remedy] = []
    for i, entry in enumerate(entries):
        where = f"{field}[{i}]"
        if not isinstance(entry, Mapping):
            raise DcgameError(f"{where}: expected a table, got {entry!r}")
        unknown = sorted(set(entry) - {"name", "remedy", "params", "grid"})
        if unknown:
            raise DcgameError(f"{where}.{unknown[0]}: unknown key (expected name, remedy, params, grid)")
        for key in ("name", "remedy"):
            if key not in entry:
                raise DcgameError(f"{where}.{key}: missing")
        params = entry.get("params", {})
        grid = entry.get("grid", {})
        if not isinstance(params, Mapping):
            raise DcgameError(f"{where}.params: expected a table of parameters, got {params!r}")
        if not isinstance(grid, Mapping):
            raise DcgameError(f"{where}.grid: expected a table of parameter = [values], got {grid!r}")
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise DcgameError(f"{where}.grid.{key}: expected a non-empty list of values, got {values!r}")
            if key in params:
                raise DcgameError(f"{where}.grid.{key}: also set in params; give it in one place")
        keys = list(grid)
        for point in itertools.product(*(grid[k] for k in keys)) if keys else [()]:
            values = {**params, **dict(zip(keys, point))}
            out.append(build_remedy(entry["name"], entry["remedy"], values, field=where))
    _check_set(out, field)
    return tuple(out)


def _check_set(remedies: Sequence[Remedy], field: str) -> None:
    nones = [r for r in remedies if r.component is None]
    if len(nones) != 1:
        raise DcgameError(
            f"{field}: expected exactly one entry with remedy = 'none' (the baseline), got {len(nones)}"
        )
    keys = [r.key for r in remedies]
    for key in keys:
        if keys.count(key) > 1:
            raise DcgameError(f"{field}: the remedy {key!r} is listed twice")


def default_transition(dwell: float, n_modes: int = 2) -> np.ndarray:
    """Π with mean dwell ``dwell`` in every mode: 1 − 1/dwell on the diagonal, the rest spread evenly.

    The MJLS design of the default remedy set uses the periodic schedule's H = 200 (a switch every
    200 steps on average).
    """
    p = 1.0 / float(dwell)
    if n_modes == 1:
        return np.ones((1, 1))
    return np.full((n_modes, n_modes), p / (n_modes - 1)) + np.eye(n_modes) * (1.0 - p - p / (n_modes - 1))


def default_remedies(
    transition: np.ndarray | None = None,
    *,
    sigmas: Sequence[float] = (0.05, 0.2),
    delta_maxes: Sequence[float] = (0.1, 0.3),
) -> tuple[Remedy, ...]:
    """The default remedy set (docs/remedies.md, *The study*).

    - ``none``: the paper's belief LQR, no excitation (the baseline);
    - ``dither``, σ ∈ ``sigmas``;
    - ``belief_probing``, σ_max = 0.2, entropy trigger, and the windowed-evidence trigger
      (W = 20, ℓ₀ = 5 nats);
    - ``active_design``, δ_max ∈ ``delta_maxes``, λ = 0.1;
    - ``mjls`` with Π = ``transition`` (default :func:`default_transition` (200)), used with the
      true mode (oracle bound), the MAP mode and the belief;
    - ``robust``: the minimax gain.
    """
    Pi = default_transition(200.0) if transition is None else np.asarray(transition, dtype=float)
    entries: list[dict[str, Any]] = [{"name": NONE, "remedy": NONE}]
    entries += [{"name": "dither", "remedy": "dither", "params": {"sigma": s}} for s in sigmas]
    entropy = {"sigma_max": 0.2, "trigger": "entropy"}
    evidence = {"sigma_max": 0.2, "trigger": "evidence", "window": 20, "scale": 5.0}
    entries += [
        {"name": "probing_entropy", "remedy": "belief_probing", "params": entropy},
        {"name": "probing_evidence", "remedy": "belief_probing", "params": evidence},
    ]
    entries += [
        {"name": "active_design", "remedy": "active_design", "params": {"delta_max": d, "weight": 0.1}}
        for d in delta_maxes
    ]
    entries += [{"name": f"mjls_{use}", "remedy": "mjls", "params": {"use": use, "transition": Pi.tolist()}}
                for use in ("oracle", "map", "belief")]  # fmt: skip
    entries.append({"name": "robust", "remedy": "robust", "params": {"method": "minimax"}})
    return remedies_from_table(entries, field="default remedies")


def check_remedies(remedies: Sequence[Remedy], model: Any, R: np.ndarray, *, field: str = "remedies") -> None:
    """Refuse, before any simulation, a remedy that does not fit the plant.

    Calls each component's ``validate(model)`` (e.g. a Π of the wrong size) and, for control laws
    with gains fixed per R (MJLS, robust), solves them for every control weight of the study
    (coupled Riccati equations without a mean-square stabilising solution, a robust gain that does
    not stabilise some mode), so an unsolvable design stops the command before any work.

    Parameters
    ----------
    R : array (K, m, m)
        The study's control weights R = r_s·R₀.
    """
    R = np.asarray(R, dtype=float)
    for i, remedy in enumerate(remedies):
        if remedy.component is None:
            continue
        where = f"{field}[{i}] ({remedy.key})"
        try:
            remedy.component.validate(model)
            gains = getattr(remedy.component, "gains", None)
            if callable(gains):
                gains(model, R)
        except DcgameError as exc:
            raise DcgameError(f"{where}: {exc}") from None


def remedy_scenarios(
    base: Sequence[Any], remedies: Sequence[Remedy], *, threshold: float
) -> tuple[tuple[Any, ...], pd.DataFrame]:
    """The scenarios of the study: every base scenario (schedule, β, detector) × every remedy.

    Scenario names are ``<remedy key> @ <base scenario>``; each carries the remedy's component
    (as its ``excitation`` or ``control``) and ``CostMetrics(threshold)``.

    Parameters
    ----------
    base : sequence of Scenario
        The schedules and β of the study (the paper: ``fixed_beta1`` and ``H200_beta1``).
    remedies : sequence of Remedy
    threshold : float
        The detection threshold of the metrics: the study's detector's, for the base scenarios
        that do not set their own detector (those use their own threshold).

    Returns
    -------
    scenarios : tuple of Scenario
        Remedy-major (all base scenarios of the first remedy, then the next …).
    design : DataFrame
        :data:`DESIGN_COLUMNS`, one row per scenario: its name, the remedy's ``name``, its
        ``params`` label and the base scenario's name (``schedule``).
    """
    scenarios, rows = [], []
    for remedy in remedies:
        for scenario in base:
            own = scenario.detector.threshold if scenario.detector is not None else threshold
            metrics = CostMetrics(threshold=float(own))
            changes: dict[str, Any] = {"name": f"{remedy.key} @ {scenario.name}", "metrics": metrics}
            if remedy.kind is not None:
                changes[remedy.kind] = remedy.component
            scenarios.append(dataclasses.replace(scenario, **changes))
            rows.append({"scenario": changes["name"], "remedy": remedy.name, "params": remedy.label,
                         "schedule": scenario.name})  # fmt: skip
    return tuple(scenarios), pd.DataFrame(rows, columns=DESIGN_COLUMNS)
