"""The table helpers that replaced per-row Python and pandas reindexing in ``tabulate``, checked
against the pandas formulations they replaced (kept here as the oracle)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dcgame.errors import DcgameError
from dcgame.experiment.tables import _direction_labels, baseline_rows


def _oracle_baseline(seed, scenario, r_s, J, diverged, baseline_r_s):
    """tabulate's baseline lookup before: a (seed, scenario) MultiIndex reindexed."""
    runs = pd.DataFrame({"seed": seed, "scenario": scenario, "r_s": r_s, "J_total": J, "diverged": diverged})
    keys = pd.MultiIndex.from_frame(runs[["seed", "scenario"]])
    base = runs[runs["r_s"] == baseline_r_s].set_index(["seed", "scenario"])
    return base["J_total"].reindex(keys).to_numpy(), base["diverged"].reindex(keys).to_numpy(dtype=bool)


@pytest.mark.parametrize("seed_value", range(6))
def test_baseline_rows_find_the_rows_the_multiindex_reindex_found(seed_value: int) -> None:
    """Rows in random order, some (seed, scenario) pairs without a baseline row: the J and the
    diverged flag taken at the found positions equal the old reindex, missing pairs included."""
    rng = np.random.default_rng(seed_value)
    seeds, scenarios, r_values = [7, 1018, 3, 2**40], ["fixed", "H200_beta1", "zz"], [0.25, 1.0, 4.0]
    grid = [(s, c, r) for s in seeds for c in scenarios for r in r_values]
    keep = rng.random(len(grid)) > 0.2  # drops some rows at random, and one baseline row always
    rows = [g for g, k in zip(grid, keep, strict=True) if k and g != (3, "zz", 0.25)]
    order = rng.permutation(len(rows))
    seed = np.array([rows[i][0] for i in order], dtype=np.int64)
    scenario = np.array([rows[i][1] for i in order], dtype=object)
    r_s = np.array([rows[i][2] for i in order])
    J = rng.random(len(rows)) * 100
    diverged = rng.random(len(rows)) < 0.3
    want_J, want_diverged = _oracle_baseline(seed, scenario, r_s, J, diverged, 0.25)
    base = baseline_rows(seed, scenario, r_s == 0.25)
    found = base >= 0
    assert not found.all() and found.any()
    np.testing.assert_array_equal(np.where(found, J[base], np.nan), want_J)
    np.testing.assert_array_equal(~found | diverged[base], want_diverged)
    assert np.all(seed[base[found]] == seed[found]) and np.all(scenario[base[found]] == scenario[found])


def test_baseline_rows_refuse_two_baselines_for_one_pair() -> None:
    seed = np.array([1, 1, 1])
    with pytest.raises(DcgameError, match="two baseline rows"):
        baseline_rows(seed, np.array(["a", "a", "a"], dtype=object), np.array([True, False, True]))


def test_direction_labels_are_the_formatted_pairs() -> None:
    rng = np.random.default_rng(1)
    before, after = rng.integers(0, 12, 500), rng.integers(0, 12, 500)
    got = _direction_labels(before, after)
    assert list(got) == [f"{a}->{b}" for a, b in zip(before, after, strict=True)]
    assert "11->0" in set(got) and "1->10" in set(got)  # two digits: no code collides
    assert list(_direction_labels(np.array([], dtype=np.int64), np.array([], dtype=np.int64))) == []
