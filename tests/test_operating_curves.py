"""Operating curves in one [[detectors]] entry: a threshold grid expands into one detector per
value, equal to the detectors listed by hand; the detectors table's operating-curve columns
against computations written here; the figure; bad grids and the new rules' bad parameters
refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from dcgame.cli import main
from dcgame.experiment.api import Study
from dcgame.experiment.toml import dumps_toml, parse_study
from dcgame.experiment.toml import study_data as data_of
from test_detectors_study import study_data

GRID = {"name": "cusum", "rule": "cusum", "h": [2.0, 8.0]}
BY_HAND = [{"name": "cusum_h2", "rule": "cusum", "h": 2.0}, {"name": "cusum_h8", "rule": "cusum", "h": 8.0}]


def test_a_grid_expands_into_one_entry_per_threshold() -> None:
    listed = Study.from_dict(study_data([GRID])).config.detectors
    assert [(d.name, d.params, d.curve) for d in listed] == [("cusum_h2", {"h": 2.0}, "cusum"),
                                                              ("cusum_h8", {"h": 8.0}, "cusum")]  # fmt: skip
    spaced = Study.from_dict(study_data([{"name": "chi", "rule": "chi2_window", "window": 5,
                                          "h": {"start": 10, "stop": 25, "num": 4}}])).config  # fmt: skip
    assert [d.params for d in spaced.detectors] == [{"window": 5, "h": h} for h in (10.0, 15.0, 20.0, 25.0)]
    assert [d.name for d in spaced.detectors] == ["chi_h10", "chi_h15", "chi_h20", "chi_h25"]
    assert parse_study(data_of(spaced)).detectors == spaced.detectors  # written back and read again
    hand = Study.from_dict(study_data(BY_HAND)).config.detectors
    assert [d.curve for d in hand] == ["", ""]  # one threshold each: no curve


@pytest.fixture(scope="module")
def grid_and_hand():
    grid = Study.from_dict(study_data([GRID], seeds=3)).run()
    return grid, Study.from_dict(study_data(BY_HAND, seeds=3)).run()


def test_the_grid_runs_exactly_the_detectors_listed_by_hand(grid_and_hand) -> None:
    grid, hand = grid_and_hand
    for kind in ("runs", "delays", "summary"):
        pd.testing.assert_frame_equal(grid[f"study_{kind}"], hand[f"study_{kind}"], check_exact=True)
    table_g, table_h = grid["study_detectors"], hand["study_detectors"]
    assert list(table_g["curve"]) == ["cusum", "cusum"] and list(table_h["curve"]) == ["", ""]
    assert list(table_g["h"]) == [2.0, 8.0] == list(table_h["h"])
    same = [c for c in table_g.columns if c != "curve"]
    pd.testing.assert_frame_equal(table_g[same], table_h[same], check_exact=True)


def test_operating_curve_columns_against_the_runs(grid_and_hand) -> None:
    grid, _ = grid_and_hand
    runs, table = grid.runs, grid["study_detectors"].set_index("detector")  # every per-run column
    horizon = 300
    for name, row in table.iterrows():
        mine = runs[runs["detector"] == name]
        count = int(mine["n_false_alarms"].sum())
        steps = horizon * len(mine)
        assert row["false_alarms_per_1000"] == pytest.approx(1000.0 * count / steps, rel=1e-12)
        # Garwood's interval: P(X ≥ count | low) = P(X ≤ count | high) = 2.5% for a Poisson count
        low, high = row["false_alarms_low"] * steps / 1000.0, row["false_alarms_high"] * steps / 1000.0
        if count:
            assert scipy.stats.poisson.sf(count - 1, low) == pytest.approx(0.025, rel=1e-8)
        else:
            assert low == 0.0
        assert scipy.stats.poisson.cdf(count, high) == pytest.approx(0.025, rel=1e-8)
        assert low <= count <= high
        # ARL₀ over the runs without a switch: observed time to the first false alarm (censored at T)
        quiet = mine[mine["n_switches"] == 0]
        first = quiet["first_false_alarm"].to_numpy()
        alarmed = first >= 0
        observed = np.where(alarmed, first + 1, horizon).sum()
        assert len(quiet)
        if alarmed.any():
            assert row["arl0"] == pytest.approx(observed / alarmed.sum(), rel=1e-12)
            assert row["arl0_low"] < row["arl0"] < row["arl0_high"]
        else:  # no false alarm in the no-fault runs: unbounded, with a finite lower bound
            assert row["arl0"] == np.inf == row["arl0_high"]
            bound = 2.0 * observed / scipy.stats.chi2.ppf(0.975, 2)
            assert row["arl0_low"] == pytest.approx(bound, rel=1e-12)
    # a higher threshold: fewer false alarms, a longer ARL₀ and no shorter delay
    low_h, high_h = table.loc["cusum_h2"], table.loc["cusum_h8"]
    assert high_h["false_alarms_per_1000"] < low_h["false_alarms_per_1000"]
    assert high_h["arl0"] > low_h["arl0"]
    assert high_h["switch_delay_median"] >= low_h["switch_delay_median"]
    assert {"mostly_undetected", "preheld_share", "missed_share"} <= set(table.columns)


def test_the_figure_draws_one_line_per_curve(grid_and_hand) -> None:
    from dcgame.plotting import figure_detectors

    grid, _ = grid_and_hand
    fig = figure_detectors(grid["study_summary"], grid["study_detectors"])
    panel = fig.axes[2]
    lines = [line for line in panel.lines if line.get_color() == "0.6"]
    assert len(lines) == 1
    assert list(lines[0].get_xdata()) == list(grid["study_detectors"]["false_alarms_per_1000"])
    assert {t.get_text() for t in panel.texts} == {"h=2", "h=8"}


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"rule": "cusum", "h": [2.0, -1.0]}, "detectors[0].h[1]: expected a value > 0, got -1.0"),
        ({"rule": "cusum", "h": [4.0, 2.0]}, "detectors[0].h[1]: a threshold grid must increase, got 2"),
        ({"rule": "cusum", "h": [4.0]}, "detectors[0].h: a threshold grid needs at least 2 values, got 1"),
        ({"rule": "cusum", "h": {"start": 1.0, "stop": 3.0}}, "detectors[0].h.num: missing"),
        ({"rule": "cusum", "h": {"start": 1.0, "stop": 3.0, "num": 1}},
         "detectors[0].h.num: expected an integer in [2, 1000], got 1"),
        ({"rule": "cusum", "h": {"start": 3.0, "stop": 1.0, "num": 3}},
         "detectors[0].h.stop: expected a value above start = 3, got 1"),
        ({"rule": "cusum", "h": {"start": 1.0, "stop": 3.0, "num": 3, "step": 1}},
         "detectors[0].h.step: unknown key; did you mean 'stop'?"),
        ({"rule": "tempered_bayes", "h": [1.0, 2.0]}, "detectors[0].h: unknown parameter of detector"),
        ({"rule": "cusum", "h": [1.0, 2.0], "curve": "x"}, "detectors[0].curve: set by a threshold grid"),
        ({"rule": "chi2_window", "window": 0}, "detectors[0].window: expected a positive integer, got 0"),
        ({"rule": "bias_glr", "h": -3.0}, "detectors[0].h: expected a positive number, got -3.0"),
        ({"rule": "bias_glr", "window": 1.5}, "detectors[0].window: expected a positive integer, got 1.5"),
    ],
)
def test_bad_grids_and_parameters_one_line_exit_2(tmp_path: Path, capsys, entry, message) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(dumps_toml(study_data([entry])))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_a_study_runs_the_innovation_tests_with_a_grid(capsys) -> None:
    """``bias_glr`` with a threshold grid through the whole study: one detector per h, its
    operating-curve row, and a pre-check note instead of an evidence level it does not have."""
    study = Study.from_dict(study_data([{"name": "bias", "rule": "bias_glr", "window": 8, "h": [6.0, 40.0]}],
                                       seeds=2))  # fmt: skip
    result = study.run()
    table = result["study_detectors"]
    assert list(table["detector"]) == ["bias_h6", "bias_h40"] and list(table["curve"]) == ["bias", "bias"]
    runs = result.runs
    alarms = [runs.loc[runs["detector"] == d, "alarms"].sum() for d in table["detector"]]
    assert alarms[0] > alarms[1]  # a lower threshold alarms more, on the same noise
    from dcgame.experiment.precheck import evidence_needed

    assert all(evidence_needed(entry, study.config) is None for entry in study.config.detectors)
