"""dcgame.explore.compute: views equal the CLI's sweep and study runs; parameters are checked."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from dcgame.cli import main
from dcgame.errors import DcgameError
from dcgame.experiment.tables import SUMMARY_DETECTION_COLUMNS
from dcgame.explore import compute
from dcgame.io import read_csv
from dcgame.studies.paper import PART2_SUMMARY_COLUMNS, summarise_part2
from dcgame.studies.sweep import run_sweep


@pytest.fixture(scope="module")
def base():
    return compute.paper_base()


def params(base, **query):
    return compute.parse_params({k: str(v) for k, v in query.items()}, base)


def run_view_study(base, p, tmp_path, capsys) -> None:
    """Write the view's study file and run it with ``dcgame run`` into ``tmp_path / "out"``."""
    study = tmp_path / "view.toml"
    study.write_text(compute.study_toml(base, p), encoding="utf-8")
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    capsys.readouterr()


def test_view_runs_equal_one_sweep_over_the_view(base, monkeypatch):
    # Chunks of 3 seeds, cached per scenario: the assembled table is the one-batch table.
    monkeypatch.setattr(compute, "CHUNK_SEEDS", 3)
    p = params(base, seeds=7, beta=6, H=150, r_s="0.25,2,16")
    got = compute.compute_runs(base, p, cache=compute.RunCache())
    want = run_sweep(compute.view_sweep(base, p))
    pd.testing.assert_frame_equal(got.runs, want.runs)
    pd.testing.assert_frame_equal(got.delays, want.delays, check_dtype=False)
    assert list(got.runs["scenario"].unique()) == ["fixed_beta1", "H150_beta6"]


def _summary(result, horizon: int) -> pd.DataFrame:
    """A view's summary computed here: the paper's columns, then the detection ones."""
    expected = summarise_part2(result.runs, delays=result.delays, horizon=horizon)
    return expected[[*PART2_SUMMARY_COLUMNS, *SUMMARY_DETECTION_COLUMNS]].reset_index(drop=True)


def test_summary_is_the_part2_summary_of_the_runs(base):
    p = params(base, seeds=6, r_s="0.25,1,8")
    view = compute.compute_view(base, p)
    sweep = compute.view_sweep(base, p)
    ran = run_sweep(sweep)
    expected = summarise_part2(ran.runs, delays=ran.delays, horizon=sweep.horizon)
    columns = [*PART2_SUMMARY_COLUMNS, *SUMMARY_DETECTION_COLUMNS]
    pd.testing.assert_frame_equal(view.summary, expected[columns])
    assert list(view.summary.columns) == columns
    # the switching scenario's switches are counted and classified; the pre-check ran
    switching = view.summary[view.summary["switches"] > 0]
    shares = switching[["detected_share", "preheld_share", "missed_share"]].sum(axis=1)
    assert len(switching) and np.allclose(shares, 1.0, rtol=0, atol=1e-15)
    assert view.extra["precheck"] == []  # the paper plant: every switch detectable
    assert "precheck" in view.to_json()


def test_moving_beta_reuses_the_reference_and_changes_the_switching_rows(base):
    cache = compute.RunCache()
    first = compute.compute_view(base, params(base, seeds=5, beta=2, r_s="0.25,4"), cache=cache)
    misses = cache.misses
    second = compute.compute_view(base, params(base, seeds=5, beta=8, r_s="0.25,4"), cache=cache)
    assert cache.misses == misses + 1 and cache.hits >= 1  # only the switching scenario ran
    ref_a = first.summary[first.summary["scenario"] == "fixed_beta1"].reset_index(drop=True)
    ref_b = second.summary[second.summary["scenario"] == "fixed_beta1"].reset_index(drop=True)
    pd.testing.assert_frame_equal(ref_a.iloc[:, :10], ref_b.iloc[:, :10])
    sw_a = first.summary.loc[first.summary["scenario"] == "H200_beta2", "cost_median"].to_numpy()
    sw_b = second.summary.loc[second.summary["scenario"] == "H200_beta8", "cost_median"].to_numpy()
    assert sw_a[0] == sw_b[0] == 100.0  # the baseline
    assert sw_a[1] != sw_b[1]


