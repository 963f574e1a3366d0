"""Regression fixtures: the tables of `dcgame reproduce --mc 20` and `dcgame run examples/motor.toml`.

The files under ``tests/fixtures/regression/`` were written by version 0.1 (commit 6959d8d) before
the engine was redesigned. Every table must stay identical byte for byte; a change that moves a
number has to replace the fixture in the same commit and say why (README, "Numbers never change
silently").
"""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest

from dcgame.cli import main

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures" / "regression"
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
