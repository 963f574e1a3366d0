"""``[[detectors]]`` in study files and ``dcgame run``: every scenario once per listed detector on
the same noise, one row per detector in the tables, switch-pooled metrics, the pre-check, errors."""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from dcgame.changedetection import belief_holds, detection_records, summarise
from dcgame.cli import main
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.experiment.api import Study
from dcgame.experiment.runner import _batch, step_components
from dcgame.experiment.tables import SWITCH_COLUMNS
from dcgame.experiment.toml import dumps_study, dumps_toml, load_study_file, parse_study

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
BAYES = {"name": "bayes", "rule": "tempered_bayes"}
CUSUM = {"name": "cusum5", "rule": "cusum", "h": 5.0}


def study_data(detectors: list[dict[str, Any]] | None = None, *, seeds: int = 4) -> dict[str, Any]:
    """The paper plant, T = 300: a fixed schedule, a periodic H = 100 one and a Markov chain
    redrawn per seed that rarely switches (some seeds never do)."""
    data = load_study_file(EXAMPLES / "detectors.toml")
    data.pop("detectors")
    data["horizon"] = 300
    data["controller"]["r_s"] = [0.25, 4.0]
    data["seeds"] = {"start": 1, "count": seeds}
    data["schedules"].append({"name": "rare", "kind": "markov", "transition": [[0.997, 0.003], [0.02, 0.98]],
                              "seed": 5, "redraw": "per_seed"})  # fmt: skip
    if detectors is not None:
        data["detectors"] = copy.deepcopy(detectors)
    return data


@pytest.fixture(scope="module")
def both() -> Any:
    return Study.from_dict(study_data([BAYES, CUSUM])).run()


def test_two_detectors_equal_two_single_detector_runs_bit_for_bit(both) -> None:
    for entry in (BAYES, CUSUM):
        alone = Study.from_dict(study_data([entry])).run()
        for kind in ("runs", "delays", "summary", "detectors"):
            mine = both[f"study_{kind}"]
            mine = mine[mine["detector"] == entry["name"]].reset_index(drop=True)
            pd.testing.assert_frame_equal(mine, alone[f"study_{kind}"], check_exact=True)
        full = both.runs[both.runs["detector"] == entry["name"]].reset_index(drop=True)
        # The full runs hold every component's per-run outputs (<NA> where a detector has none).
        others = [c for c in full.columns if c not in alone.runs.columns]
        assert full[others].isna().all().all()
        pd.testing.assert_frame_equal(full[list(alone.runs.columns)], alone.runs, check_exact=True)
    assert {"alarms", "decision", "n_false_alarms", "first_false_alarm"} <= set(both.runs.columns)


def test_a_tempered_bayes_entry_reproduces_the_tables_without_detectors(both) -> None:
    today = Study.from_dict(study_data(None)).run()
    bayes = Study.from_dict(study_data([BAYES])).run()
    for kind in ("runs", "delays", "summary"):
        old, new = today[f"study_{kind}"], bayes[f"study_{kind}"]
        added = [c for c in new.columns if c not in old.columns]
        assert set(added) <= {"detector", *SWITCH_COLUMNS, "n_false_alarms"} and "detector" in added
        assert set(new["detector"]) == {"bayes"}
        pd.testing.assert_frame_equal(new[list(old.columns)], old, check_exact=True)


