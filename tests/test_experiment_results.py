"""Results for notebooks: StudyResult (.runs, .delays, .summary, .plot, .to_files) and dcgame.trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dcgame
from dcgame.cli import main
from dcgame.errors import DcgameError
from dcgame.experiment.api import Study
from dcgame.experiment.presets import paper_study
from dcgame.schedules import PeriodicSchedule

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def paper_result():
    return Study(paper_study(2)).run()


def test_result_frames_stack_the_parts(paper_result) -> None:
    runs, delays, summary = paper_result.runs, paper_result.delays, paper_result.summary
    assert list(runs.columns[:2]) == ["part", "seed"]
    assert (runs["part"] == "part1").sum() == 7 * 7 and (runs["part"] == "part2").sum() == 2 * 5 * 7
    assert set(delays["part"]) == {"part1", "part2"}
    # The summary of part2 is the one written as part2_summary (with the extended columns).
    part2 = summary[summary["part"] == "part2"].drop(columns="part").reset_index(drop=True)
    paper_columns = list(paper_result["part2_summary"].columns)
    assert part2[paper_columns].equals(paper_result["part2_summary"])
    assert "n_diverged" in summary.columns


def test_a_result_repr_is_one_line_naming_its_tables(paper_result) -> None:
    text = repr(paper_result)
    assert "\n" not in text and text.startswith("StudyResult of \"Detection-control games")
    assert "part1_costs (49 rows)" in text and "part2_summary (35 rows)" in text
    assert text.endswith("; 0 diverged, 0 chunks reused")


def test_to_files_names_a_bad_argument_and_writes_nothing(paper_result, tmp_path) -> None:
    cases = [({"folder": 3}, "folder: expected a folder path, got int"),
             ({"folder": tmp_path / "out", "figures": "no"}, "figures: expected True or False, got str")]
    for kwargs, message in cases:
        with pytest.raises(DcgameError) as exc:
            paper_result.to_files(**kwargs)
        assert str(exc.value) == message
    assert not (tmp_path / "out").exists()


def test_plot_gives_one_figure_per_part(paper_result) -> None:
    figures = paper_result.plot()
    assert set(figures) == {"part1", "part2"}
    assert all(len(fig.axes) >= 2 for fig in figures.values())


def test_to_files_writes_what_dcgame_run_writes(tmp_path: Path, paper_result) -> None:
    files = paper_result.to_files(tmp_path / "api", figures=False)
    assert "part1_costs.csv" in files and "part2_runs.parquet" in files
    study = tmp_path / "paper.toml"
    from dcgame.experiment.toml import dumps_study

    study.write_text(dumps_study(paper_study(2)))
    assert main(["run", str(study), "--out", str(tmp_path / "cli"), "--no-figures"]) == 0
    for name in ("part1_costs.csv", "part1_delays.csv", "part2_runs.csv", "part2_summary.csv"):
        assert (tmp_path / "api" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name


def test_a_parquet_write_failing_in_the_writer_thread_reaches_the_caller(
    tmp_path: Path, paper_result, monkeypatch
) -> None:
    # to_files writes the full Parquet tables in a thread of its own while it writes the CSVs.
    import pandas as pd

    real = pd.DataFrame.to_parquet

    def failing(frame, where, **kwargs):
        if "switch_time" in frame.columns:  # the delays table
            Path(where).write_bytes(b"PAR1 half a file")
            raise OSError("disk full")
        return real(frame, where, **kwargs)

    monkeypatch.setattr(pd.DataFrame, "to_parquet", failing)
    with pytest.raises(OSError, match="disk full"):
        paper_result.to_files(tmp_path / "out", figures=False)
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert "part2_delays.parquet" not in written and not [n for n in written if n.startswith(".")]
    assert "part2_runs.parquet" in written and "part2_runs.csv" in written


def test_a_trajectory_equals_its_row_of_the_study(paper_result) -> None:
    run = dcgame.trajectory(dcgame.paper_model(), schedule=PeriodicSchedule(200), r_s=2.0, beta=4.0, seed=1)
    runs = paper_result.parts["part1"].runs
    row = runs[(runs["scenario"] == "H200_beta4") & (runs["r_s"] == 2.0)].iloc[0]
    assert run.summary["J_total"] == row["J_total"]
    assert run.summary["E_K"] == row["E_K"] and run.summary["E_pi"] == row["E_pi"]
    delays = paper_result.parts["part1"].delays
    rows = delays[(delays["scenario"] == "H200_beta4") & (delays["r_s"] == 2.0)]
    assert run.summary["switch_times"] == rows["switch_time"].tolist()
    np.testing.assert_array_equal(run.summary["delays"], rows["delay"].to_numpy())
    # J_total = Σ ||x_k||² (paper metric), from the traces.
    assert np.isclose(np.sum(run.frame["state_norm"].to_numpy() ** 2), row["J_total"], rtol=1e-12)


def test_trajectory_frame_is_tidy_and_consistent() -> None:
    model = dcgame.paper_model()
    run = dcgame.trajectory(model, schedule={"kind": "periodic", "H": 50}, r_s=1.0, seed=3, horizon=120)
    frame = run.frame
    assert len(frame) == 120 and frame["k"].tolist() == list(range(120))
    np.testing.assert_array_equal(frame["mode"], PeriodicSchedule(50).modes(120))
    names = [f"pi_{name}" for name in model.mode_names]
    belief = frame[names].to_numpy()
    np.testing.assert_allclose(belief.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(frame["belief_true"], belief[np.arange(120), frame["mode"]])
    assert frame["state_norm"].iloc[0] == np.linalg.norm(model.x0)
    assert (frame["beta"] == 1.0).all()
    fig = run.plot()
    assert len(fig.axes) == 3


def test_trajectory_takes_scenarios_and_mode_names_from_a_study() -> None:
    study = Study.from_toml(EXAMPLES / "motor.toml")
    run = dcgame.trajectory(study, schedule="H200_beta4", seed=2, horizon=300)
    assert (run.frame["beta"] == 4.0).all()
    assert run.frame["mode_name"].iloc[250] == "actuator_fault"
    fixed = dcgame.trajectory(EXAMPLES / "motor.toml", schedule="sensor_attack", horizon=50)
    assert set(fixed.frame["mode_name"]) == {"sensor_attack"}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"schedule": 0, "r_s": -1.0}, "r_s: expected a value > 0, got -1.0"),
        ({"schedule": 0, "beta": 0.0}, "beta: expected a value > 0, got 0.0"),
        ({"schedule": "bogus"}, "schedule: no mode named 'bogus' (modes: nominal, compromised)"),
        ({"schedule": 5}, "schedule: mode index 5 is out of range 0..1"),
        ({"schedule": PeriodicSchedule(50, cycle=(0, 2))}, "schedule: visits mode 2, the model has 2 modes"),
        ({"schedule": {"kind": "periodic"}}, "schedule.H: missing (the period, a positive integer)"),
    ],
)
def test_trajectory_refuses_bad_input_naming_the_field(kwargs, message) -> None:
    with pytest.raises(DcgameError) as exc:
        dcgame.trajectory(dcgame.paper_model(), horizon=20, **kwargs)
    assert str(exc.value) == message
