"""``dcgame margin`` and ``dcgame codesign`` end to end, and their bad-input behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame import paper_model
from dcgame.cli import main


def test_margin_writes_tables_figures_and_manifest(tmp_path, capsys):
    out = tmp_path / "m"
    argv = [
        "margin",
        "--out",
        str(out),
        "--pi-points",
        "6",
        "--r-s",
        "0.5,2",
        "--steps",
        "4",
        "--dwell-seeds",
        "1",
    ]
    status = main(argv)
    assert status == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "margin_grid.csv",
        "margin_summary.csv",
        "theorem1_region.csv",
        "output_feedback_map.csv",
        "output_feedback.png",
        "output_feedback.pdf",
        "theorem1_steps.csv",
        "theorem1_summary.csv",
        "theorem1_sensitivity.csv",
        "dwell_intervals.csv",
        "dwell_summary.csv",
        "margin_heatmap.png",
        "margin_heatmap.pdf",
        "theorem1_bound.png",
        "theorem1_bound.pdf",
        "dwell_bound.png",
        "manifest.json",
    } <= names
    grid = pd.read_csv(out / "margin_grid.csv")
    assert len(grid) == 2 * 6 * 2
    steps = pd.read_csv(out / "theorem1_steps.csv")
    ok = steps[steps["status"] == "ok"]
    assert len(ok) > 0 and ok["holds_trajectory"].all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "margin" and manifest["r_s"] == [0.5, 2.0]
    assert set(manifest["files"]) == names - {"manifest.json"}
    text = capsys.readouterr().out
    assert "Theorem 1" in text and "dwell intervals" in text
    assert "Theorem 1 does not apply anywhere on paper plant with Lemma 1's margins" in text
    assert "Lemma 1's loop has a positive margin where the real loop diverges" in text
    region = pd.read_csv(out / "theorem1_region.csv")
    assert set(region["margin"]) == {"lemma1", "true"} and len(region) == 4
    assert region.loc[region["margin"] == "lemma1", "applies"].eq("empty").all()
    of = pd.read_csv(out / "output_feedback_map.csv")
    hot = of[of["kind"] == "believed mode"]
    assert len(hot) == 2 * 2 * 2  # r_s x true mode x believed mode (one alternative each)
    assert len(of[of["kind"] == "edge"]) == 2 * 2 * 6


def test_margin_words_follow_the_signs(capsys):
    """Mode 1 at the blind belief has no margin on the paper plant: no 'grows' or 'margin range'."""
    from dcgame.commands.margin import margin_report, margin_tables

    _, summary = margin_tables(paper_model(), np.linspace(0, 1, 5), np.array([0.25, 1.0, 16.0]))
    lines = margin_report(summary, ("nominal", "compromised"))
    mode1 = next(line for line in lines if line.startswith("mode 1"))
    assert summary.loc[summary["mode"] == 1, "true_margin_blind_belief"].max() < 0
    assert "no Lyapunov margin for any r_s" in mode1 and "unstable" in mode1
    assert "grows" not in mode1 and "positive" not in mode1
    mode0 = next(line for line in lines if line.startswith("mode 0"))
    assert summary.loc[summary["mode"] == 0, "true_margin_blind_belief"].min() > 0
    assert "positive" in mode0 and "diverges" not in mode0
    # With the output-feedback map the same line says that the loop the controller closes diverges.
    from dcgame.commands.margin import output_feedback_tables

    of = output_feedback_tables(
        paper_model(), np.array([0.25, 1.0, 16.0]), np.linspace(0, 1, 3), transient_steps=2
    )
    mode0 = next(
        line for line in margin_report(summary, ("nominal", "compromised"), of) if line.startswith("mode 0")
    )
    assert mode0.endswith(
        "yet the output-feedback loop there diverges for every r_s (spectral radius 1.236 .. 1.715)"
    )


def small_motor_study(tmp_path: Path) -> Path:
    text = (Path(__file__).parents[1] / "examples" / "motor.toml").read_text()
    text = text.replace("horizon = 1200", "horizon = 820")
    text = text.replace("r_s = [0.01, 0.1, 1.0, 10.0, 100.0]", "r_s = [0.01, 1.0]")
    text = text.replace("count = 20", "count = 2")
    path = tmp_path / "motor_small.toml"
    path.write_text(text)
    return path


def test_margin_honours_a_three_mode_study(tmp_path, capsys):
    study = small_motor_study(tmp_path)
    out = tmp_path / "m3"
    assert (
        main(
            [
                "margin",
                "--out",
                str(out),
                "--study",
                str(study),
                "--pi-points",
                "5",
                "--dwell-seeds",
                "1",
                "--no-figures",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "Theorem 1 is stated for two modes" in text
    grid = pd.read_csv(out / "margin_grid.csv")
    assert sorted(grid["r_s"].unique()) == [0.01, 1.0]  # the study's r_s grid
    assert set(grid["edge"]) == {1, 2} and set(grid["mode"]) == {0, 1, 2}
    assert not (out / "theorem1_steps.csv").exists()
    sens = pd.read_csv(out / "theorem1_sensitivity.csv", dtype={"pair": str})
    assert set(sens["pair"]) == {"0,1", "0,2"}  # Theorem 1 read on each two-mode sub-plant
    dwell = pd.read_csv(out / "dwell_intervals.csv")
    assert {"H200_beta1", "H200_beta4", "H200_beta8"} <= set(dwell["scenario"])
    assert {(0, 1), (1, 0), (0, 2), (2, 0)} <= set(zip(dwell["mode_from"], dwell["mode_to"]))
    assert dwell.loc[dwell["e_bar"] == "realised", "holds_state"].all()
    assert not dwell["scenario"].str.contains("imm").any()  # the transition-prior scenario is skipped
    manifest = json.loads((out / "manifest.json").read_text())
    assert any("imm" in s for s in manifest["dwell"]["skipped"])


def test_margin_out_defaults_under_results(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert (
        main(
            ["margin", "--pi-points", "3", "--r-s", "1", "--steps", "2", "--dwell-seeds", "0", "--no-figures"]
        )
        == 0
    )
    assert (tmp_path / "results" / "margin" / "manifest.json").is_file()


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--r-s", "-1"], "--r-s: expected values > 0"),
        (["--r-s", "a,b"], "--r-s: expected comma-separated numbers"),
        (["--pi-points", "1"], "--pi-points: expected an integer >= 2"),
        (["--study", "/nonexistent/study.toml"], "--study: no such file"),
        (["--confidence", "1.5"], "--confidence: expected a value in (0, 1)"),
        (["--dwell-seeds", "-1"], "--dwell-seeds: expected an integer >= 0"),
        (["--transient-steps", "0"], "--transient-steps: expected a positive integer"),
    ],
)
def test_margin_bad_input_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "m"
    assert main(["margin", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_out_is_a_file(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert main(["margin", "--out", str(target), "--pi-points", "3", "--r-s", "1"]) == 2
    assert "is a file" in capsys.readouterr().err
    assert target.read_text() == "x"


def test_codesign_tables_and_manifest(tmp_path, capsys):
    out = tmp_path / "c"
    argv = [
        "codesign",
        "--out",
        str(out),
        "--mc",
        "2",
        "--horizon",
        "100",
        "--H",
        "40",
        "--betas",
        "1,4",
        "--r-s",
        "0.25,1",
        "--no-figures",
    ]
    assert main(argv) == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "codesign_runs.csv",
        "codesign_cells.csv",
        "codesign_designs.csv",
        "codesign_ranking.csv",
        "codesign_best_responses.csv",
        "codesign_nash_shares.csv",
        "manifest.json",
    } <= names
    designs = pd.read_csv(out / "codesign_designs.csv").set_index("design")
    assert designs.loc["modular", "ratio_to_codesigned"] >= 1.0
    assert designs.loc["modular", "ratio_ci_low"] >= 1.0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["r_s"] == [0.25, 1.0] and manifest["schedule"]["modes_visited"] == [0, 1]
    assert "price of modularity" in capsys.readouterr().out


def test_codesign_honours_a_three_mode_study(tmp_path, capsys):
    study = small_motor_study(tmp_path)
    out = tmp_path / "c3"
    argv = [
        "codesign",
        "--out",
        str(out),
        "--study",
        str(study),
        "--betas",
        "1,4",
        "--schedule",
        "H200_beta1",
        "--no-figures",
    ]
    assert main(argv) == 0
    runs = pd.read_csv(out / "codesign_runs.csv")
    assert sorted(runs["r_s"].unique()) == [0.01, 1.0]  # the study's r_s grid
    assert sorted(runs["seed"].unique()) == [1, 2]  # the study's seeds
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["schedule"]["modes_visited"] == [0, 1, 2] and manifest["horizon"] == 820


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--betas", "2,4"], "betas: must contain 1"),
        (["--mc", "1"], "--mc: expected at least 2 seeds"),
        (["--horizon", "100", "--H", "200"], "horizon: expected an integer > H = 200"),
        (["--schedule", "x"], "--schedule: needs --study"),
        (["--study", "/nonexistent/s.toml"], "--study: no such file"),
        (
            ["--r-s", "0.5,2"],
            "--r-objective: the baseline r_s = 0.25 (the default weight of the controller's",
        ),
    ],
)
def test_codesign_bad_input_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "c"
    assert main(["codesign", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_codesign_refuses_a_schedule_name_the_study_lacks(tmp_path, capsys):
    study = small_motor_study(tmp_path)
    assert main(["codesign", "--out", str(tmp_path / "c"), "--study", str(study), "--schedule", "nope"]) == 2
    assert "--schedule: no switching scenario 'nope'" in capsys.readouterr().err


def test_theorem1_tables_bank_wide_e_bar_where_it_exists():
    """With the belief on the active mode every observer has a stationary error covariance."""
    from dcgame.commands.margin import theorem1_tables

    steps, summary = theorem1_tables(
        paper_model(), np.array([0.5, 4.0]), pi0=1.0, true_mode=0, steps=5, confidence=0.99
    )
    bank = steps[steps["variant"] == "true margin, e_bar of the whole bank"]
    assert len(bank) == 10
    ok = bank[bank["status"] == "ok"]
    assert ok["holds_trajectory"].all()
    # It covers the active mode's matched filter (the same per-step level 1 − 0.01/(2·5)) and more.
    from dcgame.theory.resilience import e_bar_from_covariance, kalman_error_covariance

    own = e_bar_from_covariance(kalman_error_covariance(paper_model())[0], 1 - 0.01 / 10)
    assert (bank["e_bar"] >= own * (1 - 1e-12)).all() and (bank["e_bar"] > own * 1.01).any()
    _, blind = theorem1_tables(paper_model(), np.array([1.0]), pi0=0.0, true_mode=0, steps=3, confidence=0.99)
    row = blind[blind["variant"] == "true margin, e_bar of the whole bank"]
    assert row["status"].iloc[0].startswith("no stationary covariance")
