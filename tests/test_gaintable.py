"""The optional gain table: its error bound, and that it leaves the paper's delays unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import chebyshev

from dcgame.controller import belief_gain, weight_matrices
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.gaintable import _chebyshev_sum, build_gain_table
from dcgame.model import paper_model
from dcgame.studies.paper import PAPER_R_S, part1_sweep, part2_sweep
from test_kernel import random_three_mode_model


def assert_close(actual, desired, **kwargs):
    np.testing.assert_allclose(actual, desired, **kwargs)


@pytest.fixture(scope="module")
def paper_table():
    model = paper_model()
    return model, build_gain_table(model, weight_matrices(np.array(PAPER_R_S), 1))


def test_clenshaw_matches_numpy_chebval():
    rng = np.random.default_rng(0)
    coeffs = rng.standard_normal((5, 9))
    t = rng.uniform(-1, 1, 5)
    expected = np.array([chebyshev.chebval(t[i], coeffs[i]) for i in range(5)])
    np.testing.assert_allclose(_chebyshev_sum(coeffs, t), expected, rtol=1e-13)


def test_table_error_bound_on_paper_model(paper_table):
    model, table = paper_table
    absolute, relative = table.max_gain_error(model)
    assert relative < 1e-10, relative
    # and independently at random beliefs, P as well as K
    rng = np.random.default_rng(1)
    pi0 = rng.uniform(0, 1, 300)
    for row, R in enumerate(table.R):
        K_exact, P_exact = belief_gain(
            np.stack([pi0, 1 - pi0], axis=1), model, np.broadcast_to(R, (300, 1, 1))
        )
        K_tab, P_tab = table.evaluate(pi0, row)
        assert np.max(np.abs(K_tab - K_exact)) <= 1e-10 * np.max(np.abs(K_exact))
        assert np.max(np.abs(P_tab - P_exact)) <= 1e-10 * np.max(np.abs(P_exact))


def test_coarse_table_has_a_measurably_larger_error(paper_table):
    model, fine = paper_table
    coarse = build_gain_table(model, fine.R, intervals=1, degree=3)
    assert coarse.max_gain_error(model)[1] > 1e3 * fine.max_gain_error(model)[1]


def test_table_leaves_paper_detection_delays_unchanged(paper_table):
    model, table = paper_table
    for sweep in (part1_sweep(), part2_sweep(4)):
        batch, _ = sweep.batch()
        exact = simulate(model, batch, backend="numba")
        approx = simulate(model, batch, backend="numba", gain_table=table)
        np.testing.assert_array_equal(approx.delays, exact.delays)
        np.testing.assert_allclose(approx.J_total, exact.J_total, rtol=1e-9)


def test_table_refuses_other_than_two_modes_and_missing_R(paper_table):
    with pytest.raises(DcgameError, match="two-mode"):
        build_gain_table(random_three_mode_model(0), np.eye(2)[None])
    model, table = paper_table
    batch, _ = part1_sweep().batch()
    small = build_gain_table(model, weight_matrices(np.array([0.25]), 1))
    with pytest.raises(DcgameError, match="not in the table"):
        simulate(model, batch, gain_table=small)


def test_gain_table_law_has_a_numpy_reference_equal_to_the_compiled_kernel(paper_table):
    """The GainTableLQR component's numpy reference (Clenshaw in numpy) and its compiled form."""
    model, table = paper_table
    batch, _ = part1_sweep().batch()
    reference = simulate(model, batch, gain_table=table, backend="numpy")
    compiled = simulate(model, batch, gain_table=table, backend="numba")
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(
            getattr(compiled, name), getattr(reference, name), rtol=1e-12, err_msg=name
        )
    np.testing.assert_array_equal(compiled.delays, reference.delays)


def test_reproduce_with_gain_table_reports_its_error_and_keeps_the_delays(tmp_path):
    from dcgame.cli import main
    from dcgame.io import read_csv

    assert main(["reproduce", "--out", str(tmp_path / "exact"), "--mc", "2", "--no-figures"]) == 0
    assert (
        main(["reproduce", "--out", str(tmp_path / "table"), "--mc", "2", "--no-figures", "--gain-table"])
        == 0
    )
    import json

    manifest = json.loads((tmp_path / "table" / "manifest.json").read_text())
    assert manifest["gain_table"]["intervals"] == 16 and manifest["gain_table"]["degree"] == 8
    assert 0 < manifest["gain_table"]["max_rel_gain_error"] < 1e-10
    assert json.loads((tmp_path / "exact" / "manifest.json").read_text())["gain_table"] is None
    for name in ("part1_delays.csv", "part2_runs.csv"):
        exact, table = read_csv(tmp_path / "exact" / name), read_csv(tmp_path / "table" / name)
        delay = "delay" if "delay" in exact else "aggregate_delay"
        assert exact[delay].equals(table[delay])
    exact, table = (
        read_csv(tmp_path / "exact" / "part2_runs.csv"),
        read_csv(tmp_path / "table" / "part2_runs.csv"),
    )
    np.testing.assert_allclose(table["J_total"], exact["J_total"], rtol=1e-9)
