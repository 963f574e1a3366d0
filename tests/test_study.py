"""The Study object: the paper study reproduced from its study file, a three-mode study end to
end, python-control interop, divergence, and a long horizon."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame.engine import simulate
from dcgame.experiment.api import Study, summarise_runs
from dcgame.experiment.presets import part1_sweep, part2_sweep
from dcgame.experiment.runner import _batch as engine_batch
from dcgame.experiment.runner import run_sweep
from dcgame.experiment.tables import part1_tables, part2_tables
from dcgame.experiment.toml import load_study_file
from dcgame.model import paper_model

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def paper_study(n_seeds: int) -> Study:
    data = load_study_file(EXAMPLES / "paper.toml")
    data["parts"][1]["seeds"] = {"start": 1018, "count": n_seeds}
    return Study.from_dict(data)


def test_paper_study_file_equals_the_paper_presets() -> None:
    result = paper_study(2).run()
    costs, delays = part1_tables(run_sweep(part1_sweep()))
    runs, summary = part2_tables(run_sweep(part2_sweep(2)), 600)
    assert list(result) == ["part1_costs", "part1_delays", "part2_runs", "part2_summary"]
    for name, reference in (("part1_costs", costs), ("part1_delays", delays), ("part2_runs", runs),
                            ("part2_summary", summary)):  # fmt: skip
        pd.testing.assert_frame_equal(result[name], reference, check_exact=True)


def motor(n_seeds: int = 2, horizon: int = 400) -> dict:
    data = load_study_file(EXAMPLES / "motor.toml")
    data["seeds"] = {"start": 1, "count": n_seeds}
    data["horizon"] = horizon
    return data


def test_three_mode_study_end_to_end() -> None:
    study = Study.from_dict(motor())
    assert study.model.n_modes == 3
    result = study.run()
    runs, summary, delays = result["study_runs"], result["study_summary"], result["study_delays"]
    n_scen, n_r, n_seed = len(study.config.scenarios), len(study.config.r_s), 2
    assert len(runs) == n_scen * n_r * n_seed and len(summary) == n_scen * n_r
    base = runs[runs["r_s"] == study.config.baseline_r_s]["relative_cost_pct"]
    np.testing.assert_allclose(base, 100.0, rtol=1e-14)
    # Periodic cycle N F N S: switches at 200 (0->1) and 400 is past T = 400; only one switch.
    periodic = delays[delays["scenario"] == "H200_beta1"]
    assert set(periodic["switch_time"]) == {200} and set(periodic["direction"]) == {"0->1"}
    # The Markov chain is redrawn per noise seed: its switch times differ between the seeds.
    markov = delays[delays["scenario"] == "markov_beta1"]
    times = [tuple(g["switch_time"].drop_duplicates()) for _, g in markov.groupby("seed")]
    assert len(times) == 2 and times[0] != times[1]
    assert set(markov["direction"]) <= {"0->1", "0->2", "1->0", "2->0"}  # the chain's allowed moves
    # The IMM-style detector sees the same data but predicts the belief: different outcomes.
    plain = runs[runs["scenario"] == "markov_beta1"]["E_pi"].to_numpy()
    imm = runs[runs["scenario"] == "markov_imm_beta1"]["E_pi"].to_numpy()
    assert np.all(np.isfinite(plain)) and not np.allclose(plain, imm)
    assert (summary["n_diverged"] == 0).all()


def test_scenarios_with_other_detectors_equal_their_own_runs() -> None:
    # Grouping scenarios by detector and re-ordering the rows must not change any number.
    data = motor(n_seeds=2, horizon=150)
    full = Study.from_dict(data).run()["study_runs"]
    for scenario in ("markov_imm_beta4", "H200_beta8"):
        alone = dict(data, parts=[{"scenarios": [scenario]}])
        runs = Study.from_dict(alone).run()["study_runs"]
        subset = full[full["scenario"] == scenario].reset_index(drop=True)
        pd.testing.assert_frame_equal(subset, runs, check_exact=True)
    names = [s.name for s in Study.from_dict(data).config.scenarios]
    order = full[["seed", "scenario"]].drop_duplicates()
    assert list(order["seed"]) == [1] * len(names) + [2] * len(names)  # seed-major
    assert list(order["scenario"]) == names * 2  # then the study's scenario order


def test_plant_from_python_control_state_space_objects() -> None:
    control = pytest.importorskip("control")
    model = paper_model()
    systems = [control.ss(model.A[i], model.B[i], model.C[i], np.zeros((2, 1)), 1.0) for i in range(2)]
    rest = load_study_file(EXAMPLES / "paper.toml")
    del rest["plant"]
    rest["parts"] = [{"name": "p", "scenarios": ["H200_beta4"], "seeds": [3]}]
    rest["horizon"] = 120
    study = Study.from_state_space(systems, rest, W=model.W, V=model.V, likelihood_cov=model.likelihood_cov,
                                   Q=model.Q, x0=model.x0, mode_names=model.mode_names)  # fmt: skip
    with_file = dict(load_study_file(EXAMPLES / "paper.toml"), parts=rest["parts"], horizon=120)
    pd.testing.assert_frame_equal(study.run()["p_costs"], Study.from_dict(with_file).run()["p_costs"])


def test_base_weight_R0_scales_with_r_s() -> None:
    # R = r_s·R0: (R0 = 2, r_s = 1) and (R0 = 1, r_s = 2) are the same controller.
    data = load_study_file(EXAMPLES / "paper.toml")
    data.update(horizon=100, parts=[{"name": "p", "scenarios": ["H200_beta1"], "seeds": [5]}])
    a = Study.from_dict(dict(data, controller={"R": 2.0})).run()["p_costs"]
    b = Study.from_dict(dict(data, controller={"r_s": 2.0})).run()["p_costs"]
    np.testing.assert_allclose(a["J_total"], b["J_total"], rtol=1e-12)


def unstable_study(bound: float = 1e8) -> dict:
    """Mode 1 (A = 3, B = 0.01) needs a large gain; with β tiny and the belief held on mode 0
    (A = 1.1, B = 1) the controller keeps applying mode 0's small gain, so x_k grows like 3^k."""
    return {
        "horizon": 80,
        "divergence_bound": bound,
        "plant": {"W": 0.01, "V": 0.01, "likelihood_cov": 0.1, "Q": 1.0, "x0": [1.0],
                  "modes": [{"A": [[1.1]], "B": [[1.0]], "C": [[1.0]]},
                            {"A": [[3.0]], "B": [[0.01]], "C": [[1.0]]}]},
        "detector": {"initial_weight": 0.999},
        "controller": {"r_s": [1.0, 4.0]},
        "schedules": [{"name": "calm", "kind": "fixed", "mode": 0},
                      {"name": "wild", "kind": "fixed", "mode": 1}],
        "scenarios": [{"schedule": "calm", "beta": 1e-30},  # belief starts (and stays) on mode 0 in both
                      {"schedule": "wild", "beta": 1e-30, "detector": {"initial_weight": 1e-3}}],
        "seeds": [1, 2, 3],
    }  # fmt: skip


