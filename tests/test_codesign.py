"""The co-design study on a tiny grid: definitions of the designs hold on its own tables."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame import DcgameError, paper_model
from dcgame.policies import EntropyBeta, WeakEvidenceBeta
from dcgame.theory.codesign import CodesignConfig, paired_ratio_ci, run_codesign


@pytest.fixture(scope="module")
def result():
    config = CodesignConfig(
        model=paper_model(),
        betas=(1.0, 4.0),
        r_s=(0.25, 1.0, 4.0),
        seeds=(1018, 1019, 1020),
        horizon=100,
        H=40,
        policies=(WeakEvidenceBeta(window=5), EntropyBeta()),
        n_boot=200,
    )
    return config, run_codesign(config)


def cell(result, detector, r_s, column="J_total"):
    runs = result.runs
    g = runs[(runs["detector"] == detector) & (runs["r_s"] == r_s) & (runs["schedule"] == "periodic")]
    return g.sort_values("seed")[column].to_numpy()


def test_tables_cover_the_grid(result):
    config, res = result
    n_seeds = len(config.seeds)
    # fixed mode (beta 1) + switching per beta + one switching batch per policy
    assert len(res.runs) == n_seeds * len(config.r_s) * (1 + len(config.betas) + len(config.policies))
    assert set(res.designs["design"]) >= {
        "modular",
        "codesigned",
        "stackelberg_controller_leads",
        "stackelberg_detector_leads",
    }


def test_codesigned_is_the_grid_optimum_and_price_of_modularity(result):
    config, res = result
    means = {(b, r): cell(res, f"beta={b:g}", r).mean() for b in config.betas for r in config.r_s}
    d = res.designs.set_index("design")
    best = min(means, key=means.get)
    assert (d.loc["codesigned", "beta"], d.loc["codesigned", "r_s"]) == best
    fixed = res.runs[res.runs["schedule"] == "fixed"].groupby("r_s")["J_total"].mean()
    assert d.loc["modular", "r_s"] == fixed.idxmin() and d.loc["modular", "beta"] == 1.0
    pom = d.loc["modular", "ratio_to_codesigned"]
    assert pom == pytest.approx(means[(1.0, fixed.idxmin())] / means[best])
    assert pom >= 1.0
    assert d.loc["modular", "ratio_ci_low"] <= pom <= d.loc["modular", "ratio_ci_high"]


def test_stackelberg_and_nash_definitions(result):
    config, res = result
    J = {(b, r): cell(res, f"beta={b:g}", r).mean() for b in config.betas for r in config.r_s}
    E = {(b, r): cell(res, f"beta={b:g}", r, "E_pi").mean() for b in config.betas for r in config.r_s}
    beta_star = {r: min(config.betas, key=lambda b: E[(b, r)]) for r in config.r_s}
    r_star = {b: min(config.r_s, key=lambda r: J[(b, r)]) for b in config.betas}
    d = res.designs.set_index("design")
    r_lead = min(config.r_s, key=lambda r: J[(beta_star[r], r)])
    assert (d.loc["stackelberg_controller_leads", "r_s"], d.loc["stackelberg_controller_leads", "beta"]) == (
        r_lead,
        beta_star[r_lead],
    )
    b_lead = min(config.betas, key=lambda b: E[(b, r_star[b])])
    assert (d.loc["stackelberg_detector_leads", "beta"], d.loc["stackelberg_detector_leads", "r_s"]) == (
        b_lead,
        r_star[b_lead],
    )
    nash = {(b, r) for b, r in r_star.items() if beta_star[r] == b}
    found = {(row.beta, row.r_s) for row in res.designs.itertuples() if row.design.startswith("nash")}
    assert found == nash


def test_ranking_orders_by_cost(result):
    _, res = result
    for _, g in res.ranking.groupby("r_s"):
        assert g["J_mean"].is_monotonic_increasing
        assert g["rank_cost"].iloc[0] == 1


def test_paired_ratio_ci_of_identical_samples_is_one():
    a = np.array([1.0, 2.0, 5.0])
    point, lo, hi = paired_ratio_ci(
        a, a, statistic="median", n_boot=200, rng=np.random.default_rng(0), level=0.9
    )
    assert point == lo == hi == 1.0


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"betas": (2.0, 4.0)}, "betas: must contain 1"),
        ({"seeds": (1,)}, "seeds: expected at least two seeds"),
        ({"horizon": 30, "H": 40}, "horizon: expected an integer > H = 40"),
        ({"statistic": "mode"}, "statistic: expected 'mean' or 'median'"),
        ({"r_s": (1.0, 2.0)}, "baseline_r_s: 0.25 is not in r_s"),
    ],
)
def test_bad_configuration(kwargs, message):
    with pytest.raises(DcgameError, match=message):
        CodesignConfig(**kwargs)
