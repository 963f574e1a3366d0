"""Regression fixtures: the tables of `dcgame reproduce --mc 20` and `dcgame run examples/motor.toml`.

Every table must stay identical byte for byte to ``tests/fixtures/regression/``; a change that
moves a number has to replace the fixture in the same commit and say why (README, "Numbers never
change silently").

``tests/fixtures/regression_v01/`` keeps the tables version 0.1 wrote (commit 6959d8d). The one
deliberate change since (CHANGES.md, "one definition of a detection") is checked cell by cell
below: a run or (scenario, r_s) without any switch has no delay (its 0 became empty), a pre-held
switch has no delay (its value became empty), and columns were appended (switch outcomes,
switch-pooled detection metrics, the noise-only reversal reference). Every other cell of the 0.1
tables is unchanged, as text.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import pandas as pd
import pytest

from dcgame.cli import main

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures" / "regression"
FIXTURES_V01 = HERE / "fixtures" / "regression_v01"
EXAMPLES = HERE.parent / "examples"


def _fixture_bytes(folder: Path, name: str) -> bytes:
    plain = folder / name
    if plain.exists():
        return plain.read_bytes()
    return gzip.decompress((folder / f"{name}.gz").read_bytes())


def _table_names(folder: Path) -> list[str]:
    return sorted(p.name.removesuffix(".gz") for p in folder.iterdir())


def _assert_same_tables(expected: Path, written: Path) -> None:
    names = _table_names(expected)
    assert names, "empty fixture folder"
    for name in names:
        got = (written / name).read_bytes()
        want = _fixture_bytes(expected, name)
        assert got == want, f"{name} differs from the 0.1 fixture"


@pytest.mark.slow
def test_reproduce_mc20_tables_equal_the_fixture(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert main(["reproduce", "--mc", "20", "--no-figures", "--out", str(out)]) == 0
    _assert_same_tables(FIXTURES / "reproduce_mc20", out)


@pytest.mark.slow
def test_motor_example_tables_equal_the_fixture(tmp_path: Path) -> None:
    out = tmp_path / "motor"
    assert main(["run", str(EXAMPLES / "motor.toml"), "--no-figures", "--out", str(out)]) == 0
    _assert_same_tables(FIXTURES / "motor", out)


def _text_table(folder: Path, name: str) -> pd.DataFrame:
    import io

    return pd.read_csv(io.BytesIO(_fixture_bytes(folder, name)), dtype=str, keep_default_na=False)


#: The 0.1 cells allowed to change, per table: (column, rows where it may change, new value).
_DELAY_COLUMNS = ["delay_q25", "delay_median", "delay_q75", "delay_median_ci_low", "delay_median_ci_high"]


def _switched_runs(fixture: str, name: str) -> set[tuple[str, ...]]:
    """The (seed,) scenario, r_s of the runs with at least one switch, from the new delay table."""
    delays = _text_table(FIXTURES / fixture, name.replace("_costs", "_delays").replace("_runs", "_delays"))
    keys = [k for k in ("seed", "scenario", "r_s") if k in delays]
    return set(map(tuple, delays[keys].to_numpy()))


def _allowed_changes(fixture: str, name: str, old: pd.DataFrame, new: pd.DataFrame) -> dict[str, pd.Series]:
    """Rows (a boolean Series per column) where 0.1's cell may differ; there it must be empty."""
    if name.endswith("_delays.csv"):
        return {"delay": new["outcome"] == "pre-held"}
    if name.endswith(("_costs.csv", "_runs.csv")):
        if name == "part2_runs.csv":  # the paper: Part II's delays are in Parquet, not a fixture
            return {"aggregate_delay": old["H"] == ""}  # the fixed schedule: no switch
        switched = _switched_runs(fixture, name)
        keys = [k for k in ("seed", "scenario", "r_s") if k in new]
        without = pd.Series([tuple(row) not in switched for row in new[keys].to_numpy()], index=new.index)
        return {"aggregate_delay": without}
    if name.endswith("_summary.csv"):
        no_switch = new["switches"] == "0"
        return {column: no_switch for column in _DELAY_COLUMNS}
    raise AssertionError(name)


@pytest.mark.parametrize("fixture", ["reproduce_mc20", "motor"])
def test_the_fixtures_differ_from_0_1_only_in_the_documented_cells(fixture: str) -> None:
    for name in _table_names(FIXTURES_V01 / fixture):
        old, new = _text_table(FIXTURES_V01 / fixture, name), _text_table(FIXTURES / fixture, name)
        assert list(new.columns[: len(old.columns)]) == list(old.columns), name  # columns only appended
        assert len(new) == len(old), name
        allowed = _allowed_changes(fixture, name, old, new)
        changed_somewhere = False
        for column in old.columns:
            differs = old[column] != new[column]
            may = allowed.get(column, pd.Series(False, index=old.index))
            assert not (differs & ~may).any(), f"{name}: {column} changed outside the documented cells"
            # where a change is allowed the new cell is empty (no delay), never 0
            assert (new.loc[may, column] == "").all(), f"{name}: {column} must be empty there"
            changed_somewhere |= bool(differs.any())
        if name != "part1_delays.csv":  # the paper has no pre-held switch
            assert changed_somewhere, f"{name}: expected the documented change"
