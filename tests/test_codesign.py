"""The co-design study on a tiny grid: the paper's objectives in closed loop, the designs'
definitions on its own tables, best responses against brute force, re-chosen bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame import DcgameError, SwitchedLinearModel, paper_model
from dcgame.detector import DetectorConfig
from dcgame.engine import simulate
from dcgame.policies import EntropyBeta, WeakEvidenceBeta
from dcgame.schedules import PeriodicSchedule, SwitchTimesSchedule
from dcgame.studies.sweep import Scenario, Sweep
from dcgame.theory.bestresponse import closed_loop_objectives, refine_best_response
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
    g = runs[(runs["detector"] == detector) & (runs["r_s"] == r_s) & (runs["regime"] == "switching")]
    return g.sort_values("seed")[column].to_numpy()


def test_tables_cover_the_grid(result):
    config, res = result
    n_seeds = len(config.seeds)
    assert len(res.runs) == n_seeds * len(config.r_s) * (1 + len(config.betas) + len(config.policies))
    assert set(res.designs["design"]) >= {
        "modular",
        "codesigned",
        "stackelberg_controller_leads",
        "stackelberg_detector_leads",
    }


def test_objectives_match_a_plain_per_step_loop(oracle):
    """J_C = Σ xᵀQx + uᵀR_obj u and J_total from the engine equal those of the per-step oracle."""
    model, det = paper_model(), DetectorConfig()
    schedule = PeriodicSchedule(40)
    batch, _ = Sweep(model, (Scenario("s", schedule, 4.0),), (0.5,), (1018,), 120, 0.5, det).batch()
    res = simulate(model, batch, detector=det, traces=True)
    R_obj = 0.7 * np.eye(1)
    obj = closed_loop_objectives(model, batch, res, detector=det, beta_objective=1.0, R_objective=R_obj)
    ref = oracle.simulate_one(model, schedule.modes(120), 0.5, 4.0, 1018)
    x, u, modes = ref["states"], ref["inputs"], schedule.modes(120)
    J_C = sum(x[k] @ model.Q[modes[k]] @ x[k] + u[k] @ R_obj @ u[k] for k in range(120))
    assert obj["J_C"].iloc[0] == pytest.approx(J_C, rel=1e-8)
    assert obj["J_total_trace"].iloc[0] == pytest.approx(ref["J_total"], rel=1e-8)
    # J_D with the objective's β: KL(π_k‖π*_k) ≥ 0, clearly positive when β_run = 4 ≠ β_obj = 1.
    assert obj["J_D"].iloc[0] > 1.0


def test_codesigned_is_the_grid_optimum_and_price_of_modularity(result):
    config, res = result
    means = {(b, r): cell(res, f"beta={b:g}", r).mean() for b in config.betas for r in config.r_s}
    d = res.designs.set_index("design")
    best = min(means, key=means.get)
    assert (d.loc["codesigned", "beta"], d.loc["codesigned", "r_s"]) == best
    fixed = res.runs[res.runs["regime"] == "fixed"].groupby("r_s")["J_C"].mean()
    assert d.loc["modular", "r_s"] == fixed.idxmin() and d.loc["modular", "beta"] == 1.0
    pom = d.loc["modular", "ratio_to_codesigned"]
    assert pom == pytest.approx(means[(1.0, fixed.idxmin())] / means[best])
    assert pom >= 1.0


def test_bootstrap_intervals_never_cross_an_impossible_value(result):
    """Designs re-chosen in each resample: a grid design can never beat the grid optimum."""
    _, res = result
    grid = res.designs[~res.designs["design"].str.startswith("adaptive")]
    assert grid["reselected"].all()
    assert np.all(grid["ratio_ci_low"] >= 1.0 - 1e-12)
    assert np.all(grid["ratio_ci_high"] >= grid["ratio_ci_low"])
    co = res.designs.set_index("design").loc["codesigned"]
    assert co["ratio_ci_low"] == co["ratio_ci_high"] == 1.0


def test_stackelberg_and_nash_definitions_on_the_paper_objectives(result):
    config, res = result
    JC = {(b, r): cell(res, f"beta={b:g}", r, "J_C").mean() for b in config.betas for r in config.r_s}
    JD = {(b, r): cell(res, f"beta={b:g}", r, "J_D").mean() for b in config.betas for r in config.r_s}
    beta_star = {r: min(config.betas, key=lambda b: JD[(b, r)]) for r in config.r_s}
    r_star = {b: min(config.r_s, key=lambda r: JC[(b, r)]) for b in config.betas}
    d = res.designs.set_index("design")
    r_lead = min(config.r_s, key=lambda r: JC[(beta_star[r], r)])
    assert (d.loc["stackelberg_controller_leads", "r_s"], d.loc["stackelberg_controller_leads", "beta"]) == (
        r_lead,
        beta_star[r_lead],
    )
    b_lead = min(config.betas, key=lambda b: JD[(b, r_star[b])])
    assert (d.loc["stackelberg_detector_leads", "beta"], d.loc["stackelberg_detector_leads", "r_s"]) == (
        b_lead,
        r_star[b_lead],
    )
    nash = {(b, r) for b, r in r_star.items() if beta_star[r] == b}
    found = {(row.beta, row.r_s) for row in res.designs.itertuples() if row.design.startswith("nash")}
    assert found == nash
    # The Bayesian objective's best response is the Bayes detector (J_D = Σ KL ≥ 0, ≈ 0 at β = 1).
    assert set(beta_star.values()) == {1.0}
    br = res.best_responses
    flagged = br[br["at_edge"]]
    assert not flagged["response"].str.startswith("detector").any()
    edge_r = [b for b, r in r_star.items() if r in (min(config.r_s), max(config.r_s))]
    assert sorted(flagged.loc[flagged["response"].str.startswith("controller"), "given"]) == sorted(edge_r)
    if edge_r:
        assert any("grid-edge optimum" in n for n in res.notes)


def _closed_loop_cost(model, det, schedule, seeds, horizon, *, r_s, beta, R_obj, which):
    batch, _ = Sweep(model, (Scenario("s", schedule, beta),), (r_s,), seeds, horizon, r_s, det).batch()
    res = simulate(model, batch, detector=det, traces=True)
    obj = closed_loop_objectives(model, batch, res, detector=det, beta_objective=1.0, R_objective=R_obj)
    return float(obj[which].mean())


def test_controller_best_response_agrees_with_brute_force_over_a_fine_grid():
    """The zooming search (11 points, 2 zooms) finds the minimum of an 81-point brute force."""
    model, det = paper_model(), DetectorConfig()
    schedule, seeds, T, R_obj = PeriodicSchedule(60), (1018, 1019), 180, np.eye(1)

    def cost(r):
        return _closed_loop_cost(model, det, schedule, seeds, T, r_s=r, beta=1.0, R_obj=R_obj, which="J_C")

    grid = np.geomspace(0.05, 20.0, 81)
    values = np.array([cost(r) for r in grid])
    best, best_cost, n_eval, at_bound = refine_best_response(cost, 0.05, 20.0, points=11, levels=2)
    assert n_eval < 40 and not at_bound
    assert best_cost <= values.min() * (1 + 2e-3)
    k = int(np.argmin(values))
    assert grid[max(k - 2, 0)] <= best <= grid[min(k + 2, len(grid) - 1)]
    assert cost(best) == best_cost  # common random numbers: the cost is a deterministic function


def test_detector_best_response_on_its_own_objective_is_beta_objective():
    model, det = paper_model(), DetectorConfig()
    schedule, seeds, T, R_obj = PeriodicSchedule(60), (1018,), 180, np.eye(1)

    def cost(b):
        return _closed_loop_cost(model, det, schedule, seeds, T, r_s=1.0, beta=b, R_obj=R_obj, which="J_D")

    grid = np.geomspace(0.25, 8.0, 21)
    values = np.array([cost(b) for b in grid])
    assert grid[int(np.argmin(values))] == pytest.approx(1.0)
    best, best_cost, _, at_bound = refine_best_response(cost, 0.25, 8.0, points=11, levels=2)
    assert best == pytest.approx(1.0, rel=1e-9) and not at_bound
    assert best_cost <= values.min() + 1e-9


def test_paired_ratio_ci_of_identical_samples_is_one():
    a = np.array([1.0, 2.0, 5.0])
    point, lo, hi = paired_ratio_ci(
        a, a, statistic="median", n_boot=200, rng=np.random.default_rng(0), level=0.9
    )
    assert point == lo == hi == 1.0


def test_a_three_mode_plant_needs_a_schedule_that_visits_every_mode():
    A = np.array([[[a, 0.1], [0.0, 0.9]] for a in (0.9, 0.95, 1.02)])
    model = SwitchedLinearModel(
        A=A,
        B=np.tile([[0.0], [1.0]], (3, 1, 1)),
        C=np.tile(np.eye(2), (3, 1, 1)),
        W=0.01 * np.eye(2),
        V=0.01 * np.eye(2),
        likelihood_cov=np.tile(0.05 * np.eye(2), (3, 1, 1)),
        Q=np.tile(np.eye(2), (3, 1, 1)),
        x0=[1.0, 0.0],
    )
    with pytest.raises(DcgameError, match=r"schedule: never visits mode\(s\) 2 of the 3-mode plant"):
        CodesignConfig(model=model, seeds=(1, 2), horizon=120, H=40)
    config = CodesignConfig(
        model=model,
        betas=(1.0, 4.0),
        r_s=(0.25, 1.0),
        baseline_r_s=0.25,
        seeds=(1, 2),
        horizon=120,
        schedule=SwitchTimesSchedule((40, 80), (1, 2), initial=0),
        policies=(),
        n_boot=100,
    )
    res = run_codesign(config)
    assert {"modular", "codesigned"} <= set(res.designs["design"])


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"betas": (2.0, 4.0)}, "betas: must contain 1"),
        ({"seeds": (1,)}, "seeds: expected at least two seeds"),
        ({"horizon": 30, "H": 40}, "horizon: expected an integer > H = 40"),
        ({"statistic": "mode"}, "statistic: expected 'mean' or 'median'"),
        ({"r_s": (1.0, 2.0)}, "baseline_r_s: 0.25 is not in r_s"),
        ({"r_objective": -1.0}, "r_objective: expected a value > 0"),
    ],
)
def test_bad_configuration(kwargs, message):
    with pytest.raises(DcgameError, match=message):
        CodesignConfig(**kwargs)


def test_bootstrap_shares_and_paired_intervals_against_a_plain_recomputation(result):
    """Re-draw the bootstrap's resamples with its Generator and recount r*(β) and Nash points by hand."""
    config, res = result
    runs = res.runs
    seeds = list(config.seeds)
    rng = np.random.default_rng(config.boot_seed)
    idx = rng.integers(0, len(seeds), size=(config.n_boot, len(seeds)))  # the first draw, as in the study
    sw = runs[(runs["regime"] == "switching") & runs["detector"].str.startswith("beta=")]
    cube = {
        v: np.array([[sw[(sw["beta"] == b) & (sw["r_s"] == r)].sort_values("seed")[v].to_numpy()
                      for r in config.r_s] for b in config.betas])
        for v in ("J_C", "J_D")
    }  # fmt: skip
    count_r = np.zeros((len(config.betas), len(config.r_s)))
    count_nash = np.zeros_like(count_r)
    for sample in idx:
        JC = cube["J_C"][:, :, sample].mean(axis=-1)
        JD = cube["J_D"][:, :, sample].mean(axis=-1)
        r_star = JC.argmin(axis=1)
        beta_star = JD.argmin(axis=0)
        for b, r in enumerate(r_star):
            count_r[b, r] += 1
            count_nash[b, r] += beta_star[r] == b
    shares = res.nash_shares.set_index(["beta", "r_s"])
    for b, beta in enumerate(config.betas):
        for r, rs in enumerate(config.r_s):
            assert shares.loc[(beta, rs), "r_star_share"] == count_r[b, r] / config.n_boot
            assert shares.loc[(beta, rs), "nash_share"] == count_nash[b, r] / config.n_boot
    br = res.best_responses[res.best_responses["response"] == "controller r*(beta) on J_C"]
    for row in br.itertuples():
        assert row.boot_share == shares.loc[(row.given, row.best), "r_star_share"]
    for row in res.designs[res.designs["design"].str.startswith("nash")].itertuples():
        assert row.point_share == shares.loc[(row.beta, row.r_s), "nash_share"]
        assert row.identified == (row.point_share > config.identification_share)
    # Paired intervals: the t interval of the per-seed differences to the co-designed cell.
    from scipy.stats import t as student_t

    co = res.designs.set_index("design").loc["codesigned"]
    ref = cell(res, co["detector"], co["r_s"])
    c = res.cells[(res.cells["detector"] == "beta=4") & (res.cells["r_s"] == 1.0)].iloc[0]
    d = cell(res, "beta=4", 1.0) - ref
    half = student_t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size)
    assert c["J_diff_mean"] == pytest.approx(d.mean(), rel=1e-12)
    assert c["J_diff_ci_high"] - c["J_diff_mean"] == pytest.approx(half, rel=1e-9)
    same = res.cells[(res.cells["detector"] == co["detector"]) & (res.cells["r_s"] == co["r_s"])]
    same = same[same["schedule"] == "switching"].iloc[0]
    assert same["J_diff_mean"] == 0 and same["J_diff_ci_low"] == same["J_diff_ci_high"] == 0


