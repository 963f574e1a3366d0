"""The change detectors as registered components: names, plain parameters, refused bad values."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection import CusumDetector, replay_rule
from dcgame.changedetection.statistics import cusum_init, cusum_step, run_rule
from dcgame.components.base import build_component, component_names
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel


def one_mode(model) -> SwitchedLinearModel:
    return SwitchedLinearModel(
        A=model.A[:1], B=model.B[:1], C=model.C[:1], W=model.W, V=model.V,
        likelihood_cov=model.likelihood_cov[:1], Q=model.Q[:1], x0=model.x0,
    )  # fmt: skip


def test_registered_names_and_plain_parameters():
    assert {"cusum", "shiryaev_roberts", "window_glr", "oracle"} <= set(component_names("detector"))
    detector = build_component("detector", "window_glr", {"h": 3.0, "window": 10}, field="detectors[1]")
    assert detector.params() == {"floor": 1e-12, "h": 3.0, "window": 10, "statistic": "glr"}
    assert {"chi2_window", "bias_glr"} <= set(component_names("detector"))
    chi2 = build_component("detector", "chi2_window", {"window": 4}, field="detectors[0]")
    assert chi2.params() == {"floor": 1e-12, "h": 30.0, "window": 4}


@pytest.mark.parametrize(
    ("name", "params", "message"),
    [
        ("cusum", {"h": -1}, "detectors[0].h: expected a positive number, got -1"),
        ("cusum", {"h": 0.0}, "detectors[0].h: expected a positive number, got 0.0"),
        ("window_glr", {"window": 0}, "detectors[0].window: expected a positive integer, got 0"),
        ("window_glr", {"statistic": "max"}, "detectors[0].statistic: expected 'glr' or 'sum', got 'max'"),
        ("shiryaev_roberts", {"rho": 1.5}, "detectors[0].rho: expected a probability in [0, 1), got 1.5"),
        ("cusum", {"floor": 0.6}, "detectors[0].floor: expected a value in [0, 1/M) = [0, 0.5), got 0.6"),
        ("chi2_window", {"h": float("inf")}, "detectors[0].h: expected a positive number, got inf"),
        ("bias_glr", {"window": -2}, "detectors[0].window: expected a positive integer, got -2"),
    ],
)
def test_bad_parameters_are_refused_naming_the_field(model, name, params, message):
    detector = build_component("detector", name, params, field="detectors[0]")
    with pytest.raises(DcgameError) as info:
        detector.validate(model, field="detectors[0]")
    assert str(info.value) == message


def test_unknown_name_and_parameter(model):
    with pytest.raises(
        DcgameError, match=r"^detectors\[2\]: unknown detector 'cusm' \(did you mean 'cusum'\?\)"
    ):
        build_component("detector", "cusm", {}, field="detectors[2]")
    with pytest.raises(DcgameError, match=r"^detectors\[0\]\.W: unknown parameter of detector 'window_glr'"):
        build_component("detector", "window_glr", {"W": 5}, field="detectors[0]")


def test_a_change_detector_on_a_one_mode_plant_is_refused(model):
    with pytest.raises(DcgameError) as info:
        CusumDetector(h=2.0).validate(one_mode(model), field="detectors[0]")
    assert str(info.value) == "detectors[0]: a cusum detector needs at least two modes, the plant has 1"


def test_component_step_is_the_statistics_step():
    rng = np.random.default_rng(0)
    loglik = rng.normal(size=(3, 40, 2))
    via_component = replay_rule(CusumDetector(h=1.5), loglik, np.zeros(3, int))
    direct = run_rule(cusum_step, cusum_init(np.zeros(3, int), 2), loglik, h=1.5)
    np.testing.assert_array_equal(via_component.decision, direct.decision)
    assert via_component.alarm.any()
