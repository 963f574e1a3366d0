"""``dcgame margin`` and ``dcgame codesign`` end to end, and their bad-input behaviour."""

from __future__ import annotations

import pandas as pd
import pytest

from dcgame.cli import main


def test_margin_writes_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "m"
    status = main(["margin", "--out", str(out), "--pi-points", "6", "--r-s", "0.5,2", "--steps", "4"])
    assert status == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "margin_grid.csv",
        "margin_summary.csv",
        "theorem1_steps.csv",
        "theorem1_summary.csv",
        "margin_heatmap.png",
        "margin_heatmap.pdf",
        "theorem1_bound.png",
        "theorem1_bound.pdf",
    } <= names
    grid = pd.read_csv(out / "margin_grid.csv")
    assert len(grid) == 2 * 6 * 2
    steps = pd.read_csv(out / "theorem1_steps.csv")
    ok = steps[steps["status"] == "ok"]
    assert len(ok) > 0 and ok["holds"].all()
    assert "Theorem 1" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--r-s", "-1"], "--r-s: expected values > 0"),
        (["--r-s", "a,b"], "--r-s: expected comma-separated numbers"),
        (["--pi-points", "1"], "--pi-points: expected an integer >= 2"),
        (["--study", "/nonexistent/study.toml"], "--study: no such file"),
        (["--level", "1.5"], "--level: expected a value in (0, 1)"),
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


def test_codesign_tables(tmp_path, capsys):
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
    } <= names
    designs = pd.read_csv(out / "codesign_designs.csv")
    assert designs.set_index("design").loc["modular", "ratio_to_codesigned"] >= 1.0
    assert "price of modularity" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--betas", "2,4"], "betas: must contain 1"),
        (["--mc", "1"], "--mc: expected at least 2 seeds"),
        (["--horizon", "100", "--H", "200"], "horizon: expected an integer > H = 200"),
    ],
)
def test_codesign_bad_input_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "c"
    assert main(["codesign", "--out", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