def test_the_command_reproduces_the_view_through_dcgame_run(base, tmp_path, capsys):
    p = params(base, seeds=4, beta=3, H=120, r_s="0.25,2,8", threshold=0.95, floor=1e-9, seed_start=77)
    view = compute.compute_view(base, p)
    run_view_study(base, p, tmp_path, capsys)
    cli = read_csv(tmp_path / "out" / "part2_summary.csv")
    assert list(cli.columns) == compute.SUMMARY_COLUMNS
    pd.testing.assert_frame_equal(cli, view.summary, check_dtype=False)
    assert view.command.startswith(f"cat > {compute.VIEW_FILE} <<'EOF'\n")
    assert view.command.endswith(f"dcgame run {compute.VIEW_FILE} --out {compute.VIEW_OUT} --no-figures\n")


def test_a_study_file_base_offers_its_runnable_schedules(tmp_path, capsys):
    sbase = compute.study_base("examples/motor.toml")
    # The Markov schedule is redrawn per seed (not a shared sweep schedule): not offered.
    assert list(sbase.schedules) == ["H200"]
    assert sbase.reference[0] == "fixed" and sbase.baseline_r_s == 0.01
    p = compute.parse_params({"seeds": "2", "beta": "4", "H": "300", "r_s": "0.01,1"}, sbase)
    view = compute.compute_view(sbase, p)
    assert view.scenarios == ("fixed_beta1", "H200_H300_beta4")
    run_view_study(sbase, p, tmp_path, capsys)
    cli = read_csv(tmp_path / "out" / "part2_summary.csv")[compute.SUMMARY_COLUMNS]
    # dcgame run's summary leaves out the reversal at r_s = 0.25 (the paper's baseline), not at the
    # study's baseline (0.01 here): a reported CLI bug, so the baseline rows' reversal columns differ.
    reversal = [c for c in PART2_SUMMARY_COLUMNS if c.startswith("reversal")]
    pd.testing.assert_frame_equal(cli.drop(columns=reversal), view.summary.drop(columns=reversal),
                                  check_dtype=False)  # fmt: skip
    off_baseline = cli["r_s"] != sbase.baseline_r_s
    pd.testing.assert_frame_equal(cli.loc[off_baseline, reversal], view.summary.loc[off_baseline, reversal],
                                  check_dtype=False)  # fmt: skip
    assert view.summary.loc[~off_baseline, "reversal_share"].isna().all()


