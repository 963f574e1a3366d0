"""The remedies study's pure parts on synthetic tables: the remedy set, the runs and summary tables
(checked against a plain hand computation), the verdict, and the Pareto front (brute force)."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from dcgame.errors import DcgameError
from dcgame.model import paper_model
from dcgame.remedies import ActiveDesign, Dither, MarkovJumpLQR
from dcgame.remedies.figure import pareto_front
from dcgame.remedies.study import (
    NONE,
    check_remedies,
    default_remedies,
    default_transition,
    remedies_from_table,
    remedy_scenarios,
)
from dcgame.remedies.tables import (
    SUMMARY_COLUMNS,
    remedies_runs,
    remedies_summary,
    remedy_delays,
    restoring,
    verdict,
)
from dcgame.schedules import PeriodicSchedule

# ----------------------------------------------------------------------------- the remedy set


def test_grid_expands_in_order_and_labels_name_the_parameters():
    remedies = remedies_from_table(
        [
            {"name": "none", "remedy": "none"},
            {"name": "dither", "remedy": "dither", "grid": {"sigma": [0.0, 0.05, 0.2]}},
            {
                "name": "active",
                "remedy": "active_design",
                "params": {"weight": 0.1},
                "grid": {"delta_max": [0, 0.3]},
            },
        ]
    )
    assert [r.key for r in remedies] == [
        "none",
        "dither(sigma=0)",
        "dither(sigma=0.05)",
        "dither(sigma=0.2)",
        "active(delta_max=0, weight=0.1)",
        "active(delta_max=0.3, weight=0.1)",
    ]
    assert remedies[0].component is None and remedies[0].kind is None
    assert remedies[2].component == Dither(sigma=0.05) and remedies[2].kind == "excitation"
    assert remedies[5].component == ActiveDesign(delta_max=0.3, weight=0.1)


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        (
            [{"name": "n", "remedy": "none"}, {"name": "d", "remedy": "dither", "params": {"sigma": -0.5}}],
            "remedies[1]: dither.sigma: expected a non-negative number, got -0.5",
        ),
        (
            [
                {"name": "n", "remedy": "none"},
                {"name": "a", "remedy": "active_design", "grid": {"delta_max": [0.1, -0.1]}},
            ],
            "remedies[1]: active_design.delta_max: expected a non-negative number, got -0.1",
        ),
        (
            [
                {"name": "n", "remedy": "none"},
                {"name": "m", "remedy": "mjls", "params": {"transition": [[0.9, 0.0], [0.5, 0.5]]}},
            ],
            "remedies[1]: mjls.transition: row 0 sums to 0.9, expected 1",
        ),
        (
            [{"name": "n", "remedy": "none"}, {"name": "d", "remedy": "diter"}],
            "remedies[1].remedy: unknown excitation 'diter' (did you mean 'dither'?)",
        ),
        (
            [{"name": "n", "remedy": "none"}, {"name": "d", "remedy": "dither", "params": {"sigm": 1}}],
            "remedies[1].params.sigm: unknown parameter of excitation 'dither' (did you mean 'sigma'?)",
        ),
        (
            [{"name": "d", "remedy": "dither"}],
            "remedies: expected exactly one entry with remedy = 'none' (the baseline), got 0",
        ),
        (
            [
                {"name": "n", "remedy": "none"},
                {"name": "d", "remedy": "dither"},
                {"name": "d", "remedy": "dither"},
            ],
            "remedies: the remedy 'd' is listed twice",
        ),
        ([{"name": "n", "remedy": "none", "colour": 1}], "remedies[0].colour: unknown key"),
        (
            [{"name": "n", "remedy": "none"}, {"name": "d", "remedy": "dither", "grid": {"sigma": []}}],
            "remedies[1].grid.sigma: expected a non-empty list of values, got []",
        ),
        ([], "remedies: expected a non-empty array of tables [[remedies]]"),
    ],
)
def test_bad_remedy_tables_are_refused_with_one_line(entries, message):
    with pytest.raises(DcgameError) as info:
        remedies_from_table(entries)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(message), text


def test_check_remedies_refuses_designs_that_do_not_fit_the_plant():
    model = paper_model()
    R = np.stack([0.25 * np.eye(1), 16 * np.eye(1)])
    three = remedies_from_table(
        [
            {"name": "n", "remedy": "none"},
            {"name": "m", "remedy": "mjls", "params": {"transition": np.full((3, 3), 1 / 3).tolist()}},
        ]
    )
    with pytest.raises(
        DcgameError, match=r"^remedies\[1\] \(m\(transition=.*\)\): mjls.transition: expected 2x2"
    ):
        check_remedies(three, model, R)
    check_remedies(default_remedies(), model, R)  # the default set fits the paper plant


def test_default_set_and_transition():
    Pi = default_transition(200.0, 3)
    np.testing.assert_allclose(Pi.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.diag(Pi), 1 - 1 / 200)
    names = [r.name for r in default_remedies()]
    assert names[0] == NONE and names.count("dither") == 2 and names.count("active_design") == 2
    assert {"mjls_oracle", "mjls_map", "mjls_belief", "robust", "probing_entropy", "probing_evidence"} <= set(
        names
    )
    mjls = next(r for r in default_remedies() if r.name == "mjls_map").component
    assert mjls == MarkovJumpLQR(transition=default_transition(200.0), use="map")


def test_scenarios_carry_the_component_and_the_cost_metrics():
    from dcgame.experiment.spec import Scenario

    base = [Scenario("fixed_beta1", PeriodicSchedule(10**9)), Scenario("H200_beta1", PeriodicSchedule(200))]
    remedies = remedies_from_table(
        [{"name": "none", "remedy": "none"}, {"name": "m", "remedy": "mjls", "params": {"use": "map"}}]
    )
    scenarios, design = remedy_scenarios(base, remedies, threshold=0.99)
    assert [s.name for s in scenarios] == [
        "none @ fixed_beta1",
        "none @ H200_beta1",
        "m(use=map) @ fixed_beta1",
        "m(use=map) @ H200_beta1",
    ]
    assert scenarios[0].control is None and scenarios[0].excitation is None
    assert scenarios[2].control == MarkovJumpLQR(use="map")
    assert all(type(s.metrics).name == "costs" and s.metrics.threshold == 0.99 for s in scenarios)
    assert design["schedule"].tolist() == ["fixed_beta1", "H200_beta1"] * 2
    assert design["params"].tolist() == ["", "", "use=map", "use=map"]


# ----------------------------------------------------------------------------- tables


def _synthetic(seed: int = 5, n_seeds: int = 7):
    """A runner-shaped runs and delays table: 2 remedies x 1 schedule x 2 r_s x n seeds, with one
    diverged run, one failed switch and false alarms."""
    rng = np.random.default_rng(seed)
    design = pd.DataFrame(
        {
            "scenario": ["none @ S", "d(sigma=1) @ S"],
            "remedy": ["none", "d"],
            "params": ["", "sigma=1"],
            "schedule": ["S", "S"],
        }
    )
    rows, delays = [], []
    for s, scen, r_s in itertools.product(range(100, 100 + n_seeds), design["scenario"], [0.25, 4.0]):
        n_sw = 2
        failed = int(s == 102 and scen.startswith("d") and r_s == 4.0)
        diverged = s == 104 and scen.startswith("d") and r_s == 0.25
        rows.append(
            {
                "seed": s,
                "scenario": scen,
                "r_s": r_s,
                "schedule": "periodic",
                "H": 50,
                "beta": 1.0,
                "J_total": np.nan if diverged else rng.uniform(50, 150),
                "lq_cost": np.nan if diverged else rng.uniform(100, 300),
                "control_energy": rng.uniform(1, 2),
                "probe_energy": 0.0 if scen.startswith("none") else rng.uniform(),
                "n_false_alarms": int(rng.integers(0, 3)),
                "aggregate_delay": np.nan if (failed or diverged) else float(rng.integers(5, 30)),
                "failed_switches": failed,
                "diverged_at": pd.NA if not diverged else 17,
            }
        )
        for k in range(n_sw):
            delays.append({"seed": s, "scenario": scen, "r_s": r_s, "switch_time": 50 * (k + 1)})
    runs = pd.DataFrame(rows)
    runs["diverged_at"] = pd.array(runs["diverged_at"], dtype="Int64")
    return runs, pd.DataFrame(delays), design


def test_runs_are_normalised_by_the_same_seeds_remedy_free_baseline():
    runs, delays, design = _synthetic()
    out = remedies_runs(runs, delays, design, baseline_r_s=0.25, horizon=150)
    assert len(out) == len(runs)
    for _, row in out.iterrows():
        src = runs[
            (runs["seed"] == row["seed"])
            & (runs["r_s"] == row["r_s"])
            & (runs["scenario"].str.startswith(row["remedy"]))
        ].iloc[0]
        base = runs[
            (runs["seed"] == row["seed"]) & (runs["scenario"] == "none @ S") & (runs["r_s"] == 0.25)
        ].iloc[0]
        same = runs[
            (runs["seed"] == row["seed"]) & (runs["scenario"] == "none @ S") & (runs["r_s"] == row["r_s"])
        ]
        same = same.iloc[0]
        if pd.isna(src["diverged_at"]):
            assert row["state_cost_pct"] == pytest.approx(100 * src["J_total"] / base["J_total"], rel=1e-15)
            assert row["lq_cost_pct"] == pytest.approx(100 * src["lq_cost"] / base["lq_cost"], rel=1e-15)
            extra = 100 * (src["lq_cost"] - same["lq_cost"]) / base["lq_cost"]
            assert row["extra_lq_pct"] == pytest.approx(extra, rel=1e-12, abs=1e-12)
        else:
            assert np.isnan(row["state_cost_pct"]) and np.isnan(row["probe_energy"])
        assert row["n_switches"] == 2 and row["steps"] == 150 and not row["baseline_diverged"]
    base_rows = out[(out["remedy"] == "none") & (out["r_s"] == 0.25)]
    assert (base_rows["state_cost_pct"] == 100.0).all() and (base_rows["extra_lq_pct"] == 0.0).all()


def test_summary_equals_a_hand_computation():
    runs, delays, design = _synthetic()
    table = remedies_runs(runs, delays, design, baseline_r_s=0.25, horizon=150)
    summary = remedies_summary(table, n_resamples=500)
    assert list(summary.columns[: len(SUMMARY_COLUMNS)]) == SUMMARY_COLUMNS
    assert len(summary) == 4
    for _, row in summary.iterrows():
        g = table[(table["remedy"] == row["remedy"]) & (table["r_s"] == row["r_s"])]
        alive = [r for _, r in g.iterrows() if pd.isna(r["diverged_at"])]
        assert row["n_seeds"] == 7 and row["n_diverged"] == 7 - len(alive)
        state = sorted(r["state_cost_pct"] for r in alive)
        assert row["state_cost_median"] == np.median(state)
        assert row["lq_cost_median"] == np.median([r["lq_cost_pct"] for r in alive])
        assert row["probe_energy_median"] == np.median([r["probe_energy"] for r in alive])
        ok = [r["aggregate_delay"] for r in alive if r["failed_switches"] == 0]
        assert row["delay_median"] == np.median(ok) and row["delay_mean"] == pytest.approx(np.mean(ok))
        assert row["missed_share"] == sum(r["failed_switches"] for r in alive) / (2 * len(alive))
        assert row["false_alarms_per_1000"] == pytest.approx(
            1000 * sum(r["false_alarms"] for r in alive) / (150 * len(alive))
        )
        assert row["extra_lq_median"] == pytest.approx(np.median([r["extra_lq_pct"] for r in alive]))
        for name in ("state_cost", "delay", "extra_lq"):
            assert row[f"{name}_ci_low"] <= row[f"{name}_median"] <= row[f"{name}_ci_high"]
    failed = summary[(summary["remedy"] == "d") & (summary["r_s"] == 4.0)].iloc[0]
    assert failed["missed_share"] == pytest.approx(1 / 14)
    diverged = summary[(summary["remedy"] == "d") & (summary["r_s"] == 0.25)].iloc[0]
    assert diverged["n_diverged"] == 1 and np.isfinite(diverged["state_cost_median"])


def test_identical_groups_get_identical_intervals_whatever_else_is_in_the_table():
    runs, delays, design = _synthetic()
    table = remedies_runs(runs, delays, design, baseline_r_s=0.25, horizon=150)
    twin = table[table["remedy"] == "none"].assign(remedy="twin")
    both = remedies_summary(pd.concat([table, twin], ignore_index=True), n_resamples=300)
    alone = remedies_summary(twin, n_resamples=300)
    a = both[both["remedy"] == "none"].drop(columns="remedy").reset_index(drop=True)
    b = both[both["remedy"] == "twin"].drop(columns="remedy").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(b, alone.drop(columns="remedy").reset_index(drop=True))


def test_a_schedule_without_switches_has_no_delay_and_no_verdict():
    runs, delays, design = _synthetic()
    table = remedies_runs(runs, delays.iloc[0:0], design, baseline_r_s=0.25, horizon=150)
    summary = remedies_summary(table, n_resamples=200)
    assert summary["delay_median"].isna().all() and summary["missed_share"].isna().all()
    lines = verdict(summary, baseline_r_s=0.25)
    assert lines == ["S: no switch (fixed schedule), nothing to detect, no verdict"]


# ----------------------------------------------------------------------------- verdict


def _summary(rows):
    frame = pd.DataFrame(rows)
    for col in ("delay_ci_low", "delay_ci_high"):
        frame[col] = frame["delay_median"] + (-1 if col.endswith("low") else 1)
    for col in ("extra_lq_ci_low", "extra_lq_ci_high"):
        frame[col] = frame["extra_lq_median"] + (-0.5 if col.endswith("low") else 0.5)
    frame["state_cost_ci_low"] = frame["state_cost_median"] - 1
    frame["state_cost_ci_high"] = frame["state_cost_median"] + 1
    frame["schedule"] = "H"
    for col in ("missed_share", "preheld_share"):
        if col not in frame:
            frame[col] = 0.0
        frame[col] = frame[col].fillna(0.0)
    return frame


def test_verdict_picks_the_cheapest_restoring_remedy_or_says_none_does():
    S = _summary(
        [
            {
                "remedy": "none",
                "params": "",
                "r_s": 0.25,
                "delay_median": 10.0,
                "extra_lq_median": 0.0,
                "state_cost_median": 100.0,
            },
            {
                "remedy": "none",
                "params": "",
                "r_s": 4.0,
                "delay_median": 14.0,
                "extra_lq_median": 0.0,
                "state_cost_median": 103.0,
            },
            {
                "remedy": "d",
                "params": "sigma=1",
                "r_s": 4.0,
                "delay_median": 10.0,
                "extra_lq_median": 9.0,
                "state_cost_median": 104.0,
            },
            {
                "remedy": "a",
                "params": "",
                "r_s": 4.0,
                "delay_median": 9.0,
                "extra_lq_median": 2.0,
                "state_cost_median": 103.5,
            },
            {
                "remedy": "o",
                "params": "",
                "r_s": 4.0,
                "delay_median": 8.0,
                "extra_lq_median": -5.0,
                "state_cost_median": 90.0,
            },
            {
                "remedy": "none",
                "params": "",
                "r_s": 16.0,
                "delay_median": 20.0,
                "extra_lq_median": 0.0,
                "state_cost_median": 110.0,
            },
            {
                "remedy": "d",
                "params": "sigma=1",
                "r_s": 16.0,
                "delay_median": 12.0,
                "extra_lq_median": 9.0,
                "state_cost_median": 111.0,
            },
            {
                "remedy": "none",
                "params": "",
                "r_s": 1.0,
                "delay_median": 10.0,
                "extra_lq_median": 0.0,
                "state_cost_median": 101.0,
            },
        ]
    )
    assert restoring(S, "H", 4.0, 0.25, exclude=["o"])["remedy"].tolist() == ["a", "d"]
    lines = verdict(S, baseline_r_s=0.25, exclude=["o"])
    assert lines[0] == (
        "H: target = the remedy-free delay at r_s = 0.25, median 10 [9, 11] steps, missed 0%, pre-held 0%"
    )
    assert lines[1].startswith(
        "  r_s = 4: a restores it, delay 9 [8, 10], missed 0%, pre-held 0% (remedy-free 14 [13, 15], "
        "missed 0%, pre-held 0%), extra LQ cost 2 % [1.5, 2.5], state cost 104 % [102, 104] "
    )
    assert lines[2].startswith(
        "  r_s = 16: no remedy restores it (remedy-free 20 [19, 21], missed 0%, pre-held 0%; "
        "best: d(sigma=1) 12"
    )
    assert lines[3].startswith("  r_s = 1: no remedy needed, the remedy-free loop keeps it")
    # Without excluding the oracle-like row it wins (lower extra cost).
    assert verdict(S, baseline_r_s=0.25)[1].startswith("  r_s = 4: o restores it")
    # A remedy that is faster on the switches it detects but misses more of them restores nothing.
    missing = S.copy()
    missing.loc[missing["remedy"] == "a", "missed_share"] = 0.3
    assert restoring(missing, "H", 4.0, 0.25, exclude=["o"])["remedy"].tolist() == ["d"]
    missing.loc[missing["remedy"] == "d", "preheld_share"] = 0.1  # pre-held is not a detection either
    assert restoring(missing, "H", 4.0, 0.25, exclude=["o"]).empty


def test_a_baseline_that_detects_nothing_gets_no_restore_verdict_but_a_ranking_by_missed_share():
    rows = [
        {"remedy": "none", "params": "", "r_s": 0.25, "delay_median": np.nan, "extra_lq_median": 0.0,
         "state_cost_median": 100.0, "missed_share": 1.0},
        {"remedy": "none", "params": "", "r_s": 4.0, "delay_median": np.nan, "extra_lq_median": 0.0,
         "state_cost_median": 98.0, "missed_share": 1.0},
        {"remedy": "d", "params": "sigma=1", "r_s": 4.0, "delay_median": 30.0, "extra_lq_median": 9.0,
         "state_cost_median": 104.0, "missed_share": 0.4},
        {"remedy": "a", "params": "", "r_s": 4.0, "delay_median": 12.0, "extra_lq_median": 2.0,
         "state_cost_median": 103.5, "missed_share": 0.6},
    ]  # fmt: skip
    lines = verdict(_summary(rows), baseline_r_s=0.25)
    assert lines[0].startswith(
        "H: the switches were not detected: the remedy-free loop at r_s = 0.25 leaves 100% of them "
        "undetected (missed 100%, pre-held 0%), so there is no detection delay to restore"
    )
    assert not any("no remedy needed" in line or "restores it" in line for line in lines)
    # ranked by missed share first (d misses 40 %, a 60 % although a is faster and cheaper)
    assert lines[2].startswith("  r_s = 4: fewest undetected: d(sigma=1) (missed 40%, pre-held 0%; delay 30")
    assert lines[2].endswith("remedy-free: missed 100%, pre-held 0%")


# ----------------------------------------------------------------------------- Pareto front


def test_pareto_front_equals_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(1, 12))
        d = rng.integers(0, 5, n).astype(float)
        c = rng.integers(0, 5, n).astype(float)
        d[rng.random(n) < 0.1] = np.nan
        front = set(pareto_front(d, c).tolist())
        for i in range(n):
            if not (np.isfinite(d[i]) and np.isfinite(c[i])):
                assert i not in front
                continue
            dominated = any(
                np.isfinite(d[j]) and d[j] <= d[i] and c[j] <= c[i] and (d[j] < d[i] or c[j] < c[i])
                for j in range(n)
            )
            assert (i in front) == (not dominated)


def test_the_example_study_lists_the_default_set():
    """examples/remedies.toml writes the default remedy set out as a [[remedies]] table."""
    from pathlib import Path

    from dcgame.experiment.toml import load_study_file

    path = Path(__file__).resolve().parents[1] / "examples" / "remedies.toml"
    listed = remedies_from_table(load_study_file(path)["remedies"])
    assert [r.key for r in listed] == [r.key for r in default_remedies()]
    assert [r.component for r in listed] == [r.component for r in default_remedies()]


def test_a_scenario_with_its_own_detector_keeps_its_threshold_in_the_metrics():
    from dcgame.detector import DetectorConfig
    from dcgame.experiment.spec import Scenario

    base = [
        Scenario("a", PeriodicSchedule(50)),
        Scenario("b", PeriodicSchedule(50), detector=DetectorConfig(threshold=0.9)),
    ]
    scenarios, _ = remedy_scenarios(base, default_remedies()[:1], threshold=0.99)
    assert [s.metrics.threshold for s in scenarios] == [0.99, 0.9]


def test_switch_delay_quartiles_pool_the_detected_switches_of_each_group():
    runs, delays, design = _synthetic()
    rng = np.random.default_rng(9)
    outcome = rng.choice(["detected", "pre-held", "missed"], size=len(delays), p=[0.6, 0.2, 0.2])
    values = np.where(outcome == "detected", rng.integers(0, 40, len(delays)), np.nan).astype(float)
    delays = delays.assign(outcome=outcome, delay=values, failed=outcome == "missed")
    table = remedies_runs(runs, delays, design, baseline_r_s=0.25, horizon=150)
    summary = remedies_summary(table, delays=remedy_delays(delays, design), n_resamples=200)
    labelled = delays.merge(design, on="scenario")
    for _, row in summary.iterrows():
        mine = labelled[(labelled["remedy"] == row["remedy"]) & (labelled["r_s"] == row["r_s"])]
        hits = mine.loc[mine["outcome"] == "detected", "delay"].to_numpy()  # pre-held: no delay
        want = np.percentile(hits, [25, 50, 75]) if hits.size else np.full(3, np.nan)
        got = row[["switch_delay_q25", "switch_delay_median", "switch_delay_q75"]].to_numpy(dtype=float)
        np.testing.assert_array_equal(got, want)