def test_an_unidentified_nash_point_is_flagged():
    import pandas as pd

    from dcgame.theory.codesign import identification_notes

    designs = pd.DataFrame({"design": ["nash"], "beta": [1.0], "r_s": [4.0], "point_share": [0.26]})
    nash = pd.DataFrame(
        {"beta": [1.0] * 4, "r_s": [0.25, 2.0, 4.0, 8.0], "nash_share": [0.19, 0.19, 0.26, 0.22]}
    )
    resp = pd.DataFrame(
        {"response": ["controller r*(beta) on J_C"] * 4, "given": [1.0] * 4, "best": [0.25, 2.0, 4.0, 8.0],
         "share": [0.19, 0.19, 0.26, 0.22]}
    )  # fmt: skip
    config = CodesignConfig(betas=(1.0, 4.0), r_s=(0.25, 1.0), seeds=(1, 2), horizon=100, H=40, n_boot=100)
    (note,) = identification_notes(designs, nash, resp, config)
    assert note.startswith("nash (beta=1, r_s=4) is not identified: it is the pure Nash point in 26 %")
    assert "threshold 50 %" in note and "r*(beta=1) is 4 in 26 %, 8 in 22 %, 0.25 in 19 %, 2 in 19 %" in note
    assert identification_notes(designs.assign(point_share=0.6), nash, resp, config) == []
    with pytest.raises(DcgameError, match="identification_share"):
        CodesignConfig(identification_share=1.0)