def test_divergence_is_marked_at_its_step_and_counted() -> None:
    study = Study.from_dict(unstable_study())
    result = study.run()
    runs, summary = result["study_runs"], result["study_summary"]
    wild = runs[runs["scenario"] == "wild_beta1e-30"]
    calm = runs[runs["scenario"] == "calm_beta1e-30"]
    assert wild["diverged_at"].notna().all() and calm["diverged_at"].isna().all()
    assert wild["J_total"].isna().all() and np.isfinite(calm["J_total"]).all()
    row = summary[summary["scenario"] == "wild_beta1e-30"]
    assert (row["n_diverged"] == 3).all() and row["cost_median"].isna().all()
    assert (row["delay_failures"] == 0).all()  # a diverged run is not counted as a failed detection
    assert result.n_diverged == 6
    # The step: re-simulate the same batch with no bound and find where ||x_k|| first exceeds 1e8.
    part = study.config.parts[0]
    cfg = study.config
    batch, labels = engine_batch(cfg.sweep(part), list(cfg.scenarios))
    # With the wild scenario's detector settings, only the wild rows are compared below.
    free = simulate(
        cfg.model, batch, detector=cfg.scenarios[1].detector, traces=True, divergence_bound=np.inf
    )
    norms = np.linalg.norm(free.traces["state"], axis=2)
    first = np.array([np.flatnonzero(r > 1e8)[0] if np.any(r > 1e8) else -1 for r in norms])
    keep = labels["scenario"].str.startswith("wild").to_numpy()
    expected = labels[keep].assign(k=first[keep]).set_index(["seed", "scenario", "r_s"])["k"]
    got = wild.set_index(["seed", "scenario", "r_s"])["diverged_at"].astype(int)
    assert (expected > 0).all()
    pd.testing.assert_series_equal(got.sort_index(), expected.sort_index(), check_names=False)


