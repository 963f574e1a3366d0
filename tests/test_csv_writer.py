"""``dcgame.io.write_csv`` writes exactly the bytes of pandas' ``to_csv`` (the oracle).

The writer formats plain tables itself (each distinct value once) and hands every other table to
pandas; both must give ``frame.to_csv(index=False, na_rep="", lineterminator="\\n")`` byte for
byte, whatever the path.
"""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcgame import io as dio
from dcgame.io import read_csv, write_csv


def pandas_bytes(frame: pd.DataFrame) -> bytes:
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False, na_rep="", lineterminator="\n")
    return buffer.getvalue().encode("utf-8")


def awkward_doubles(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random bit patterns (every exponent, subnormals, NaN payloads) and the edge values of repr."""
    bits = rng.integers(0, 2**64, size=n, dtype=np.uint64)
    values = bits.view(np.float64).copy()
    edges = [0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 1e16, 9999999999999998.0, 1e-4,
             9.999999999999999e-05, 1e-5, 5e-324, 1.7976931348623157e308, 123456789012345678.0,
             0.1, 1 / 3, 2.0**53, 100.0, 1e22]  # fmt: skip
    values[: len(edges)] = edges
    return values


@pytest.mark.parametrize("rows", [3, 200, 5000])
def test_plain_columns_match_pandas_byte_for_byte(tmp_path, rows):
    rng = np.random.default_rng(rows)
    few = rng.choice([0.25, 1.0, -0.0, 0.0, np.nan, 16.0, 1e-7], size=rows)  # few distinct values
    frame = pd.DataFrame({
        "seed": rng.integers(-(2**63), 2**63 - 1, size=rows, dtype=np.int64),
        "many": awkward_doubles(rng, rows) if rows >= 20 else rng.normal(size=rows),
        "few": few,
        "count": rng.integers(0, 3, size=rows).astype(np.uint8),
        "flag": rng.random(rows) < 0.5,
        "H": pd.array(np.where(rng.random(rows) < 0.3, None, rng.integers(0, 400, rows)), dtype="Int64"),
        "ok": pd.array(np.where(rng.random(rows) < 0.3, None, rng.random(rows) < 0.5), dtype="boolean"),
        "name": pd.array(rng.choice(["H200_beta1", "fixed beta 1", "naïve-π", None], size=rows), dtype="str"),
        "label": pd.Series(rng.choice(["a", "b c", None], size=rows), dtype=object),
    })  # fmt: skip
    assert dio._csv_fields(frame) is not None  # the fast path is the one under test
    write_csv(frame, tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_bytes() == pandas_bytes(frame)


def test_signed_zeros_and_nan_payloads_are_told_apart(tmp_path):
    values = np.array([0.0, -0.0] * 100 + [np.nan, -np.nan] * 100)
    frame = pd.DataFrame({"x": values, "y": np.arange(values.size)})
    write_csv(frame, tmp_path / "t.csv")
    text = (tmp_path / "t.csv").read_bytes()
    assert text == pandas_bytes(frame)
    assert text.count(b"\n-0.0,") == 100 and text.count(b"\n0.0,") == 100 and text.count(b"\n,") == 200


def test_rows_written_in_blocks_join_to_the_same_bytes(tmp_path, monkeypatch):
    monkeypatch.setattr(dio, "_CSV_BLOCK_ROWS", 7)
    rng = np.random.default_rng(3)
    frame = pd.DataFrame({"a": rng.normal(size=100), "b": rng.integers(0, 5, 100)})
    write_csv(frame, tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_bytes() == pandas_bytes(frame)
    assert read_csv(tmp_path / "t.csv")["a"].to_numpy().tobytes() == frame["a"].to_numpy().tobytes()


@pytest.mark.parametrize(
    "frame",
    [
        pd.DataFrame({"a": ["x,y", "z"], "b": [1, 2]}),  # the delimiter: quoted
        pd.DataFrame({"a": ['say "hi"', "z"], "b": [1, 2]}),  # the quote character: doubled
        pd.DataFrame({"a": ["two\nlines", "z"], "b": [1.0, 2.0]}),
        pd.DataFrame({"a, b": [1, 2], "c": [3, 4]}),  # a column name that needs quoting
        pd.DataFrame({"only": [1.0, np.nan, 2.0]}),  # one column: a lone empty field is quoted
        pd.DataFrame({"a": np.array([0.1, 1 / 3], dtype=np.float32), "b": [1, 2]}),
        pd.DataFrame({"a": pd.Categorical(["u", "v"]), "b": [1, 2]}),
        pd.DataFrame({"a": pd.to_datetime(["2026-01-01", "2026-12-24"]), "b": [1, 2]}),
        pd.DataFrame({"a": [1, "x"], "b": [1, 2]}, dtype=object),  # mixed objects
        pd.DataFrame({"a": pd.array([0.5, None], dtype="Float64"), "b": [1, 2]}),
        pd.DataFrame({0: [1, 2], 1: [3, 4]}),  # non-text column names
    ],
)
def test_tables_that_are_not_plain_are_written_by_pandas(tmp_path, frame):
    assert dio._csv_fields(frame) is None
    write_csv(frame, tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_bytes() == pandas_bytes(frame)


_text = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=6)


@settings(max_examples=60, deadline=None)
@given(
    floats=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=150),
    texts=st.lists(st.one_of(st.none(), _text), min_size=1, max_size=150),
    repeat=st.integers(1, 3),
)
def test_random_tables_match_pandas(tmp_path_factory, floats, texts, repeat):
    n = min(len(floats), len(texts))
    frame = pd.DataFrame({
        "x": np.array(floats[:n] * repeat, dtype=np.float64),
        "s": pd.Series(texts[:n] * repeat, dtype=object),
        "k": np.arange(n * repeat) % 3,
    })  # fmt: skip
    path = tmp_path_factory.mktemp("csv") / "t.csv"
    write_csv(frame, path)
    assert path.read_bytes() == pandas_bytes(frame)
