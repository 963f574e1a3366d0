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
# The plant is built to trip the indistinguishable-modes warning; that warning is the point.
pytestmark = pytest.mark.filterwarnings("ignore:.*identical dynamics and output maps")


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
    assert np.all(with_switches["switch_delay_median"].isna())  # no detected switch, no delay
    assert (with_switches["detected_share"] == 0.0).all()


# --------------------------------------------------------------------------- known answers, both paths


def _engine_outcomes(initial_weight: float, schedules: np.ndarray, backend: str):
    """The undetectable plant (the belief never moves from its start) through the engine."""
    from conftest import make_batch
    from dcgame import Study
    from dcgame.detector import DetectorConfig
    from dcgame.engine import simulate

    model = Study.from_toml(STUDY).config.model
    cases = [(i, 0, 1.0, 1.0) for i in range(len(schedules))]
    batch = make_batch(model, schedules, [1], cases)
    return simulate(model, batch, detector=DetectorConfig(initial_weight=initial_weight), backend=backend)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_detector_stuck_on_the_initial_mode_misses_every_switch_out_and_pre_holds_every_switch_back(
    backend: str,
) -> None:
    from dcgame.metrics import MISSED, PREHELD
    from dcgame.schedules import FixedSchedule, MarkovSchedule, PeriodicSchedule

    T = 300
    schedules = np.stack([
        FixedSchedule(0).modes(T), PeriodicSchedule(100).modes(T),
        MarkovSchedule(np.array([[0.97, 0.03], [0.05, 0.95]]), seed=4).modes(T),
    ])  # fmt: skip
    # initial weight 100 on θ_0 = 0 (then renormalised: π_0 = 100/100.5 ≥ 0.99): mode 0 held throughout
    result = _engine_outcomes(100.0, schedules, backend)
    for row, modes in enumerate(schedules):
        to = modes[np.flatnonzero(modes[1:] != modes[:-1]) + 1]
        expected = np.where(to == 0, PREHELD, MISSED)  # back to the held mode: pre-held; out: missed
        assert result.outcomes[row, : to.size].tolist() == expected.tolist()
        assert result.n_switches[row] == to.size
    assert result.n_switches[0] == 0 and np.isnan(result.aggregate_delay).all()
    assert result.failed_switches.tolist() == [0, 1, int(np.sum(to != 0))]
    assert result.extra["n_false_alarms"].tolist() == [0, 0, 0]


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_detector_starting_on_the_wrong_mode_raises_exactly_one_false_alarm_at_step_0(backend: str) -> None:
    from dcgame.changedetection import arl0
    from dcgame.changedetection.metrics import RunRecords
    from dcgame.schedules import FixedSchedule

    # initial weight 0.0025 on θ_0 = 0 puts 0.5/0.5025 ≥ 0.99 on mode 1: held from step 0, never left
    schedules = np.stack([FixedSchedule(0).modes(200)] * 3)
    result = _engine_outcomes(0.0025, schedules, backend)
    assert result.extra["n_false_alarms"].tolist() == [1, 1, 1]
    assert result.extra["first_false_alarm"].tolist() == [0, 0, 0]
    records = RunRecords(n_switches=np.zeros(3, dtype=np.int64),
                         n_false_alarms=result.extra["n_false_alarms"],
                         first_false_alarm=result.extra["first_false_alarm"],
                         steps=np.full(3, 200))  # fmt: skip
    found = arl0(records)
    # run length k + 1 = 1 for each of the three runs, none censored: ARL0 = 3 / 3 exactly
    assert (found.estimate, found.n_alarms, found.n_censored, found.steps_observed) == (1.0, 3, 0, 3)


def test_arl0_of_known_run_lengths_with_censoring_is_exact() -> None:
    from dcgame.changedetection import arl0
    from dcgame.changedetection.metrics import RunRecords

    # alarms at steps 9 and 29 (run lengths 10 and 30); two runs censored at T = 100
    records = RunRecords(n_switches=np.zeros(4, dtype=np.int64), n_false_alarms=np.array([1, 2, 0, 0]),
                         first_false_alarm=np.array([9, 29, -1, -1]), steps=np.full(4, 100))  # fmt: skip
    found = arl0(records)
    assert found.steps_observed == 10 + 30 + 100 + 100 and found.n_alarms == 2
    assert found.estimate == 240 / 2  # exactly, no tolerance