def test_divergence_bound_is_configurable() -> None:
    loose = Study.from_dict(unstable_study(bound=1e300)).run()["study_runs"]
    tight = Study.from_dict(unstable_study(bound=1e3)).run()["study_runs"]
    wild = loose["scenario"] == "wild_beta1e-30"
    assert loose[wild]["diverged_at"].isna().all()  # 3^80 ~ 1e38 stays below 1e300
    assert (tight[wild]["diverged_at"] < Study.from_dict(unstable_study()).run()["study_runs"][wild]
            ["diverged_at"]).all()  # fmt: skip


def test_summary_never_folds_divergence_into_a_median() -> None:
    runs = pd.DataFrame({
        "seed": [1, 2, 3, 4, 5], "scenario": ["s"] * 5, "r_s": [1.0] * 5,
        "relative_cost_pct": [90.0, 110.0, np.nan, 130.0, np.nan],
        "aggregate_delay": [3.0, np.nan, np.nan, 5.0, 7.0],
        "diverged_at": pd.array([None, None, 12, None, None], dtype="Int64"),
    })  # fmt: skip
    (row,) = summarise_runs(runs, baseline_r_s=0.25).to_dict("records")
    assert row["n_seeds"] == 5 and row["n_diverged"] == 1
    assert row["cost_median"] == 110.0  # median of the three finite costs, by hand
    assert row["cost_q25"] == 100.0 and row["cost_q75"] == 120.0
    assert row["delay_median"] == 5.0 and row["delay_failures"] == 1  # seed 2 failed; seed 3 diverged
    no_divergence = runs.assign(diverged_at=pd.array([None] * 5, dtype="Int64"),
                                relative_cost_pct=[90.0, 110.0, 95.0, 130.0, 80.0])  # fmt: skip
    (row,) = summarise_runs(no_divergence, baseline_r_s=0.25).to_dict("records")
    assert row["n_diverged"] == 0 and row["delay_failures"] == 2
    assert row["cost_median"] == 95.0 and row["delay_median"] == 5.0  # by hand
    # the bootstrap interval of the median lies within the range of the finite costs
    assert 80.0 <= row["cost_median_ci_low"] <= 95.0 <= row["cost_median_ci_high"] <= 130.0


