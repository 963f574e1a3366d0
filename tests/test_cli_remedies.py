"""``dcgame remedies`` end to end on a tiny study: files and columns, zero-probe rows equal the
remedy-free rows bit for bit (and the paper's Part II rows), the summary against a hand
computation from an independent engine call, refusals before any work, and resume."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame.cli import main
from dcgame.commands.remedies import remedies, remedies_sweep
from dcgame.engine import simulate
from dcgame.experiment.runner import CampaignInterrupted
from dcgame.remedies import CostMetrics, Dither, MarkovJumpLQR
from dcgame.remedies.study import remedies_from_table
from dcgame.remedies.tables import SUMMARY_COLUMNS

PLANT = """
title = "tiny remedies study"
horizon = 120
divergence_bound = 1e8

[plant]
W = 0.01
V = 0.03
likelihood_cov = 0.12
Q = 2.0
x0 = [2.0, -1.0, 0.8]

[[plant.modes]]
name = "nominal"
A = [[1.04, 0.10, 0.0], [0.0, 0.96, 0.08], [0.0, 0.0, 0.90]]
B = [[1.00], [0.35], [0.15]]
C = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]

[[plant.modes]]
name = "compromised"
A = [[1.24, 0.12, 0.0], [0.0, 1.14, 0.11], [0.0, 0.0, 0.96]]
B = [[0.6500], [0.2275], [0.0975]]
C = [[0.86, 0.0, 0.0], [0.0, 0.0, 0.9]]

[detector]
floor = 1e-12
threshold = 0.99
initial_weight = 0.6

[controller]
r_s = [0.25, 4.0]
baseline_r_s = 0.25

[[schedules]]
name = "fixed"
kind = "fixed"
mode = "nominal"

[[schedules]]
name = "H40"
kind = "periodic"
H = 40

[[scenarios]]
schedule = "fixed"
beta = 1

[[scenarios]]
schedule = "H40"
beta = 1

[[parts]]
name = "mc"
scenarios = ["fixed_beta1", "H40_beta1"]
seeds = {start = 1018, count = 2}
tables = ["runs", "summary"]
figure = "summary"
"""

REMEDIES = """
[[remedies]]
name = "none"
remedy = "none"

[[remedies]]
name = "dither"
remedy = "dither"
grid = {sigma = [0.0, 0.3]}

[[remedies]]
name = "active"
remedy = "active_design"
params = {weight = 0.1}
grid = {delta_max = [0.0, 0.5]}

[[remedies]]
name = "mjls_map"
remedy = "mjls"
params = {use = "map", transition = [[0.975, 0.025], [0.025, 0.975]]}
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("study") / "tiny.toml"
    path.write_text(PLANT + REMEDIES)
    return path


