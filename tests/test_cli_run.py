"""`dcgame run` and `dcgame init` end to end: paper.toml equals `dcgame reproduce`; bad input is
one stderr line, exit 2, nothing written."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from dcgame.cli import main
from dcgame.commands.init import template_text
from dcgame.experiment.api import Study
from dcgame.experiment.toml import dumps_toml, load_study_file

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TABLES = ["part1_costs.csv", "part1_delays.csv", "part2_runs.csv", "part2_summary.csv"]


def paper_toml(tmp_path: Path, n_seeds: int = 2) -> Path:
    data = load_study_file(EXAMPLES / "paper.toml")
    data["parts"][1]["seeds"] = {"start": 1018, "count": n_seeds}
    path = tmp_path / "paper.toml"
    path.write_text(dumps_toml(data))
    return path


def test_paper_toml_gives_exactly_the_files_of_reproduce(tmp_path: Path, capsys) -> None:
    study = paper_toml(tmp_path)
    assert main(["run", str(study), "--out", str(tmp_path / "run")]) == 0
    assert main(["reproduce", "--mc", "2", "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert "H200_beta1" in out
    files_run = sorted(p.name for p in (tmp_path / "run").iterdir())
    files_rep = sorted(p.name for p in (tmp_path / "rep").iterdir())
    assert files_run == files_rep
    for name in TABLES:
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "rep" / name).read_bytes(), name


def test_three_mode_example_runs_from_the_cli(tmp_path: Path, capsys) -> None:
    data = load_study_file(EXAMPLES / "motor.toml")
    data.update(horizon=300, seeds=[1, 2])
    data["outputs"]["format"] = "parquet"
    study = tmp_path / "motor.toml"
    study.write_text(dumps_toml(data))
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["manifest.json", "study_delays.parquet", "study_runs.parquet", "study_summary.parquet"]
    summary = pd.read_parquet(tmp_path / "out" / "study_summary.parquet")
    assert "n_diverged" in summary.columns and set(summary["n_seeds"]) == {2}


def bad_study(tmp_path: Path, key: str, value) -> Path:
    data = load_study_file(EXAMPLES / "paper.toml")
    target = data
    *parents, last = key.split(".")
    for part in parents:
        target = target[int(part)] if part.isdigit() else target[part]
    target[last] = value
    path = tmp_path / "bad.toml"
    path.write_text(dumps_toml(data))
    return path


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("horizon", 0, "horizon: expected a positive integer, got 0"),
        ("plant.modes.1.A", [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]], "plant.modes[1].A: expected 3x3, got 3x2"),
        ("detector.treshold", 0.9, "detector.treshold: unknown key; did you mean 'threshold'?"),
        ("detector.threshold", 1.5, "detector.threshold: expected a value in (0, 1), got 1.5"),
    ],
)
def test_bad_study_file_one_line_exit_2_nothing_written(tmp_path: Path, capsys, key, value, message) -> None:
    study = bad_study(tmp_path, key, value)
    out = tmp_path / "never"
    assert main(["run", str(study), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"dcgame run: error: {message}\n"
    assert not out.exists()


def test_bad_study_via_subprocess_has_no_traceback(tmp_path: Path) -> None:
    study = bad_study(tmp_path, "plant.V", -1.0)
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-m", "dcgame", "run", str(study), "--out", str(out)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == ["dcgame run: error: plant.V: not positive definite (smallest "
                                                "eigenvalue -1)"]  # fmt: skip
    assert not out.exists()


def test_missing_file_and_output_path_that_is_a_file(tmp_path: Path, capsys) -> None:
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert capsys.readouterr().err == f"dcgame run: error: {tmp_path / 'nope.toml'}: no such study file\n"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", str(paper_toml(tmp_path)), "--out", str(blocker)]) == 2
    assert "--out" in capsys.readouterr().err and blocker.read_text() == "x"


def test_check_validates_and_writes_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "never"
    assert main(["run", str(EXAMPLES / "motor.toml"), "--check", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "M=3 modes (nominal, actuator_fault, sensor_attack)" in text and "valid" in text
    assert not out.exists()


def test_init_writes_a_runnable_template(tmp_path: Path, capsys) -> None:
    path = tmp_path / "study.toml"
    assert main(["init", str(path)]) == 0
    text = path.read_text()
    assert text == template_text() and text.count("#") > 40  # commented
    data = tomllib.loads(text)
    Study.from_dict(data)  # valid as written
    data.update(horizon=450, seeds=[1])
    result = Study.from_dict(data).run()
    assert set(result) == {"study_costs", "study_delays"}
    assert main(["init", str(path)]) == 2
    assert capsys.readouterr().err.endswith("already exists (use --force to overwrite)\n")
    path.write_text("changed")
    assert main(["init", str(path), "--force"]) == 0 and path.read_text() == template_text()
    capsys.readouterr()
    assert main(["init", "-"]) == 0 and capsys.readouterr().out == template_text()