def test_cells_pool_the_detected_switches_and_count_false_alarms_per_1000_steps():
    import pandas as pd

    from dcgame.theory.codesign import cell_table

    runs = pd.DataFrame({
        "detector": ["beta=1"] * 3, "regime": ["switching"] * 3, "beta": [1.0] * 3, "r_s": [1.0] * 3,
        "J_total": [10.0, 12.0, np.nan], "E_pi": [1.0] * 3, "J_C": [1.0] * 3, "J_D": [1.0] * 3,
        "aggregate_delay": [7.0, np.nan, np.nan], "failed_switches": [0, 1, 0], "preheld_switches": [0, 0, 0],
        "n_switches": [2, 2, 2], "n_false_alarms": [1, 3, 50],
        "_detected_delays": [np.array([3.0, 4.0]), np.array([9.0]), np.array([100.0])],
    })  # fmt: skip
    cell = cell_table(runs, 0.95, horizon=100).iloc[0]
    # the third run diverged (J_total NaN): its switches and alarms are left out
    np.testing.assert_array_equal(
        cell[["switch_delay_q25", "switch_delay_median", "switch_delay_q75"]].to_numpy(dtype=float),
        np.percentile([3.0, 4.0, 9.0], [25, 50, 75]),
    )
    assert cell["false_alarms_per_1000"] == 1000.0 * 4 / 200
    assert (cell["switches"], cell["missed_share"], cell["delay_failures"]) == (4, 0.25, 1)
