"""Scenarios that carry step components (detector rule, control law, excitation, metrics): the
specification checks them, the runner runs each combination as its own engine batch, study files
name them."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pandas as pd
import pytest

from dcgame.changedetection import CusumDetector, OracleDetector
from dcgame.components.control import BeliefLQR
from dcgame.components.detectors import TemperedBayes
from dcgame.components.metrics import PaperMetrics
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.experiment.presets import paper_study, paper_study_data
from dcgame.experiment.runner import _batch, detector_groups, run_sweep
from dcgame.experiment.spec import Scenario, fingerprint, to_plain
from dcgame.experiment.toml import dumps_study, parse_study
from dcgame.schedules import PeriodicSchedule


def _sweep(horizon: int = 400):
    sweep = paper_study(2).sweep("part2")
    return dataclasses.replace(sweep, horizon=horizon, r_s=(0.25, 4.0), kernel="scalar")


def test_a_component_of_the_wrong_kind_is_refused_naming_the_field() -> None:
    with pytest.raises(
        DcgameError, match=r"^scenario 's': rule: expected a detector component, got control$"
    ):
        Scenario("s", PeriodicSchedule(200), rule=BeliefLQR())
    with pytest.raises(DcgameError, match=r"^scenario 's': metrics: expected a metric component, got str$"):
        Scenario("s", PeriodicSchedule(200), metrics="paper")  # type: ignore[arg-type]


def test_components_are_checked_against_the_plant_when_the_sweep_is_built() -> None:
    sweep = _sweep()
    bad = dataclasses.replace(sweep.scenarios[1], name="c", rule=CusumDetector(h=-1.0))
    with pytest.raises(DcgameError, match=r"^scenario 'c'\.rule\.h: expected a positive number, got -1\.0$"):
        dataclasses.replace(sweep, scenarios=(sweep.scenarios[0], bad))
    one_mode = dataclasses.replace(sweep.model, A=sweep.model.A[:1], B=sweep.model.B[:1], C=sweep.model.C[:1],
                                   likelihood_cov=sweep.model.likelihood_cov[:1], Q=sweep.model.Q[:1],
                                   mode_names=sweep.model.mode_names[:1])  # fmt: skip
    fixed = dataclasses.replace(sweep.scenarios[0], rule=CusumDetector())
    with pytest.raises(
        DcgameError, match=r"^scenario 'fixed_beta1'\.rule: a cusum detector needs at least two"
    ):
        dataclasses.replace(sweep, model=one_mode, scenarios=(fixed,))


def test_component_fields_reach_the_fingerprint_and_the_batches() -> None:
    sweep = _sweep()
    a, b, *rest = sweep.scenarios
    assert detector_groups(sweep) == [list(range(len(sweep.scenarios)))]
    for change in ({"rule": CusumDetector()}, {"rule": CusumDetector(h=6.0)}, {"metrics": PaperMetrics(0.9)},
                   {"control": BeliefLQR()}):  # fmt: skip
        other = dataclasses.replace(b, **change)
        split = dataclasses.replace(sweep, scenarios=(a, other, *rest))
        assert [1] in detector_groups(split)
        assert fingerprint(split) != fingerprint(sweep)
    assert to_plain(dataclasses.replace(b, rule=CusumDetector(h=6.0)))["rule"] == {
        "name": "cusum",
        "params": {"floor": 1e-12, "h": 6.0},
    }
    # Two scenarios with equal components share one batch.
    c = dataclasses.replace(b, name="c1", rule=CusumDetector(h=6.0))
    d = dataclasses.replace(rest[0], name="c2", rule=CusumDetector(h=6.0))
    assert detector_groups(dataclasses.replace(sweep, scenarios=(a, c, b, d))) == [[0, 2], [1, 3]]


def test_a_mixed_sweep_runs_each_combination_as_its_own_simulate_call() -> None:
    """Rows in the sweep's order; the CUSUM rows equal one direct ``simulate`` call bit for bit,
    the default rows equal a sweep without the CUSUM scenario bit for bit; the detector's per-run
    outputs are columns (``<NA>`` where the component does not report them)."""
    sweep = _sweep()
    fixed, periodic = sweep.scenarios[0], sweep.scenarios[1]
    cusum = dataclasses.replace(periodic, name="H200_cusum", rule=CusumDetector(h=5.0))
    mixed = dataclasses.replace(sweep, scenarios=(fixed, cusum, periodic))
    result = run_sweep(mixed)
    runs = result.runs
    assert list(runs["scenario"][:6]) == ["fixed_beta1"] * 2 + ["H200_cusum"] * 2 + ["H200_beta1"] * 2
    assert str(runs["alarms"].dtype) == "Int64" and str(runs["decision"].dtype) == "Int64"
    assert runs.loc[runs["scenario"] != "H200_cusum", "alarms"].isna().all()

    batch, labels = _batch(mixed, [cusum])
    direct = simulate(mixed.model, batch, detector=CusumDetector(h=5.0), metrics=PaperMetrics(threshold=0.99),
                      kernel="scalar")  # fmt: skip
    mine = runs[runs["scenario"] == "H200_cusum"].reset_index(drop=True)
    np.testing.assert_array_equal(mine["J_total"].to_numpy(), direct.J_total)
    np.testing.assert_array_equal(mine["E_K"].to_numpy(), direct.E_K)
    np.testing.assert_array_equal(mine["alarms"].to_numpy(dtype=np.int64), direct.extra["alarms"])
    np.testing.assert_array_equal(mine["seed"].to_numpy(), labels["seed"].to_numpy())
    delays = result.delays[result.delays["scenario"] == "H200_cusum"]
    assert len(delays) == 2 * 2 * 1  # seeds x r_s x one switch (k = 200)
    real = direct.delays[:, :1].ravel()
    np.testing.assert_array_equal(delays["delay"].to_numpy(), real)

    plain = run_sweep(dataclasses.replace(sweep, scenarios=(fixed, periodic)))
    default_rows = runs[runs["scenario"] != "H200_cusum"].drop(columns=["alarms", "decision"])
    pd.testing.assert_frame_equal(default_rows.reset_index(drop=True), plain.runs, check_exact=True)


def test_tempered_bayes_named_explicitly_equals_the_default_rule() -> None:
    sweep = _sweep(300)
    periodic = sweep.scenarios[1]
    config = sweep.detector
    explicit = dataclasses.replace(periodic, name="explicit", rule=TemperedBayes.from_config(config))
    a = run_sweep(dataclasses.replace(sweep, scenarios=(periodic,)))
    b = run_sweep(dataclasses.replace(sweep, scenarios=(explicit,)))
    pd.testing.assert_frame_equal(a.runs.drop(columns="scenario"), b.runs.drop(columns="scenario"),
                                  check_exact=True)  # fmt: skip


# --------------------------------------------------------------------------- study files


def _study(**scenario_keys):
    data = paper_study_data(2)
    data["scenarios"] = [{"schedule": "fixed", "beta": 1}, {"schedule": "H200", "beta": 1, **scenario_keys}]
    del data["parts"]
    return data


@pytest.mark.parametrize(
    "value",
    ["cusum", {"name": "cusum"}, {"name": "cusum", "h": 5}, {"name": "cusum", "params": {"h": 5.0}}],
)
def test_a_study_file_names_a_component_by_its_registered_name(value) -> None:
    config = parse_study(_study(rule=value))
    assert config.scenarios[1].rule == CusumDetector(h=5.0)
    assert isinstance(config.scenarios[1].rule.h, float)
    again = parse_study(tomllib.loads(dumps_study(config)))
    assert again == config and again.fingerprint() == config.fingerprint()
    assert again.scenarios[1].rule == CusumDetector(h=5.0)


def test_every_component_field_reads_and_writes() -> None:
    from dcgame.remedies import CostMetrics, Dither

    config = parse_study(_study(rule={"name": "oracle"}, control="belief_lqr", excitation={"name": "dither",
                                    "sigma": 0.02}, metrics="costs"))  # fmt: skip
    s = config.scenarios[1]
    assert (s.rule, s.control, s.excitation, s.metrics) == (OracleDetector(), BeliefLQR(), Dither(0.02),
                                                            CostMetrics())  # fmt: skip
    text = dumps_study(config)
    assert "[scenarios.excitation]" in text
    assert parse_study(tomllib.loads(text)) == config


@pytest.mark.parametrize(
    ("keys", "message"),
    [
        ({"rule": "cusun"}, r"^scenarios\[1\]\.rule: unknown detector 'cusun' \(did you mean 'cusum'\?\)"),
        (
            {"rule": {"name": "cusum", "h": 0}},
            r"^scenarios\[1\]\.rule\.h: expected a positive number, got 0\.0$",
        ),
        (
            {"rule": {"name": "cusum", "hh": 1}},
            r"^scenarios\[1\]\.rule\.hh: unknown parameter of detector 'cusum'",
        ),
        ({"rule": {"h": 1}}, r"^scenarios\[1\]\.rule\.name: missing"),
        (
            {"rule": {"name": "window_glr", "window": 0}},
            r"^scenarios\[1\]\.rule\.window: expected a positive integer, got 0$",
        ),
        ({"control": "cusum"}, r"^scenarios\[1\]\.control: unknown control 'cusum'"),
        (
            {"excitation": {"name": "dither", "sigma": -1}},
            r"^scenarios\[1\]\.excitation\.sigma: expected a non-negative number, got -1",
        ),
        ({"rule": 3}, r"^scenarios\[1\]\.rule: expected a table, got the number 3$"),
    ],
)
def test_bad_components_in_a_study_file_are_refused_naming_the_field(keys, message) -> None:
    with pytest.raises(DcgameError, match=message):
        parse_study(_study(**keys))
