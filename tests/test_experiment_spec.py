"""The one specification (dcgame.experiment.spec): plain data, fingerprints and the TOML round trip
derived from the dataclass fields."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from dcgame.detector import DetectorConfig
from dcgame.errors import DcgameError
from dcgame.experiment.api import Study
from dcgame.experiment.presets import paper_study, paper_study_data
from dcgame.experiment.runner import campaign_config, config_fingerprint, detector_groups
from dcgame.experiment.spec import StudyConfig, Sweep, fingerprint, to_plain
from dcgame.experiment.toml import dumps_study, load_study_file, parse_study

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _round_trip(config: StudyConfig) -> StudyConfig:
    return parse_study(tomllib.loads(dumps_study(config)))


@pytest.mark.parametrize("name", ["paper.toml", "motor.toml"])
def test_example_files_round_trip_to_an_equal_specification(name: str) -> None:
    config = parse_study(load_study_file(EXAMPLES / name))
    again = _round_trip(config)
    assert again == config
    assert again.fingerprint() == config.fingerprint()
    assert _round_trip(again) == config  # and the written file is a fixed point
    assert dumps_study(again) == dumps_study(config)


def test_the_packaged_preset_is_examples_paper_toml() -> None:
    assert paper_study() == parse_study(load_study_file(EXAMPLES / "paper.toml"))
    assert paper_study(3, seed_start=7).part("part2").seeds == (7, 8, 9)


def test_every_field_reaches_the_plain_data_and_the_fingerprint() -> None:
    config = paper_study(2)
    plain = to_plain(config)
    names = {f.name for f in dataclasses.fields(StudyConfig)} - {"source"}
    assert set(plain) == names
    # Changing any one scalar setting changes the fingerprint (no field is silently ignored).
    base = config.fingerprint()
    for changed in (
        dataclasses.replace(config, horizon=601),
        dataclasses.replace(config, divergence_bound=1e7),
        dataclasses.replace(config, title="other"),
        dataclasses.replace(config, gain_table=(4, 4)),
        dataclasses.replace(config, detector=DetectorConfig(threshold=0.98)),
    ):
        assert changed.fingerprint() != base


def test_scenarios_that_differ_in_any_detector_field_never_share_a_batch() -> None:
    sweep = paper_study(2).sweep("part2")
    a, b, *rest = sweep.scenarios
    for change in ({"threshold": 0.95}, {"floor": 1e-9}, {"initial_weight": 0.7},
                   {"transition": np.array([[0.9, 0.1], [0.1, 0.9]])}):  # fmt: skip
        other = dataclasses.replace(b, detector=DetectorConfig(**change))
        split = dataclasses.replace(sweep, scenarios=(a, other, *rest))
        assert [1] in detector_groups(split)
        config_a = campaign_config(sweep, 10)
        config_b = campaign_config(split, 10)
        assert config_fingerprint(config_a) != config_fingerprint(config_b)
    assert detector_groups(sweep) == [list(range(len(sweep.scenarios)))]


def test_the_kernel_choice_is_not_part_of_the_fingerprint() -> None:
    sweep = paper_study(2).sweep("part2")
    assert fingerprint(sweep) == fingerprint(dataclasses.replace(sweep, kernel="lanes"))
    assert "kernel" not in to_plain(sweep, for_fingerprint=True) and to_plain(sweep)["kernel"] == "auto"


def test_large_arrays_are_fingerprinted_by_digest() -> None:
    sweep = paper_study(2).sweep("part2")
    gains = np.zeros((200, 2, 3, 2))
    with_gains = dataclasses.replace(sweep, observer_gains=gains)
    digest = to_plain(with_gains, for_fingerprint=True)["observer_gains"]
    assert digest["shape"] == [200, 2, 3, 2] and len(digest["sha256"]) == 64
    gains2 = gains.copy()
    gains2[-1, -1, -1, -1] = 1e-300
    assert fingerprint(with_gains) != fingerprint(dataclasses.replace(sweep, observer_gains=gains2))


def test_gain_table_setting_reads_and_writes() -> None:
    data = paper_study_data(2)
    data["controller"]["gain_table"] = [8, 6]
    config = parse_study(data)
    assert config.gain_table == (8, 6) and config.sweep("part2").gain_table == (8, 6)
    assert _round_trip(config) == config
    data["controller"]["gain_table"] = [0, 6]
    with pytest.raises(DcgameError, match=r"^controller.gain_table\[0\]: expected a positive number"):
        parse_study(data)


def test_sweep_refuses_bad_settings_once_when_built() -> None:
    sweep = paper_study(2).sweep("part2")
    with pytest.raises(DcgameError, match="^divergence_bound: expected a positive number"):
        dataclasses.replace(sweep, divergence_bound=0.0)
    with pytest.raises(DcgameError, match="^R0: expected 1x1, got 2x2"):
        dataclasses.replace(sweep, R0=np.eye(2))
    assert isinstance(sweep, Sweep)


# --------------------------------------------------------------------------- random specifications


def _component(draw: Any, kind: str, allowed: tuple[str, ...]) -> Any:
    """A random study-file value naming a component of ``kind`` (a name, a flat or a params table)."""
    name = draw(st.sampled_from(allowed))
    params: dict[str, Any] = {}
    if name in ("cusum", "shiryaev_roberts", "window_glr"):
        params["h"] = draw(st.sampled_from([2, 4.5, 8.0]))
    if name == "shiryaev_roberts" and draw(st.booleans()):
        params["rho"] = draw(st.sampled_from([0.0, 0.01]))
    if name == "window_glr":
        params["window"] = draw(st.integers(1, 12))
        params["statistic"] = draw(st.sampled_from(["glr", "sum"]))
    if name in ("cusum", "oracle", "tempered_bayes") and draw(st.booleans()):
        params["floor"] = draw(st.sampled_from([1e-12, 1e-6]))
    if name == "dither":
        params["sigma"] = draw(st.sampled_from([0.0, 0.05]))
    if name in ("paper", "costs") and draw(st.booleans()):
        params["threshold"] = draw(st.sampled_from([0.9, 0.99]))
    form = (
        draw(st.sampled_from(["name", "flat", "params"]))
        if not params
        else draw(st.sampled_from(["flat", "params"]))
    )
    if form == "name":
        return name
    return {"name": name, **params} if form == "flat" else {"name": name, "params": params}


RULES = ("tempered_bayes", "cusum", "shiryaev_roberts", "window_glr", "oracle")


@st.composite
def study_dicts(
    draw: Any,
    rules: tuple[str, ...] = (),
    controls: tuple[str, ...] = (),
    excitations: tuple[str, ...] = (),
    metrics: tuple[str, ...] = (),
) -> dict[str, Any]:
    """A random, small study file: 2–3 modes, every schedule kind, per-scenario detectors, parts;
    scenarios name components drawn from ``rules``, ``controls``, ``excitations``, ``metrics``."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    M = draw(st.integers(2, 3))
    n, m, p = draw(st.integers(1, 3)), draw(st.integers(1, 2)), draw(st.integers(1, 2))
    names = [f"m{i}" for i in range(M)]

    def matrix(rows: int, cols: int, scale: float) -> list[list[float]]:
        return (scale * rng.standard_normal((rows, cols))).round(3).tolist()

    modes = [{"name": names[i], "A": matrix(n, n, 0.4), "B": matrix(n, m, 1.0), "C": matrix(p, n, 1.0)}
             for i in range(M)]  # fmt: skip
    plant = {"modes": modes, "W": draw(st.sampled_from([0.01, [0.02] * n])), "V": 0.03,
             "likelihood_cov": draw(st.sampled_from([0.12, [0.1] * p])), "x0": [1.0] * n}  # fmt: skip
    kinds = draw(st.lists(st.sampled_from(["fixed", "periodic", "switch_times", "markov"]), min_size=1,
                          max_size=3))  # fmt: skip
    horizon = draw(st.integers(12, 40))
    scenarios = []
    for j, kind in enumerate(kinds):
        if kind == "fixed":
            schedule: dict[str, Any] = {"kind": kind, "mode": draw(st.sampled_from(names))}
        elif kind == "periodic":
            schedule = {"kind": kind, "H": draw(st.integers(1, 15)),
                        "cycle": draw(st.lists(st.sampled_from(names), min_size=1, max_size=3))}  # fmt: skip
        elif kind == "switch_times":
            times = sorted(draw(st.sets(st.integers(1, horizon - 1), min_size=1, max_size=3)))
            schedule = {"kind": kind, "times": times, "modes": [draw(st.sampled_from(names)) for _ in times]}
        else:
            stay = draw(st.floats(0.5, 0.95))
            P = np.full((M, M), (1 - stay) / (M - 1))
            np.fill_diagonal(P, stay)
            schedule = {"kind": kind, "transition": P.tolist(), "seed": draw(st.integers(0, 99)),
                        "redraw": draw(st.sampled_from(["once", "per_seed"]))}  # fmt: skip
        scenario: dict[str, Any] = {"name": f"s{j}", "schedule": schedule,
                                    "beta": draw(st.sampled_from([1, 2.5, [1, 4]]))}  # fmt: skip
        if draw(st.booleans()):
            detector: dict[str, Any] = {"threshold": draw(st.sampled_from([0.9, 0.99])),
                                        "floor": draw(st.sampled_from([1e-12, 1e-6]))}  # fmt: skip
            if kind == "markov" and draw(st.booleans()):
                detector["transition"] = "schedule"
            scenario["detector"] = detector
        for key, allowed in (("rule", rules), ("control", controls), ("excitation", excitations),
                             ("metrics", metrics)):  # fmt: skip
            kind = {"rule": "detector", "metrics": "metric"}.get(key, key)
            if allowed and draw(st.booleans()):
                scenario[key] = _component(draw, kind, allowed)
        scenarios.append(scenario)
    r_s = sorted(draw(st.sets(st.sampled_from([0.1, 0.5, 1.0, 3.0]), min_size=1, max_size=3)))
    seeds = sorted(draw(st.sets(st.integers(0, 5000), min_size=1, max_size=3)))
    data: dict[str, Any] = {
        "horizon": horizon,
        "plant": plant,
        "observer": {"kind": draw(st.sampled_from(["kalman", "steady_kalman"]))},
        "controller": {"r_s": r_s, "baseline_r_s": draw(st.sampled_from(r_s))},
        "scenarios": scenarios,
        "seeds": seeds,
        "outputs": {"columns": draw(st.sampled_from(["paper", "extended"])), "figures": False},
    }
    if draw(st.booleans()):
        data["controller"]["R"] = [draw(st.sampled_from([0.5, 2.0]))] * m
    if draw(st.booleans()):
        data["detector"] = {"initial_weight": draw(st.sampled_from([0.6, 0.9])), "beta": [1, 3]}
    return data