@pytest.fixture(scope="module")
def outcome(study_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("remedies") / "out"
    return remedies(out, study=str(study_file), n_seeds=3, progress=False, figures=True, chunk_size=2)


def test_files_columns_and_verdict(outcome):
    assert outcome.files == ["remedies_runs.parquet", "remedies_summary.csv", "figure_remedies.png",
                             "figure_remedies.pdf", "manifest.json"]  # fmt: skip
    assert sorted(p.name for p in outcome.out.iterdir()) == sorted(outcome.files)  # chunks removed
    summary = pd.read_csv(outcome.out / "remedies_summary.csv", keep_default_na=False, na_values=[""])
    assert list(summary.columns[: len(SUMMARY_COLUMNS)]) == SUMMARY_COLUMNS
    # 6 remedies x 2 schedules x 2 r_s, one row each; 3 seeds per row.
    assert len(summary) == 24 and (summary["n_seeds"] == 3).all()
    runs = pd.read_parquet(outcome.out / "remedies_runs.parquet")
    assert len(runs) == 3 * 24
    pd.testing.assert_frame_equal(runs, outcome.runs)
    assert outcome.verdict[0].startswith("fixed_beta1: no switch (fixed schedule), nothing to detect")
    assert outcome.verdict[1].startswith("H40_beta1: target = the remedy-free delay at r_s = 0.25, median ")
    assert outcome.verdict[2].startswith("  r_s = 4: ")


def _rows(runs: pd.DataFrame, remedy: str, params: str) -> pd.DataFrame:
    sel = runs[(runs["remedy"] == remedy) & (runs["params"] == params)]
    return sel.drop(columns=["remedy", "params"]).reset_index(drop=True)


@pytest.mark.parametrize(("remedy", "params"), [("dither", "sigma=0"), ("active", "delta_max=0, weight=0.1")])
def test_zero_probe_rows_equal_the_remedy_free_rows_bit_for_bit(outcome, remedy, params):
    free = _rows(outcome.runs, "none", "")
    zero = _rows(outcome.runs, remedy, params)
    assert len(zero) == 12
    for name in free.columns:
        a, b = free[name].to_numpy(), zero[name].to_numpy()
        if a.dtype.kind == "f":
            assert a.tobytes() == b.tobytes(), name
        else:
            assert (pd.isna(a) == pd.isna(b)).all() and (a[~pd.isna(a)] == b[~pd.isna(b)]).all(), name
    assert (zero["probe_energy"] == 0).all()
    s = outcome.summary
    a = s[(s["remedy"] == "none")].drop(columns=["remedy", "params"]).reset_index(drop=True)
    b = (
        s[(s["remedy"] == remedy) & (s["params"] == params)]
        .drop(columns=["remedy", "params"])
        .reset_index(drop=True)
    )
    pd.testing.assert_frame_equal(a, b)
    probing = _rows(
        outcome.runs,
        remedy,
        params.replace("0", "0.3") if remedy == "dither" else "delta_max=0.5, weight=0.1",
    )
    assert (probing["probe_energy"] > 0).all()


def test_summary_equals_a_hand_computation_from_an_independent_engine_call(outcome, study_file):
    """Rerun one remedy's rows with dcgame.engine.simulate directly (the batch of the sweep, no
    runner), and recompute the summary columns with plain numpy."""
    from dcgame.experiment.runner import _batch
    from dcgame.experiment.toml import load_study_file, parse_study

    data = dict(load_study_file(study_file))
    table = remedies_from_table(data.pop("remedies"))
    config = parse_study(data)
    sweep, design = remedies_sweep(config, table, ["fixed_beta1", "H40_beta1"], (1018, 1019, 1020))
    names = {"none": "none @ H40_beta1", "dither": "dither(sigma=0.3) @ H40_beta1"}
    direct = {}
    for key, name in names.items():
        scenario = next(s for s in sweep.scenarios if s.name == name)
        batch, labels = _batch(sweep, [scenario])
        extra = {"excitation": Dither(sigma=0.3)} if key == "dither" else {}
        out = simulate(sweep.model, batch, metrics=CostMetrics(threshold=0.99), kernel="scalar", **extra)
        direct[key] = (labels, out)
    labels, base = direct["none"]
    J0 = base.J_total[labels["r_s"].to_numpy() == 0.25]
    L0 = base.extra["lq_cost"][labels["r_s"].to_numpy() == 0.25]
    labels, dith = direct["dither"]
    for r_s in (0.25, 4.0):
        at = labels["r_s"].to_numpy() == r_s
        s = outcome.summary
        sel = (s["remedy"] == "dither") & (s["params"] == "sigma=0.3") & (s["schedule"] == "H40_beta1")
        row = s[sel & (s["r_s"] == r_s)].iloc[0]
        assert row["state_cost_median"] == np.median(100 * (dith.J_total[at] / J0))
        assert row["lq_cost_median"] == np.median(100 * (dith.extra["lq_cost"][at] / L0))
        extra_lq = 100 * ((dith.extra["lq_cost"][at] - base.extra["lq_cost"][at]) / L0)
        assert row["extra_lq_median"] == pytest.approx(np.median(extra_lq), rel=1e-12)
        assert row["probe_energy_median"] == np.median(dith.extra["probe_energy"][at])
        ok = dith.failed_switches[at] == 0
        assert row["delay_median"] == np.median(dith.aggregate_delay[at][ok])
        n_switches = dith.n_switches[at]
        assert row["missed_share"] == dith.failed_switches[at].sum() / n_switches.sum()
        assert row["false_alarms_per_1000"] == 1000 * dith.extra["n_false_alarms"][at].sum() / (
            120 * at.sum()
        )
        assert row["n_diverged"] == 0


def test_remedy_free_rows_equal_the_papers_part2_rows():
    """The default study's remedy-free rows on the paper plant are the paper's Part II rows
    (tests/fixtures/regression, seeds 1018–1037), J_total and relative cost bit for bit."""
    fixture = pd.read_csv(
        Path(__file__).parent / "fixtures" / "regression" / "reproduce_mc20" / "part2_runs.csv"
    )
    zero = {"name": "dither", "remedy": "dither", "params": {"sigma": 0.0}}
    table = remedies_from_table([{"name": "none", "remedy": "none"}, zero])
    from dcgame.experiment.presets import paper_study

    config = paper_study(20)
    sweep, design = remedies_sweep(config, table, ["fixed_beta1", "H200_beta1"], tuple(range(1018, 1038)))
    from dcgame.experiment.runner import run_campaign
    from dcgame.remedies.tables import remedies_runs

    result = run_campaign(dataclasses.replace(sweep, kernel="scalar"), None, progress=False, announce=None)
    runs = remedies_runs(result.runs, result.delays, design, baseline_r_s=0.25, horizon=600)
    for remedy in ("none", "dither"):
        for scenario in ("fixed_beta1", "H200_beta1"):
            ours = runs[(runs["remedy"] == remedy) & (runs["schedule"] == scenario)].reset_index(drop=True)
            paper = fixture[fixture["scenario"] == scenario].reset_index(drop=True)
            assert len(ours) == len(paper) == 140
            assert ours["seed"].tolist() == paper["seed"].tolist()
            assert ours["J_total"].to_numpy().tobytes() == paper["J_total"].to_numpy().tobytes()
            assert (
                ours["state_cost_pct"].to_numpy().tobytes() == paper["relative_cost_pct"].to_numpy().tobytes()
            )
            np.testing.assert_array_equal(
                ours["aggregate_delay"].to_numpy(), paper["aggregate_delay"].to_numpy()
            )


# ----------------------------------------------------------------------------- refusals


def _bad(tmp_path, remedies_text: str, plant: str = PLANT) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(plant + remedies_text)
    return path


_NILPOTENT = {  # nilpotent modes, no input: every belief-averaged model is stable, but swapping is not
    "A = [[1.04, 0.10, 0.0], [0.0, 0.96, 0.08], [0.0, 0.0, 0.90]]": "A = [[0, 1.8, 0], [0, 0, 0], [0, 0, 0]]",
    "A = [[1.24, 0.12, 0.0], [0.0, 1.14, 0.11], [0.0, 0.0, 0.96]]": "A = [[0, 0, 0], [1.8, 0, 0], [0, 0, 0]]",
    "B = [[1.00], [0.35], [0.15]]": "B = [[0.0], [0.0], [0.0]]",
    "B = [[0.6500], [0.2275], [0.0975]]": "B = [[0.0], [0.0], [0.0]]",
    "C = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]": "C = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
    "C = [[0.86, 0.0, 0.0], [0.0, 0.0, 0.9]]": "C = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
}
NILPOTENT = PLANT
for _old, _new in _NILPOTENT.items():
    NILPOTENT = NILPOTENT.replace(_old, _new)

NONE = '[[remedies]]\nname = "none"\nremedy = "none"\n'


def _entry(name: str, remedy: str, line: str) -> str:
    return NONE + f'[[remedies]]\nname = "{name}"\nremedy = "{remedy}"\n{line}\n'


@pytest.mark.parametrize(
    ("text", "plant", "message"),
    [
        (_entry("d", "dither", "params = {sigma = -0.5}"), PLANT,
         "remedies[1]: dither.sigma: expected a non-negative number, got -0.5"),
        (_entry("a", "active_design", "grid = {delta_max = [0.1, -0.1]}"), PLANT,
         "remedies[1]: active_design.delta_max: expected a non-negative number, got -0.1"),
        (_entry("m", "mjls", "params = {transition = [[0.9, 0.0], [0.5, 0.5]]}"),
         PLANT, "remedies[1]: mjls.transition: row 0 sums to 0.9, expected 1"),
        (_entry("m", "mjls", "params = {transition = [[0.0, 1.0], [1.0, 0.0]]}"),
         NILPOTENT, "remedies[1] (m(transition=[[0,1],[1,0]])): mjls: the coupled Riccati equations have no "
                    "mean-square stabilising solution"),
        (_entry("d", "ditherr", ""), PLANT,
         "remedies[1].remedy: unknown excitation 'ditherr' (did you mean 'dither'?)"),
    ],
)  # fmt: skip
def test_bad_parameters_are_refused_before_any_work(tmp_path, capsys, text, plant, message):
    out = tmp_path / "out"
    code = main(["remedies", "--study", str(_bad(tmp_path, text, plant)), "--out", str(out), "--mc", "2"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"dcgame remedies: error: {message}"), err
    assert not out.exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--mc", "0"], "argument --mc: expected a positive integer, got '0'"),
    (["--seed-start", "-1"], "argument --seed-start: expected an integer >= 0, got '-1'"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers: the Dask cluster decides"),
])  # fmt: skip
def test_bad_options_are_refused(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    try:
        code = main(["remedies", "--out", str(out), *argv])
    except SystemExit as exc:  # argparse's one-line usage error
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err, err
    assert not out.exists()


# ----------------------------------------------------------------------------- resume


def test_resume_after_interruption_equals_an_uninterrupted_run(outcome, study_file, tmp_path):
    out = tmp_path / "resumed"
    calls = []

    def stop_in_the_second_chunk(steps: int) -> None:
        calls.append(steps)
        if sum(calls) > 2 * 24 * 120:  # past the first chunk (2 seeds x 24 scenario-r_s x T)
            raise KeyboardInterrupt

    with pytest.raises(CampaignInterrupted) as info:
        remedies(out, study=str(study_file), n_seeds=3, progress=stop_in_the_second_chunk, chunk_size=2)
    assert info.value.chunks_done == 1 and not (out / "manifest.json").exists()
    resumed = remedies(out, study=str(study_file), n_seeds=3, progress=False, chunk_size=2)
    assert resumed.chunks_reused == 1
    pd.testing.assert_frame_equal(resumed.runs, outcome.runs)
    assert (out / "remedies_summary.csv").read_bytes() == (outcome.out / "remedies_summary.csv").read_bytes()
    assert (out / "remedies_runs.parquet").read_bytes() == (
        outcome.out / "remedies_runs.parquet"
    ).read_bytes()


def test_mjls_rows_use_the_mjls_law(outcome):
    """A control-law remedy changes the input: MJLS rows differ from the remedy-free ones."""
    free = _rows(outcome.runs, "none", "")
    mjls = _rows(outcome.runs, "mjls_map", "transition=[[0.975,0.025],[0.025,0.975]], use=map")
    assert len(mjls) == 12 and not np.array_equal(free["J_total"], mjls["J_total"])
    assert MarkovJumpLQR(transition=[[0.975, 0.025], [0.025, 0.975]], use="map")  # the parameters parse


def test_dcgame_run_refuses_a_remedies_table(capsys):
    example = Path(__file__).resolve().parents[1] / "examples" / "remedies.toml"
    assert main(["run", str(example), "--check"]) == 2
    err = capsys.readouterr().err
    expected = "remedies: a [[remedies]] table is run by `dcgame remedies --study FILE`, not here"
    assert err == f"dcgame run: error: {expected}\n"


# ----------------------------------------------------------------------------- the output folder (issue 33)


def test_the_same_finished_remedies_run_is_complete_and_another_is_refused(outcome, study_file):
    from dcgame.errors import DcgameError

    before = {p.name: p.read_bytes() for p in outcome.out.iterdir()}
    again = remedies(
        outcome.out, study=str(study_file), n_seeds=3, progress=False, figures=True, chunk_size=2
    )
    assert again.complete and again.files == []
    with pytest.raises(DcgameError, match=r"^--out: .* holds a different finished run \(manifest\.json: "):
        remedies(outcome.out, study=str(study_file), n_seeds=2, progress=False, figures=True, chunk_size=2)
    assert {p.name: p.read_bytes() for p in outcome.out.iterdir()} == before