def test_the_summary_pools_switches_as_the_trace_oracle_does(both) -> None:
    """One (scenario, detector, r_s) row of each kind, recomputed from the engine's traces of the
    same trajectories by dcgame.changedetection.metrics (detection_records + summarise)."""
    study = Study.from_dict(study_data([BAYES, CUSUM]))
    cfg = study.config
    sweep = cfg.sweep("study")
    summary = both["study_summary"]
    checked_no_switch = False
    for name in ("H100_beta1@cusum5", "rare_beta1@cusum5", "rare_beta1@bayes", "fixed_beta1@cusum5"):
        scenario = next(s for s in sweep.scenarios if s.name == name)
        batch, labels = _batch(sweep, [scenario])
        result = simulate(
            sweep.model, batch, **step_components(sweep, scenario), traces=True, kernel="scalar"
        )
        rows = np.flatnonzero(labels["r_s"].to_numpy() == 4.0)
        holds = belief_holds(result.traces["belief"][rows], 0.99)
        oracle = summarise(*detection_records(holds, result.traces["mode"][rows]))
        base, detector = name.split("@")
        row = summary[
            (summary["scenario"] == base) & (summary["detector"] == detector) & (summary["r_s"] == 4.0)
        ]
        row = row.iloc[0]
        assert row["switches"] == oracle.n_switches
        assert row["runs_without_switch"] == oracle.n_runs_without_switch
        np.testing.assert_allclose(
            row["false_alarms_per_1000"], oracle.false_alarms_per_1000, rtol=0, atol=1e-12
        )
        if oracle.n_switches:
            np.testing.assert_allclose(row["switch_delay_median"], oracle.delay_median, rtol=0, atol=0)
            assert row["missed_share"] == oracle.n_missed / oracle.n_switches
        else:
            assert np.isnan(row["switch_delay_median"]) and np.isnan(row["missed_share"])
        checked_no_switch |= 0 < oracle.n_runs_without_switch < len(rows)
    assert checked_no_switch  # the Markov scenario has seeds with and seeds without a switch
    fixed = summary[summary["scenario"] == "fixed_beta1"]
    assert (
        fixed["arl0"].notna().all() and summary.loc[summary["scenario"] == "H100_beta1", "arl0"].isna().all()
    )


def test_detectors_round_trip_through_toml() -> None:
    data = study_data([BAYES, CUSUM, {"name": "glr", "rule": "window_glr", "params": {"h": 4, "window": 10}},
                       {"name": "hot", "rule": "tempered_bayes", "beta": 4, "floor": 1e-9}])  # fmt: skip
    config = parse_study(data)
    assert [d.name for d in config.detectors] == ["bayes", "cusum5", "glr", "hot"]
    assert config.detectors[2].params == {"h": 4.0, "window": 10}
    again = parse_study(tomllib.loads(dumps_study(config)))
    assert again == config and again.fingerprint() == config.fingerprint()
    assert dumps_study(again) == dumps_study(config)
    names = [s.name for s in config.sweep("study").scenarios]
    assert names[:4] == ["fixed_beta1@bayes", "fixed_beta1@cusum5", "fixed_beta1@glr", "fixed_beta1@hot"]
    hot = config.sweep("study").scenarios[3]
    assert hot.beta == 4.0 and hot.rule.floor == 1e-9 and hot.rule.initial_weight == 0.6
    assert config.sweep("study").scenarios[0].rule is None  # the default step, exactly


def test_the_detectors_change_the_fingerprint_and_nothing_else_without_them() -> None:
    plain = parse_study(study_data(None))
    assert plain.detectors == () and "[[detectors]]" not in dumps_study(plain)
    assert parse_study(study_data([BAYES])).fingerprint() != plain.fingerprint()


# --------------------------------------------------------------------------- dcgame run


def _write(tmp_path: Path, data: dict[str, Any]) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(dumps_toml(data))
    return path


def test_dcgame_run_writes_the_precheck_the_detector_tables_and_the_figure(tmp_path: Path, capsys) -> None:
    huge = {"name": "cusum_huge", "rule": "cusum", "h": 1e6}  # needs more evidence than any dwell gives
    path = _write(tmp_path, study_data([BAYES, CUSUM, huge], seeds=3))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    names = sorted(p.name for p in out.iterdir())
    for name in (
        "precheck.csv",
        "study_detectors.csv",
        "study_summary.csv",
        "figure_study.png",
        "manifest.json",
    ):
        assert name in names
    precheck = pd.read_csv(out / "precheck.csv")
    assert set(precheck["detector"]) == {"bayes", "cusum5", "cusum_huge"}
    assert precheck.loc[precheck["detector"] == "cusum_huge", "undetectable"].any()
    assert not precheck.loc[precheck["detector"] == "cusum5", "undetectable"].any()
    warnings = [line for line in captured.err.splitlines() if "practically undetectable" in line]
    assert warnings and all("'cusum_huge'" in line for line in warnings)
    assert warnings[0].startswith("dcgame run: warning: detector 'cusum_huge': switch nominal->compromised")
    summary = pd.read_csv(out / "study_summary.csv")
    assert list(summary.columns[:3]) == ["scenario", "detector", "r_s"]
    assert set(SWITCH_COLUMNS) <= set(summary.columns)
    detectors = pd.read_csv(out / "study_detectors.csv")
    assert list(detectors["detector"]) == ["bayes", "cusum5", "cusum_huge"]
    assert "detector bayes" in captured.out and "detector cusum5" in captured.out