def test_long_horizon_beta8_keeps_the_belief_finite() -> None:
    """T = 100,000 with β = 8: the log-space belief neither overflows nor underflows."""
    data = load_study_file(EXAMPLES / "paper.toml")
    data.update(horizon=100_000, parts=[{"name": "long", "scenarios": ["H200_beta8"], "seeds": [1]}],
                controller={"r_s": [0.25]})  # fmt: skip
    study = Study.from_dict(data)
    started = time.perf_counter()
    with np.errstate(over="raise", invalid="raise"):
        result = study.run()
    elapsed = time.perf_counter() - started
    print(f"long horizon: T=100000, 1 trajectory, {elapsed:.1f} s")
    (row,) = result["long_costs"].to_dict("records")
    assert np.isfinite(row["J_total"]) and np.isfinite(row["E_pi"]) and np.isfinite(row["E_K"])
    delays = result["long_delays"]
    assert len(delays) == 100_000 // 200 - 1
    # E_π is a sum of per-step errors in [0, 1]; the detector tracks the mode most of the time.
    assert 0 <= row["E_pi"] < 0.2 * 100_000
    assert delays["failed"].mean() < 0.5


def test_reversal_counts_leave_out_the_study_baseline_not_the_paper_one() -> None:
    """At baseline_r_s ≠ 0.25 the summary has no reversal count at the study's baseline (NA) and
    a count at r_s = 0.25 equal to a per-seed count done here from the runs table (issue 14's
    known bug: the summary was given the paper's 0.25, so the baseline row said 0 reversals)."""
    data = load_study_file(EXAMPLES / "paper.toml")
    data["horizon"] = 400
    data["controller"].update(r_s=[0.25, 1.0, 4.0], baseline_r_s=1.0)
    data["scenarios"] = [s for s in data["scenarios"] if s["schedule"] in ("fixed", "H200")]
    data["scenarios"][1]["beta"] = 1
    data["parts"] = [{"name": "mc", "seeds": {"start": 1018, "count": 6}, "tables": ["runs", "summary"]}]
    result = Study.from_dict(data).run()
    runs, summary = result["mc_runs"], result["mc_summary"]
    switching = summary[summary["scenario"] == "H200_beta1"].set_index("r_s")
    assert switching.loc[1.0, "reversal_seeds"] is pd.NA
    assert np.isnan(switching.loc[1.0, "reversal_share"])
    cost = runs.pivot_table(index=["seed", "r_s"], columns="scenario", values="relative_cost_pct")
    for r_s in (0.25, 4.0):
        at = cost.xs(r_s, level="r_s")
        by_hand = int(((at["fixed_beta1"] >= 100.0) & (at["H200_beta1"] < 100.0)).sum())
        assert switching.loc[r_s, "reversal_seeds"] == by_hand
        assert switching.loc[r_s, "reversal_share"] == by_hand / 6
    assert summary.loc[summary["scenario"] == "fixed_beta1", "reversal_seeds"].isna().all()


def weak_baseline_study() -> dict:
    """The baseline r_s = 1e4 diverges in the 'wild' scenario, r_s = 0.01 does not: the belief is
    held on mode 0 (A = 2.5) while mode 1 (A = 3.2) runs, and mode 0's LQR gain K(r) falls from
    2.5 (r → 0, closed loop 3.2 − 2.5 = 0.7) to 2.1 (r → ∞, 3.2 − 2.1 = 1.1 > 1)."""
    return {
        "horizon": 100,
        "divergence_bound": 1e3,
        "plant": {"W": 0.01, "V": 0.01, "likelihood_cov": 0.1, "Q": 1.0, "x0": [1.0],
                  "modes": [{"A": [[2.5]], "B": [[1.0]], "C": [[1.0]]},
                            {"A": [[3.2]], "B": [[1.0]], "C": [[1.0]]}]},
        "detector": {"initial_weight": 0.999},
        "controller": {"r_s": [0.01, 1e4], "baseline_r_s": 1e4},
        "schedules": [{"name": "calm", "kind": "fixed", "mode": 0},
                      {"name": "wild", "kind": "fixed", "mode": 1}],
        "scenarios": [{"schedule": "calm", "beta": 1e-30},
                      {"schedule": "wild", "beta": 1e-30, "detector": {"initial_weight": 1e-3}}],
        "seeds": [1, 2, 3],
    }  # fmt: skip


