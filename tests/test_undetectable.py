"""A plant whose fault the observers cannot see: every number must say that nothing was detected.

``tests/fixtures/studies/undetectable.toml`` has two modes with the same A, B and C, so the two
mode-conditioned filters give the same innovations and the belief never moves: every switch is
missed, exactly. The tables, the console summary and the remedies verdict must all say so, and
none may report a delay (a delay of 0 or "no remedy needed" would be the defect of issue 28).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame.cli import main

STUDY = Path(__file__).resolve().parent / "fixtures" / "studies" / "undetectable.toml"


@pytest.fixture(scope="module")
def ran(tmp_path_factory) -> tuple[Path, str, str]:
    out = tmp_path_factory.mktemp("undetectable") / "run"
    import contextlib
    import io

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        assert main(["run", str(STUDY), "--out", str(out), "--no-figures"]) == 0
    return out, stdout.getvalue(), stderr.getvalue()


def test_every_table_reports_every_switch_missed_and_no_delay(ran) -> None:
    out, _, _ = ran
    summary = pd.read_csv(out / "study_summary.csv")
    switching = summary[summary["switches"] > 0]
    assert len(switching) == 9 and set(switching["scenario"]) == {"H100_beta1", "H100_beta8", "markov_beta1"}
    assert (switching["missed_share"] == 1.0).all() and (switching["detected_share"] == 0.0).all()
    assert (switching["preheld_share"] == 0.0).all()
    for column in ("delay_q25", "delay_median", "delay_q75", "delay_median_ci_low", "delay_median_ci_high",
                   "switch_delay_q25", "switch_delay_median", "switch_delay_q75"):  # fmt: skip
        assert summary[column].isna().all(), column  # no delay anywhere: never 0
    # every seed of a switching scenario failed; the fixed schedule has nothing to fail
    assert (switching["delay_failures"] == switching["n_seeds"]).all()
    fixed = summary[summary["scenario"] == "fixed_beta1"]
    assert (fixed["switches"] == 0).all() and (fixed["delay_failures"] == 0).all()
    assert (fixed["runs_without_switch"] == fixed["n_seeds"]).all()
    # the belief never moves, so the detector never leaves the true mode by mistake either
    assert (summary["false_alarms_per_1000"] == 0.0).all()

    delays = pd.read_csv(out / "study_delays.csv")
    assert len(delays) > 0 and (delays["outcome"] == "missed").all() and delays["failed"].all()
    assert delays["delay"].isna().all()
    runs = pd.read_csv(out / "study_runs.csv")
    assert runs["aggregate_delay"].isna().all()


def test_the_console_says_the_switches_were_not_detected(ran) -> None:
    _, stdout, stderr = ran
    lines = stdout.splitlines()
    for name in ("H100_beta1", "H100_beta8", "markov_beta1"):
        at = next(i for i, line in enumerate(lines) if line.startswith(f"  {name}:"))
        block = lines[at : at + 4]
        said = "0% detected, 0% pre-held, 100% missed; no switch detected, so no delay"
        assert any(said in x for x in block)
        assert any(x.startswith("    warning: 100% of the switches were not detected") for x in block)
    # the pre-check saw it before simulating, on stderr and again in the summary
    assert "practically undetectable" in stderr
    assert "pre-check (before the simulation" in stdout and "practically undetectable" in stdout


def test_the_remedies_verdict_says_the_switches_were_not_detected(tmp_path: Path) -> None:
    study = tmp_path / "undetectable_remedies.toml"
    study.write_text(
        STUDY.read_text().replace("count = 8", "count = 4")
        + '\n[[remedies]]\nname = "none"\nremedy = "none"\n'
        + '\n[[remedies]]\nname = "dither"\nremedy = "dither"\ngrid = {sigma = [0.2]}\n'
    )
    import contextlib
    import io

    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        code = main(["remedies", "--study", str(study), "--out", str(tmp_path / "rem"), "--mc", "4",
                     "--no-figures"])  # fmt: skip
    assert code == 0
    text = stdout.getvalue()
    assert "no remedy needed" not in text and "restores it" not in text
    said = "the switches were not detected: the remedy-free loop at r_s = 0.25 leaves 100% of them undetected"
    assert said in text
    summary = pd.read_csv(tmp_path / "rem" / "remedies_summary.csv")
    with_switches = summary[summary["switches"] > 0]
    assert len(with_switches) and np.all(with_switches["delay_median"].isna())
