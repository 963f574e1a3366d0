"""The common base of every step component: parameters as typed dataclass fields, and a registry.

A step component (observer bank, detector rule, control law, input excitation, metric
accumulator) is a frozen dataclass subclassing :class:`Component`. Its dataclass fields *are* its
parameters: the specification, fingerprints, manifests and TOML output are derived from them
(:func:`component_params`), never from hand-written field lists. A subclass that sets the class
attributes ``kind`` and ``name`` is registered under them, so a study file can name it
(``rule = "cusum"``) without any other module changing.

The simulation-side contract of each kind (its numpy reference and its compiled form) is
documented with the kind's base class in the engine; this module knows only parameters.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ..errors import DcgameError

__all__ = [
    "Component",
    "KINDS",
    "component_class",
    "component_names",
    "build_component",
    "component_params",
    "plain",
]

# The kinds of step component, in the order the step uses them.
KINDS = ("observer", "detector", "control", "excitation", "metric")

_REGISTRY: dict[str, dict[str, type[Component]]] = {kind: {} for kind in KINDS}


@dataclasses.dataclass(frozen=True)
class Component:
    """Base of every step component.

    Class attributes
    ----------------
    kind : str
        One of :data:`KINDS`.
    name : str
        The name study files use; registering happens when a subclass defines both.
    """

    kind: ClassVar[str] = ""
    name: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("name")
        if not name:
            return  # an abstract intermediate class
        if cls.kind not in _REGISTRY:
            raise TypeError(f"{cls.__qualname__}.kind: expected one of {KINDS}, got {cls.kind!r}")
        # Re-registering the same qualified class (module reloaded, test re-imported) replaces it.
        _REGISTRY[cls.kind][name] = cls

    def validate(self, model: Any) -> None:
        """Raise :class:`~dcgame.errors.DcgameError` naming the field if a parameter does not fit
        ``model`` (a :class:`~dcgame.model.SwitchedLinearModel`). Default: nothing to check."""

    def params(self) -> dict[str, Any]:
        """The parameters as plain Python values (see :func:`component_params`)."""
        return component_params(self)


def component_names(kind: str) -> list[str]:
    """The registered names of ``kind``, sorted."""
    _check_kind(kind)
    return sorted(_REGISTRY[kind])


def component_class(kind: str, name: str, *, field: str | None = None) -> type[Component]:
    """The class registered as ``name`` of ``kind``.

    A name not registered yet loads the plug-ins of the ``dcgame.components`` entry-point group
    (:func:`dcgame.components.plugins.load_entry_points`) and is looked up again.

    Raises
    ------
    DcgameError
        Naming ``field`` (default ``kind``), the unknown name, a close match and the known names.
    """
    _check_kind(kind)
    known = _REGISTRY[kind]
    if name not in known:  # an installed package's plug-in may define it: load them, once
        from .plugins import load_entry_points

        load_entry_points()
    if name not in known:
        where = field or kind
        close = difflib.get_close_matches(str(name), list(known), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        names = ", ".join(sorted(known)) or "none"
        raise DcgameError(
            f"{where}: unknown {kind} {name!r}{hint}; known: {names} (a plug-in's component needs its "
            "module loaded: plugins = [...] in the study file, or --plugin)"
        )
    return known[name]


def build_component(
    kind: str, name: str, params: Mapping[str, Any], *, field: str | None = None
) -> Component:
    """Instantiate the registered component from a mapping of its parameters.

    Unknown parameter names are refused with the field path (``field.param``) and a close
    match; missing parameters take the dataclass defaults.
    """
    cls = component_class(kind, name, field=field)
    where = field or kind
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for key in params:
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise DcgameError(f"{where}.{key}: unknown parameter of {kind} {name!r}{hint}")
    try:
        return cls(**dict(params))
    except TypeError as exc:  # a required parameter is missing
        raise DcgameError(f"{where}: {exc}") from None


def component_params(component: Component) -> dict[str, Any]:
    """``{field: value}`` over the dataclass fields, values made plain (lists, floats, ints)."""
    return {f.name: plain(getattr(component, f.name)) for f in dataclasses.fields(component)}


def plain(value: Any) -> Any:
    """A JSON/TOML-friendly copy: arrays and tuples to lists, numpy scalars to Python, dataclasses
    (components included) to ``{"name": …, **params}`` or field dicts, recursively."""
    if isinstance(value, Component):
        params = component_params(value)
        return {"name": type(value).name, **params} if type(value).name else params
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def _check_kind(kind: str) -> None:
    if kind not in _REGISTRY:
        raise DcgameError(f"component kind: expected one of {', '.join(KINDS)}, got {kind!r}")