def test_trajectory_matches_the_runs_table_and_the_schedule(base):
    p = params(base, seeds=3, beta=4, H=100, r_s="0.25,4")
    runs = run_sweep(compute.view_sweep(base, p)).runs
    tr = compute.trajectory(base, p, 1019, 4.0)
    for scenario in tr["scenarios"]:
        row = runs[(runs["seed"] == 1019) & (runs["r_s"] == 4.0) & (runs["scenario"] == scenario["name"])]
        np.testing.assert_allclose(scenario["J_total"], row["J_total"].iloc[0], rtol=1e-12)
        np.testing.assert_allclose(
            scenario["relative_cost_pct"], row["relative_cost_pct"].iloc[0], rtol=1e-12
        )
        belief = np.array(scenario["belief_true"])
        assert np.all((belief >= 0) & (belief <= 1))
        assert np.sum(np.array(scenario["norm_x"]) ** 2) == pytest.approx(scenario["J_total"], rel=1e-12)
    k = np.arange(base.horizon)
    assert tr["scenarios"][1]["mode"] == ((k // 100) % 2).tolist()
    assert tr["scenarios"][0]["mode"] == [0] * base.horizon
    with pytest.raises(DcgameError, match=r"^traj_r_s: 3 is not in the r_s grid$"):
        compute.trajectory(base, p, 1019, 3.0)


def test_a_superseded_computation_stops_at_the_next_chunk(base, monkeypatch):
    monkeypatch.setattr(compute, "CHUNK_SEEDS", 2)
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 2

    cache = compute.RunCache()
    with pytest.raises(compute.Cancelled):
        compute.compute_runs(base, params(base, seeds=8, r_s="0.25,1"), cache=cache, should_stop=stop)
    assert 1 <= len(cache) < 8  # it stopped before the 8 (scenario, chunk) pieces were all run


@pytest.mark.parametrize(
    ("query", "message"),
    [
        ({"seeds": "1000000000"}, "seeds: expected an integer from 1 to 2000, got 1000000000"),
        ({"seeds": "ten"}, "seeds: expected an integer, got 'ten'"),
        ({"beta": "-1"}, "beta: expected a number in [0.01, 100], got -1"),
        ({"beta": "nan"}, "beta: expected a number in [0.01, 100], got nan"),
        ({"H": "0"}, "H: expected an integer from 1 to 600, got 0"),
        ({"r_s": ",".join(str(0.25 * (i + 1)) for i in range(21))},
         "r_s: expected 1 to 20 comma-separated values, got 21"),
        ({"r_s": "1,2"}, "r_s: must contain the baseline r_s = 0.25"),
        ({"r_s": "0.25,1,1"}, "r_s: values must be distinct"),
        ({"threshold": "1"}, "threshold: expected a number in (0, 1), got 1"),
        ({"floor": "0.5"}, "floor: expected a number in [0, 0.01], got 0.5"),
        ({"schedule": "markov"}, "schedule: no schedule 'markov'; expected one of periodic"),
        ({"bta": "2"}, "bta: unknown parameter; expected one of beta, beta_fixed, H, schedule, seeds, "
                       "seed_start, r_s, threshold, floor, detector, h, window, dwell, remedy, sigma, "
                       "sigma_max, delta_max, use, method"),
        ({"detector": "bayes"}, "detector: no detector 'bayes'; expected one of tempered_bayes, cusum, "
                                "shiryaev_roberts, window_glr, imm, oracle"),
        ({"detector": "cusum", "h": "0"}, "h: expected a number in [0.001, 1000], got 0"),
        ({"detector": "cusum", "beta": "2"},
         "beta: only the tempered_bayes and imm detectors read β, not 'cusum'"),
        ({"detector": "oracle", "beta_fixed": "2"},
         "beta_fixed: only the tempered_bayes and imm detectors read β, not 'oracle'"),
        ({"h": "3"},
         "h: a parameter of detector cusum / shiryaev_roberts / window_glr, not of 'tempered_bayes'"),
        ({"detector": "window_glr", "window": "0"}, "window: expected an integer from 1 to 200, got 0"),
        ({"detector": "cusum", "window": "5"}, "window: a parameter of detector window_glr, not of 'cusum'"),
        ({"detector": "imm", "dwell": "0.5"}, "dwell: expected a number in [1, 100000], got 0.5"),
        ({"detector": "imm", "dwell": "many"}, "dwell: expected a number, got 'many'"),
        ({"detector": "imm", "floor": "0"},  # the IMM's ε must be > 0 (it keeps the mixing defined)
         "detector.floor: expected a value in (0, 1/M) = (0, 0.5), got 0.0"),
        ({"detector": "imm", "beta": "0"}, "beta: expected a number in [0.01, 100], got 0"),
        ({"detector": "cusum", "dwell": "50"}, "dwell: a parameter of detector imm, not of 'cusum'"),
        ({"dwell": "50"}, "dwell: a parameter of detector imm, not of 'tempered_bayes'"),
        ({"detector": "imm", "h": "3"},
         "h: a parameter of detector cusum / shiryaev_roberts / window_glr, not of 'imm'"),
        ({"remedy": "probing"}, "remedy: no remedy 'probing'; expected one of none, dither, belief_probing, "
                                "active_design, mjls, robust"),
        ({"remedy": "dither", "sigma": "-1"}, "sigma: expected a number in [0, 10], got -1"),
        ({"remedy": "robust", "sigma": "1"}, "sigma: a parameter of remedy dither, not of 'robust'"),
        ({"remedy": "mjls", "use": "best"}, "use: expected one of belief, map, oracle, got 'best'"),
        ({"beta": ["1", "2"]}, "beta: given 2 times, expected once"),
        ({"seed_start": "-3"}, "seed_start: expected an integer from 0 to 4611686018427387904, got -3"),
    ],
)  # fmt: skip
def test_bad_parameters_are_refused_with_one_line_naming_them(base, query, message):
    with pytest.raises(DcgameError) as info:
        compute.parse_params(query, base)
    assert str(info.value) == message


def test_defaults_are_the_papers_part2_setting(base):
    p = compute.parse_params({}, base)
    assert (p.beta, p.beta_fixed, p.H, p.seeds, p.seed_start) == (4.0, 1.0, 200, 200, 1018)
    assert p.r_s == (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0) and (p.threshold, p.floor) == (0.99, 1e-12)
    assert compute.parse_params(p.query(), base) == p  # the page's URL round-trips
    assert replace(p, beta=6.0).query()["beta"] == "6"


def test_engine_observer_gains_are_the_engines_default_kalman_bank(base):
    from dcgame.components.kinds import RunInfo
    from dcgame.components.observers import KalmanBank

    assert base.observer_gains is None  # the paper preset: the engine's default bank
    gains = base.engine_observer_gains
    run = RunInfo(n_trajectories=1, horizon=base.horizon, R=np.eye(base.model.n_inputs)[None],
                  beta=np.ones(1), initial_modes=np.zeros(1, dtype=np.int64), max_switches=0)  # fmt: skip
    setup = KalmanBank().setup(base.model, run)
    np.testing.assert_array_equal(gains, setup.data["gains"])
    assert base.engine_observer_gains is gains  # computed once per base


def test_two_computations_of_one_view_run_each_chunk_once(base, monkeypatch):
    monkeypatch.setattr(compute, "CHUNK_SEEDS", 2)
    calls = []
    real = compute.run_sweep
    gate = threading.Event()

    def counted(sweep, **kw):
        calls.append((tuple(s.name for s in sweep.scenarios), sweep.seeds))
        gate.wait(5)  # hold the first chunk until the second computation is waiting for it
        return real(sweep, **kw)

    monkeypatch.setattr(compute, "run_sweep", counted)
    p = params(base, seeds=4, beta=5, r_s="0.25,4")
    cache = compute.RunCache()
    claim, waiting = cache.claim, threading.Event()

    def watched(key):
        got = claim(key)
        if isinstance(got, threading.Event):
            waiting.set()  # the second computation waits for the first one's chunk
        return got

    cache.claim = watched
    out = {}

    def compute_into(i):
        out[i] = compute.compute_runs(base, p, cache=cache)

    threads = [threading.Thread(target=compute_into, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    assert waiting.wait(30)
    gate.set()
    for t in threads:
        t.join(60)
    assert len(calls) == len(set(calls)) == 2  # (both scenarios) x 2 chunks, none twice
    assert cache.shared >= 1
    pd.testing.assert_frame_equal(out[0].runs, out[1].runs)
    pd.testing.assert_frame_equal(out[0].runs, real(compute.view_sweep(base, p)).runs)


def test_a_chunk_finished_when_cancelled_is_kept(base, monkeypatch):
    monkeypatch.setattr(compute, "CHUNK_SEEDS", 2)
    flag = []
    real = compute.run_sweep

    def then_cancel(sweep, progress):
        def engine_progress(steps):
            flag.append(1)  # cancelled while the engine reports its last time block (T < 4096: one block)
            progress(steps)

        return real(sweep, progress=engine_progress)

    monkeypatch.setattr(compute, "run_sweep", then_cancel)
    cache = compute.RunCache()
    with pytest.raises(compute.Cancelled):
        compute.compute_runs(
            base, params(base, seeds=4, r_s="0.25,1"), cache=cache, should_stop=lambda: bool(flag)
        )
    assert len(cache) == 2 and cache.pending() == 0  # chunk 1 of both scenarios kept, not chunk 2


def test_a_cancelled_claim_is_released_for_the_next_computation(base, monkeypatch):
    def cancelled(sweep, **kw):
        raise compute.Cancelled

    cache = compute.RunCache()
    p = params(base, seeds=2, r_s="0.25,1")
    monkeypatch.setattr(compute, "run_sweep", cancelled)
    with pytest.raises(compute.Cancelled):
        compute.compute_runs(base, p, cache=cache)
    assert cache.pending() == 0 and len(cache) == 0
    monkeypatch.undo()
    assert len(compute.compute_runs(base, p, cache=cache).runs) == 2 * 2 * 2


def test_a_view_cache_returns_the_finished_view(base):
    views = compute.ViewCache()
    p = params(base, seeds=3, r_s="0.25,2")
    first = compute.compute_view(base, p, views=views)
    progress = []
    assert compute.compute_view(base, p, views=views, progress=progress.append) is first
    assert progress == [1.0] and views.hits == 1 and p in views


def _by_hand(base, seeds, r_s, **components):
    """The view's two scenarios built by hand from the registered components (the oracle)."""
    from dcgame.experiment.spec import Scenario, Sweep
    from dcgame.schedules import PeriodicSchedule

    rule = components.get("rule")
    suffix = "".join(f"_{c.name}" for k, c in components.items() if k != "rule")
    step = rule.name if rule is not None else None
    fixed = f"fixed_{step or 'beta1'}{suffix}"
    switching = f"H200_{step or 'beta4'}{suffix}"
    beta = 1.0 if rule is not None else 4.0
    return Sweep(base.model, (Scenario(fixed, base.reference[1], 1.0, **components),
                              Scenario(switching, PeriodicSchedule(200), beta, **components)),
                 r_s, seeds, base.horizon, base.baseline_r_s, base.detector)  # fmt: skip


def test_a_change_detector_view_is_the_cusum_sweep_and_its_command_on_the_cli(base, tmp_path, capsys):
    from dcgame.changedetection import CusumDetector

    p = params(base, detector="cusum", h=4, seeds=3, r_s="0.25,4", seed_start=500)
    view = compute.compute_view(base, p)
    assert view.scenarios == ("fixed_cusum", "H200_cusum")
    hand = _by_hand(base, (500, 501, 502), (0.25, 4.0), rule=CusumDetector(h=4.0, floor=1e-12))
    ran = run_sweep(hand)
    runs = ran.runs
    pd.testing.assert_frame_equal(view.summary, _summary(ran, hand.horizon))
    assert runs["alarms"].notna().all()  # the change detector's own output: it ran
    tempered = compute.compute_view(base, params(base, seeds=3, r_s="0.25,4", seed_start=500))
    assert view.summary["cost_median"].iloc[3] != tempered.summary["cost_median"].iloc[3]  # the data changed
    run_view_study(base, p, tmp_path, capsys)
    cli = read_csv(tmp_path / "out" / "part2_summary.csv")
    pd.testing.assert_frame_equal(cli, view.summary, check_dtype=False)


def test_a_remedy_view_is_the_dither_sweep_and_its_study_file_names_it(base):
    import tomllib

    from dcgame.experiment.spec import to_plain
    from dcgame.experiment.toml import parse_study
    from dcgame.remedies import Dither

    p = params(base, remedy="dither", sigma=0.2, seeds=2, r_s="0.25,2", seed_start=40)
    view = compute.compute_view(base, p)
    assert view.scenarios == ("fixed_beta1_dither", "H200_beta4_dither")
    hand = _by_hand(base, (40, 41), (0.25, 2.0), excitation=Dither(sigma=0.2))
    pd.testing.assert_frame_equal(view.summary, _summary(run_sweep(hand), hand.horizon))
    no_remedy = compute.compute_view(base, params(base, seeds=2, r_s="0.25,2", seed_start=40))
    assert view.summary["cost_median"].iloc[3] != no_remedy.summary["cost_median"].iloc[3]
    # the command's study file holds the same scenarios (schedule, β, components and all)
    cfg = parse_study(tomllib.loads(compute.study_toml(base, p)))

    def steps(sweep):
        return [(s.name, repr(s.schedule), s.beta, to_plain(s.components()),
                 to_plain(s.detector or sweep.detector)) for s in sweep.scenarios]  # fmt: skip

    assert steps(cfg.sweep("part2")) == steps(compute.view_sweep(base, p))


def test_a_trajectory_runs_the_views_components(base):
    p = params(base, detector="cusum", h=4, seeds=3, r_s="0.25,4", seed_start=500)
    runs = compute.compute_runs(base, p).runs
    tr = compute.trajectory(base, p, 501, 4.0)
    for scenario in tr["scenarios"]:
        row = runs[(runs["seed"] == 501) & (runs["r_s"] == 4.0) & (runs["scenario"] == scenario["name"])]
        assert scenario["J_total"] == row["J_total"].iloc[0]
        # a change detector hands the controller a floored one-hot belief
        assert set(np.round(scenario["belief_true"], 9)) <= {0.0, 1.0}


# --------------------------------------------------------------------------- the IMM rule


def test_the_rules_that_read_beta_are_those_whose_component_says_so(base):
    from dcgame.components.base import component_class
    from dcgame.experiment.spec import BETA_RULES

    assert compute.beta_rules() == ("tempered_bayes", "imm")
    # the study files' list of rules that take a beta agrees with the components' reads_beta
    offered = set(compute.DETECTORS)
    assert {r for r in BETA_RULES if r in offered} == set(compute.beta_rules())
    assert all(component_class("detector", r).reads_beta for r in BETA_RULES)
    info = base.describe()
    assert info["beta_rules"] == ["tempered_bayes", "imm"]
    imm = next(d for d in info["detectors"] if d["name"] == "imm")
    assert imm["knobs"] == [{"name": "dwell", "label": "mean dwell of Π (steps)", "kind": "number",
                             "default": 200.0, "low": 1.0, "high": 1e5, "step": 10.0}]  # fmt: skip
    p = params(base, detector="imm", beta=2.5, beta_fixed=1.5, dwell=80)
    assert (p.beta, p.beta_fixed, p.detector_params) == (2.5, 1.5, (("dwell", 80.0),))
    assert compute.parse_params(p.query(), base) == p  # β and the dwell stay in the page's URL


# The IMM view's scenarios written out by hand: Π of mean dwell 100 is [[0.99, 0.01], [0.01, 0.99]]
# (1 − 1/100 on the diagonal, docs/detectors.md); floor and initial weight the component's defaults.
IMM_PI = [[0.99, 0.01], [0.01, 0.99]]


def _imm_study(tmp_path, seeds, r_s, beta, H):
    """A study file of the view's two scenarios with ``rule = imm``, from examples/paper.toml."""
    import tomllib

    from dcgame.studyfile import dumps_toml

    data = tomllib.loads(open("examples/paper.toml", encoding="utf-8").read())
    rule = {"name": "imm", "params": {"transition": IMM_PI}}
    data["controller"]["r_s"] = list(r_s)
    data["schedules"] = [data["schedules"][0], {"name": f"H{H}", "kind": "periodic", "H": H}]
    data["scenarios"] = [
        {"name": "fixed_imm_beta1", "schedule": "fixed", "beta": 1.0, "rule": rule},
        {"name": f"H{H}_imm_beta{beta:g}", "schedule": f"H{H}", "beta": beta, "rule": rule},
    ]
    data["parts"] = [{"name": "part2", "scenarios": [s["name"] for s in data["scenarios"]],
                      "seeds": {"start": seeds[0], "count": len(seeds)}, "tables": ["runs", "summary"],
                      "figure": "none"}]  # fmt: skip
    data["outputs"] = {"columns": "paper", "figures": False}
    path = tmp_path / "imm.toml"
    path.write_text(dumps_toml(data), encoding="utf-8")
    return path


def test_an_imm_view_is_the_study_file_run_and_simulate_with_the_imm_observer(base, tmp_path, capsys):
    from dcgame.changedetection import IMMBank, IMMDetector
    from dcgame.engine import resolve_components, simulate
    from dcgame.experiment.spec import Scenario, Sweep
    from dcgame.schedules import PeriodicSchedule

    seeds, r_s = (600, 601, 602), (0.25, 4.0)
    p = params(base, detector="imm", dwell=100, beta=2, H=150, seeds=3, seed_start=600, r_s="0.25,4")
    view = compute.compute_view(base, p)
    assert view.scenarios == ("fixed_imm_beta1", "H150_imm_beta2")
    # the study file written by hand, run by dcgame run: the same summary, number for number
    study = _imm_study(tmp_path, seeds, r_s, 2.0, 150)
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    capsys.readouterr()
    cli = read_csv(tmp_path / "out" / "part2_summary.csv")
    pd.testing.assert_frame_equal(cli, view.summary, check_dtype=False)
    # simulate with the IMM rule alone brings the imm observer (pair_observer) with the rule's Π
    rule = IMMDetector(transition=IMM_PI)
    observer = resolve_components(base.model, detector=rule)[0]
    assert isinstance(observer, IMMBank) and observer.transition == IMM_PI
    hand = Sweep(base.model, (Scenario("fixed_imm_beta1", base.reference[1], 1.0),
                              Scenario("H150_imm_beta2", PeriodicSchedule(150), 2.0)),
                 r_s, seeds, base.horizon, base.baseline_r_s, base.detector)  # fmt: skip
    batch, labels = hand.batch()
    result = simulate(base.model, batch, detector=rule, kernel="lanes")
    runs = compute.compute_runs(base, p).runs
    got = runs.set_index(["scenario", "seed", "r_s"])["J_total"]
    want = pd.Series(result.J_total, index=pd.MultiIndex.from_frame(labels[["scenario", "seed", "r_s"]]))
    assert got.sort_index().tolist() == want.sort_index().tolist()
    # and not the Kalman bank's numbers: the tempered rule's view at the same β differs
    tempered = compute.compute_view(base, params(base, beta=2, H=150, seeds=3, seed_start=600, r_s="0.25,4"))
    assert view.summary["cost_median"].iloc[3] != tempered.summary["cost_median"].iloc[3]


def test_an_imm_views_command_and_trajectory_are_its_runs(base, tmp_path, capsys):
    p = params(base, detector="imm", beta=3, seeds=2, seed_start=70, r_s="0.25,4")
    view = compute.compute_view(base, p)
    assert view.scenarios == ("fixed_imm_beta1", "H200_imm_beta3")
    run_view_study(base, p, tmp_path, capsys)
    pd.testing.assert_frame_equal(read_csv(tmp_path / "out" / "part2_summary.csv"), view.summary,
                                  check_dtype=False)  # fmt: skip
    runs = compute.compute_runs(base, p).runs
    tr = compute.trajectory(base, p, 71, 4.0)
    for scenario in tr["scenarios"]:
        row = runs[(runs["seed"] == 71) & (runs["r_s"] == 4.0) & (runs["scenario"] == scenario["name"])]
        assert scenario["J_total"] == row["J_total"].iloc[0]


def test_moving_beta_of_an_imm_view_reruns_only_the_switching_scenario(base):
    cache = compute.RunCache()
    first = compute.compute_view(
        base, params(base, detector="imm", beta=1, seeds=2, r_s="0.25,4"), cache=cache
    )
    misses = cache.misses
    second = compute.compute_view(
        base, params(base, detector="imm", beta=5, seeds=2, r_s="0.25,4"), cache=cache
    )
    assert cache.misses == misses + 1  # the reference (β_fixed = 1) came from the cache
    assert (
        second.scenarios == ("fixed_imm_beta1", "H200_imm_beta5") and first.scenarios[1] == "H200_imm_beta1"
    )
    sw = [
        v.summary.loc[v.summary["scenario"] == v.scenarios[1], "cost_median"].iloc[1] for v in (first, second)
    ]
    assert sw[0] != sw[1]  # β tempers the IMM: the numbers moved


def test_imm_is_not_offered_where_the_study_gives_observer_gains(base):
    gains = replace(base, observer_gains=base.engine_observer_gains)  # a study with a non-default [observer]
    assert "imm" not in [d["name"] for d in gains.describe()["detectors"]]
    assert gains.describe()["beta_rules"] == ["tempered_bayes"]
    with pytest.raises(DcgameError) as info:
        compute.parse_params({"detector": "imm"}, gains)
    assert str(info.value) == (
        "detector: the imm detector runs its own observer, and this study's [observer] is not the "
        "default Kalman bank"
    )