def _frames_equal(a: dict[str, pd.DataFrame], b: dict[str, pd.DataFrame]) -> None:
    assert list(a) == list(b)
    for name in a:
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(study_dicts(rules=("cusum",)))
def test_random_specifications_round_trip_through_toml_and_run_to_identical_tables(
    data: dict[str, Any],
) -> None:
    try:
        config = parse_study(data)
    except DcgameError:  # an unobservable or unstabilisable random plant: not a specification
        reject()
    again = _round_trip(config)
    assert again == config
    assert again.fingerprint() == config.fingerprint()
    first = Study(config).run()
    second = Study(again).run()
    _frames_equal(first.tables, second.tables)


def test_component_valued_fields_serialise_as_name_and_params() -> None:
    from dcgame.components.base import Component

    @dataclasses.dataclass(frozen=True)
    class ToyRule(Component):
        kind = "detector"
        name = "toy_rule_for_spec_test"
        gain: float = 0.5
        window: tuple[int, ...] = (1, 2)

    assert to_plain(ToyRule()) == {
        "name": "toy_rule_for_spec_test",
        "params": {"gain": 0.5, "window": [1, 2]},
    }
    sweep = paper_study(2).sweep("part2")
    scenario = dataclasses.replace(sweep.scenarios[1], detector=ToyRule(gain=2.0))
    plain = to_plain(scenario)
    assert plain["detector"] == {"name": "toy_rule_for_spec_test", "params": {"gain": 2.0, "window": [1, 2]}}
    assert fingerprint(scenario) != fingerprint(dataclasses.replace(scenario, detector=ToyRule(gain=3.0)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    study_dicts(
        rules=RULES, controls=("belief_lqr",), excitations=("none", "dither"), metrics=("paper", "costs")
    )
)
def test_random_specifications_with_components_round_trip_through_toml(data: dict[str, Any]) -> None:
    """Every registered detector rule and the other kinds, by name, flat or under params: the
    written file reads back to an equal specification (same fingerprint), and is a fixed point.
    (Running equal specifications gives equal tables: the test above runs the CUSUM ones.)"""
    try:
        config = parse_study(data)
    except DcgameError:
        reject()
    again = _round_trip(config)
    assert again == config
    assert again.fingerprint() == config.fingerprint()
    assert dumps_study(again) == dumps_study(config)
    for mine, theirs in zip(config.scenarios, again.scenarios, strict=True):
        assert mine.components().keys() == theirs.components().keys()
        for name, component in mine.components().items():
            assert type(theirs.components()[name]) is type(component)


# Fingerprints that dcgame 0.2 (commit 5c5f76f) computed for the paper preset and
# examples/motor.toml, study and per-part sweeps: fields added since (scenario components, the
# [[detectors]] table) are left out at their defaults, so such a study keeps its 0.2 fingerprint.
_FINGERPRINTS_0_2 = {
    "paper": (
        "097e23257ee4cd8cd0fd76ed53d7c7f1c241e27d2ed98eba7483f921f81bef59",
        ["4ef075d91b4bcf70f3edd7bccf05e10e21edbec89e5df7a226bd3e87711a05fd",
         "b77374032651193ddf4fc6b182b3d77c0f127955d8fa2249968cf788cdc345b5"],
    ),
    "motor": (
        "e01b9ce44fd88fb45c712e881f11db55e7dc63935db84c4a2673293ca75aed1f",
        ["25305ecc8de89b1e4c64bb38f3c463e83aef190f0360c0df7451fe26d51371f2"],
    ),
}  # fmt: skip


def test_fingerprints_of_0_2_specs_are_unchanged():
    from pathlib import Path

    from dcgame.experiment import toml as study_toml
    from dcgame.experiment.presets import paper_study
    from dcgame.experiment.spec import fingerprint as spec_fingerprint

    motor = Path(__file__).resolve().parents[1] / "examples" / "motor.toml"
    studies = {"paper": paper_study(), "motor": study_toml.parse_study(study_toml.load_study_file(motor))}
    for name, study in studies.items():
        want_study, want_parts = _FINGERPRINTS_0_2[name]
        assert study.fingerprint() == want_study, name
        assert [spec_fingerprint(study.sweep(p)) for p in study.parts] == want_parts, name


def test_a_component_field_set_changes_the_fingerprint():
    from dataclasses import replace

    from dcgame.changedetection import CusumDetector
    from dcgame.experiment.presets import paper_study
    from dcgame.experiment.spec import fingerprint as spec_fingerprint

    sweep = paper_study().sweep(paper_study().parts[1])
    scenario = sweep.scenarios[0]
    other = replace(sweep, scenarios=(replace(scenario, rule=CusumDetector()), *sweep.scenarios[1:]))
    assert spec_fingerprint(other) != spec_fingerprint(sweep)