def _one_mode(data: dict[str, Any]) -> dict[str, Any]:
    data["plant"]["modes"] = data["plant"]["modes"][:1]
    data["schedules"] = [s for s in data["schedules"] if s["kind"] == "fixed"]
    return data


@pytest.mark.parametrize(
    ("detectors", "edit", "message"),
    [
        ([{"rule": "cusum", "h": 0}], None, "detectors[0].h: expected a positive number, got 0.0"),
        ([{"rule": "cusum", "h": -2}], None, "detectors[0].h: expected a positive number, got -2.0"),
        (
            [{"rule": "window_glr", "window": 0}],
            None,
            "detectors[0].window: expected a positive integer, got 0",
        ),
        ([{"rule": "cusun"}], None, "detectors[0].rule: unknown detector 'cusun' (did you mean 'cusum'?)"),
        (
            [{"rule": "cusum", "threshold": 3}],
            None,
            "detectors[0].threshold: unknown parameter of detector 'cusum'",
        ),
        (
            [{"rule": "cusum"}],
            _one_mode,
            "detectors[0]: a cusum detector needs at least two modes, the plant has 1",
        ),
        ([{"rule": "cusum", "beta": 2}], None, "detectors[0].beta: only the tempered-Bayes rules"),
        (
            [{"name": "a", "rule": "cusum"}, {"name": "a", "rule": "oracle"}],
            None,
            "detectors[1].name: duplicate detector name 'a'",
        ),
        ([{"name": "x"}], None, "detectors[0].rule: missing"),
        (
            [{"rule": "tempered_bayes", "floor": 0.7}],
            None,
            "detectors[0].floor: expected a value in [0, 1/M)",
        ),
    ],
)
def test_bad_detectors_are_refused_before_any_work(tmp_path: Path, capsys, detectors, edit, message) -> None:
    data = study_data(detectors)
    if edit is not None:
        data = edit(data)
    path = _write(tmp_path, data)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_the_example_study_file_is_valid(capsys) -> None:
    assert main(["run", str(EXAMPLES / "detectors.toml"), "--check"]) == 0
    assert "detectors: bayes (tempered_bayes), cusum5 (cusum)" in capsys.readouterr().out


@pytest.mark.slow
def test_the_example_study_runs(tmp_path: Path) -> None:
    out = tmp_path / "ex"
    assert main(["run", str(EXAMPLES / "detectors.toml"), "--out", str(out), "--no-figures"]) == 0
    detectors = pd.read_csv(out / "study_detectors.csv")
    assert list(detectors["detector"]) == ["bayes", "cusum5", "cusum2", "sr", "glr", "oracle"]
    oracle = detectors.set_index("detector").loc["oracle"]
    assert oracle["switch_delay_median"] == 0 and oracle["false_alarms_per_1000"] == 0


def test_the_study_validates_detector_entries_built_in_python() -> None:
    config = parse_study(study_data([CUSUM]))
    entry = dataclasses.replace(config.detectors[0], params={"h": -1.0})
    with pytest.raises(DcgameError, match=r"^detectors\[0\]\.h: expected a positive number"):
        dataclasses.replace(config, detectors=(entry,))


def test_worker_processes_and_chunks_give_the_same_tables(both, tmp_path: Path) -> None:
    """Component scenarios pickle to spawned workers; chunking never changes a number."""
    study = Study.from_dict(study_data([BAYES, CUSUM]))
    again = study.run(tmp_path / "w", chunk_size=1, workers=2)
    for name in both.tables:
        pd.testing.assert_frame_equal(again[name], both[name], check_exact=True)
