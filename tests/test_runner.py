"""dcgame.experiment.runner beyond tests/test_campaign.py: sweeps over several detector settings,
what a campaign folder records, progress totals, and a breakdown in a folder that already
existed (the mutation run of docs/mutation-results.md found these untested)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pandas as pd
import pytest

from dcgame import paper_model
from dcgame.detector import DetectorConfig
from dcgame.errors import NumericalBreakdown
from dcgame.experiment import Scenario, Sweep, run_sweep
from dcgame.experiment.api import Study
from dcgame.experiment.runner import CAMPAIGN_FILE, run_campaign
from dcgame.schedules import FixedSchedule, PeriodicSchedule
from test_breakdown import breaking_study

SEEDS = (1018, 1019, 1020)


def two_detector_sweep() -> Sweep:
    """Three scenarios; the middle one has its own detector, so the sweep runs as two batches."""
    scenarios = (
        Scenario("fixed_beta1", FixedSchedule(0), 1.0),
        Scenario("H20_own", PeriodicSchedule(20), 1.0, DetectorConfig(initial_weight=0.9)),
        Scenario("H20_beta4", PeriodicSchedule(20), 4.0),
    )
    return Sweep(paper_model(), scenarios, (0.25, 1.0), SEEDS, 50, 0.25)


def test_a_sweep_over_two_detector_settings_equals_its_scenarios_run_alone() -> None:
    sweep = two_detector_sweep()
    both = run_sweep(sweep)
    alone = [run_sweep(dataclasses.replace(sweep, scenarios=(s,))) for s in sweep.scenarios]
    # rows seed-major, then scenario in the sweep's order, then r_s; delays also by switch time
    keys = ["seed", "scenario", "r_s"]
    order = {s.name: i for i, s in enumerate(sweep.scenarios)}

    def arranged(frame: pd.DataFrame, extra: list[str]) -> pd.DataFrame:
        rank = frame.assign(_s=frame["scenario"].map(order))
        return (
            rank.sort_values(["seed", "_s", "r_s", *extra], kind="stable")
            .drop(columns="_s")
            .reset_index(drop=True)
        )

    runs = arranged(pd.concat([a.runs for a in alone], ignore_index=True), [])
    delays = arranged(pd.concat([a.delays for a in alone], ignore_index=True), ["switch_time"])

    def plain(frame: pd.DataFrame) -> pd.DataFrame:  # concatenation may turn a string column into object
        strings = [c for c in ("scenario", "schedule", "direction") if c in frame]
        return frame.astype(dict.fromkeys(strings, object))

    pd.testing.assert_frame_equal(plain(both.runs), plain(runs), check_exact=True)
    pd.testing.assert_frame_equal(plain(both.delays), plain(delays), check_exact=True)
    assert list(both.runs[keys].itertuples(index=False)) == sorted(
        both.runs[keys].itertuples(index=False), key=lambda r: (r.seed, order[r.scenario], r.r_s)
    )
    assert len(both.delays) > 0


def test_the_campaign_file_records_the_chunk_count(tmp_path: Path) -> None:
    sweep = two_detector_sweep()
    run_campaign(sweep, tmp_path / "c", chunk_size=2, progress=False, announce=None)
    stored = json.loads((tmp_path / "c" / CAMPAIGN_FILE).read_text())
    assert stored["n_chunks"] == 2 and stored["format"] == 2  # seeds 1018-1019 and 1020


def test_progress_adds_up_to_every_trajectory_step(tmp_path: Path) -> None:
    sweep = two_detector_sweep()
    heard: list[int] = []
    run_campaign(sweep, None, chunk_size=2, progress=heard.append, announce=None)
    assert sum(heard) == 3 * 3 * 2 * 50  # seeds x scenarios x r_s x T
    assert all(h > 0 for h in heard)


def test_a_breakdown_leaves_an_existing_empty_campaign_folder_in_place(tmp_path: Path) -> None:
    config = Study.from_dict(breaking_study()).config
    folder = tmp_path / "broken_campaign"
    folder.mkdir()
    with pytest.raises(NumericalBreakdown):
        run_campaign(config.sweep("broken"), folder, chunk_size=2, progress=False, announce=None)
    assert folder.is_dir() and list(folder.iterdir()) == []
    fresh = tmp_path / "fresh"
    with pytest.raises(NumericalBreakdown):
        run_campaign(config.sweep("broken"), fresh, chunk_size=2, progress=False, announce=None)
    assert not fresh.exists()