def test_a_diverged_baseline_is_flagged_in_the_runs_and_counted_in_the_summary() -> None:
    result = Study.from_dict(weak_baseline_study()).run()
    runs, summary = result["study_runs"], result["study_summary"]
    wild = runs[runs["scenario"] == "wild_beta1e-30"].set_index(["seed", "r_s"])
    calm = runs[runs["scenario"] == "calm_beta1e-30"]
    # the baseline runs diverged, the r_s = 0.01 runs did not and have a finite cost ...
    assert wild.xs(1e4, level="r_s")["diverged_at"].notna().all()
    kept = wild.xs(0.01, level="r_s")
    assert kept["diverged_at"].isna().all() and np.isfinite(kept["J_total"]).all()
    # ... but no relative cost: flagged, never 100·J/NaN passed off as a number
    assert wild["baseline_diverged"].all() and wild["relative_cost_pct"].isna().all()
    assert not calm["baseline_diverged"].any() and np.isfinite(calm["relative_cost_pct"]).all()
    row = summary.set_index(["scenario", "r_s"])
    lost = row.loc[("wild_beta1e-30", 0.01)]
    assert lost["n_diverged"] == 0 and lost["n_baseline_diverged"] == 3
    assert pd.isna(lost["cost_median"]) and pd.isna(lost["cost_median_ci_low"])
    base = row.loc[("wild_beta1e-30", 1e4)]
    assert base["n_diverged"] == 3 and base["n_baseline_diverged"] == 3
    # a diverged run's delay (0: a fixed schedule has no switch) enters neither the quartiles
    # nor their interval (the interval used to read [0, 0] beside a NaN median)
    assert pd.isna(base["delay_median"]) and pd.isna(base["delay_median_ci_low"])
    assert (row.loc["calm_beta1e-30", "n_baseline_diverged"] == 0).all()


def test_the_paper_column_set_shows_the_baseline_flag_once_a_run_diverged() -> None:
    data = weak_baseline_study()
    data["outputs"] = {"columns": "paper"}
    runs = Study.from_dict(data).run()["study_runs"]
    assert list(runs.columns[-2:]) == ["diverged_at", "baseline_diverged"]
    calm = {**data, "scenarios": data["scenarios"][:1]}
    assert "baseline_diverged" not in Study.from_dict(calm).run()["study_runs"]


def test_relative_cost_medians_leave_out_seeds_whose_baseline_diverged() -> None:
    nan, inf = np.nan, np.inf
    runs = pd.DataFrame({
        "seed": [1, 2, 3, 4, 5] * 2, "scenario": ["s"] * 10, "r_s": [1.0] * 5 + [2.0] * 5,
        "relative_cost_pct": [100.0, 100.0, nan, 100.0, nan, 90.0, 130.0, nan, 110.0, inf],
        "aggregate_delay": [1.0, 2.0, 3.0, 4.0, 5.0] * 2,
        "diverged_at": pd.array([None, None, 7, None, 9] + [None] * 5, dtype="Int64"),
        "baseline_diverged": [False, False, True, False, True] * 2,
    })  # fmt: skip
    summary = summarise_runs(runs, baseline_r_s=1.0).set_index("r_s")
    at2 = summary.loc[2.0]
    # seeds 3 and 5 lost their baseline: out of the median (even the inf of seed 5), counted
    assert at2["n_baseline_diverged"] == 2 and at2["n_diverged"] == 0
    assert at2["cost_median"] == 110.0 and at2["cost_q25"] == 100.0  # of 90, 130, 110 by hand
    assert 90.0 <= at2["cost_median_ci_low"] <= 110.0 <= at2["cost_median_ci_high"] <= 130.0
    assert at2["delay_median"] == 3.0  # delays do not depend on the baseline: all five seeds
    at1 = summary.loc[1.0]
    assert at1["n_diverged"] == 2 and at1["n_baseline_diverged"] == 2 and at1["cost_median"] == 100.0
    assert at1["delay_median"] == 2.0  # seeds 1, 2, 4: the diverged seeds 3 and 5 are left out
