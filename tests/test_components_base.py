"""The component registry: registration by subclassing, lookup errors, parameters as data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from dcgame.components.base import (
    Component,
    build_component,
    component_class,
    component_names,
    component_params,
)
from dcgame.errors import DcgameError


@dataclass(frozen=True)
class _ToyRule(Component):
    kind = "detector"
    name = "toy_registry_rule"
    gain: float = 2.0
    weights: tuple[float, ...] = (1.0, 2.0)


def test_subclass_with_kind_and_name_is_registered() -> None:
    assert component_class("detector", "toy_registry_rule") is _ToyRule
    assert "toy_registry_rule" in component_names("detector")


def test_build_uses_defaults_and_given_params() -> None:
    rule = build_component("detector", "toy_registry_rule", {"gain": 3.5})
    assert rule == _ToyRule(gain=3.5)
    assert component_params(rule) == {"gain": 3.5, "weights": [1.0, 2.0]}


def test_unknown_name_names_the_field_and_suggests() -> None:
    message = r"^detectors\[0\]\.rule: unknown detector 'toy_registry_rul'.*did you mean 'toy_registry_rule'"
    with pytest.raises(DcgameError, match=message):
        component_class("detector", "toy_registry_rul", field="detectors[0].rule")


def test_unknown_parameter_is_refused_with_its_path() -> None:
    with pytest.raises(DcgameError, match=r"^detector\.gian: unknown parameter .*did you mean 'gain'"):
        build_component("detector", "toy_registry_rule", {"gian": 1.0})


def test_params_are_plain_values() -> None:
    @dataclass(frozen=True)
    class Holder(Component):
        matrix: np.ndarray = None  # type: ignore[assignment]

    params = component_params(Holder(matrix=np.eye(2)))
    assert params == {"matrix": [[1.0, 0.0], [0.0, 1.0]]}


def test_a_bad_kind_is_a_type_error_at_definition() -> None:
    with pytest.raises(TypeError, match="kind"):

        @dataclass(frozen=True)
        class _Bad(Component):
            kind = "sensor"
            name = "bad"
