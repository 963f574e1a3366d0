"""``dcgame reproduce`` end to end (in-process and ``python -m dcgame``), bad input, atomic writes."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame.cli import main
from dcgame.commands.reproduce import reproduce
from dcgame.errors import DcgameError
from dcgame.experiment.presets import part1_scenarios, part1_sweep, part2_scenarios, part2_sweep
from dcgame.experiment.runner import run_sweep
from dcgame.io import atomic_open, prepare_output_dir, read_csv, write_csv, write_json
from dcgame.model import paper_model
from dcgame.schedules import switch_times

TABLE_COLUMNS = {
    "part1_costs.csv": "scenario,schedule,H,beta,r_s,J_total,relative_cost_pct,aggregate_delay,E_pi,E_K",
    "part1_delays.csv": "scenario,beta,H,r_s,switch_time,direction,delay,failed,outcome",
    "part2_runs.csv": "seed,scenario,beta,H,r_s,J_total,relative_cost_pct,aggregate_delay,failed_switches",
    "part2_summary.csv": (
        "scenario,r_s,n_seeds,cost_q25,cost_median,cost_q75,delay_q25,delay_median,delay_q75,delay_failures,"
        "cost_median_ci_low,cost_median_ci_high,delay_median_ci_low,delay_median_ci_high,"
        "reversal_seeds,reversal_share,reversal_share_ci_low,reversal_share_ci_high,"
        "switches,runs_without_switch,detected_share,preheld_share,missed_share,"
        "switch_delay_q25,switch_delay_median,switch_delay_q75,false_alarms_per_1000,arl0,reversal_share_noise"
    ),
}
PARQUET = {"part2_runs.parquet", "part2_delays.parquet"}
FIGURES = {"figure_part1.png", "figure_part1.pdf", "figure_part2.png", "figure_part2.pdf"}
PART1_NAMES = [
    "fixed_beta1",
    "H200_beta1",
    "H200_beta4",
    "H200_beta6",
    "H200_beta8",
    "H260_beta1",
    "H300_beta1",
]
PART2_NAMES = PART1_NAMES[:5]
R_S = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0]


def _run_cli(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "dcgame", *args], capture_output=True, text=True, timeout=120, check=False
    )


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """One in-process run with --mc 2 --no-figures, shared by the checks below."""
    out = tmp_path_factory.mktemp("cli") / "results"
    status = main(["reproduce", "--out", str(out), "--mc", "2", "--no-figures"])
    return status, out


def test_files_and_exact_columns(reproduced):
    status, out = reproduced
    assert status == 0
    assert {p.name for p in out.iterdir()} == {*TABLE_COLUMNS, *PARQUET, "manifest.json"}
    for name, header in TABLE_COLUMNS.items():
        first_line = (out / name).read_text().splitlines()[0]
        assert first_line == header, name


def test_table_rows_and_labels(reproduced):
    _, out = reproduced
    costs = read_csv(out / "part1_costs.csv")
    assert len(costs) == 7 * 7
    assert list(dict.fromkeys(costs["scenario"])) == PART1_NAMES
    assert sorted(set(costs["r_s"])) == R_S
    fixed = costs[costs["scenario"] == "fixed_beta1"]
    assert set(fixed["schedule"]) == {"fixed"} and fixed["H"].isna().all()
    assert set(costs.loc[costs["scenario"] != "fixed_beta1", "schedule"]) == {"periodic"}
    # the raw text has an empty H field for the fixed schedule
    assert (out / "part1_costs.csv").read_text().splitlines()[1].startswith("fixed_beta1,fixed,,1.0,0.25,")
    base = costs[costs["r_s"] == 0.25]
    np.testing.assert_allclose(base["relative_cost_pct"], 100.0, rtol=1e-14)
    # a fixed schedule has no switch, so no delay: empty, never 0
    assert costs.loc[costs["scenario"] == "fixed_beta1", "aggregate_delay"].isna().all()

    delays = read_csv(out / "part1_delays.csv")
    expected_switches = {s.name: switch_times(s.schedule.modes(600)) for s in part1_scenarios()}
    assert len(delays) == 7 * sum(len(t) for t in expected_switches.values())
    for name, times in expected_switches.items():
        for r in R_S:
            rows = delays[(delays["scenario"] == name) & (delays["r_s"] == r)]
            np.testing.assert_array_equal(rows["switch_time"], times)
    assert set(delays["direction"]) == {"0->1", "1->0"}
    np.testing.assert_array_equal(delays["failed"], delays["delay"].isna())

    runs = read_csv(out / "part2_runs.csv")
    assert len(runs) == 2 * 5 * 7
    assert sorted(set(runs["seed"])) == [1018, 1019]
    assert list(dict.fromkeys(runs["scenario"])) == PART2_NAMES


def test_summary_is_consistent_with_the_runs(reproduced):
    _, out = reproduced
    runs = read_csv(out / "part2_runs.csv")
    summary = read_csv(out / "part2_summary.csv")
    assert len(summary) == 5 * 7
    for _, row in summary.iterrows():
        group = runs[(runs["scenario"] == row["scenario"]) & (runs["r_s"] == row["r_s"])]
        assert row["n_seeds"] == len(group) == 2
        cost = group["relative_cost_pct"].to_numpy()
        np.testing.assert_allclose(
            [row["cost_q25"], row["cost_median"], row["cost_q75"]],
            np.percentile(cost, [25, 50, 75]),
            rtol=1e-14,
        )
        delay = group["aggregate_delay"].to_numpy()
        switched = row["scenario"] != "fixed_beta1"  # the fixed schedule has no switch to fail
        assert row["delay_failures"] == (int(np.sum(np.isnan(delay))) if switched else 0)
        assert row["switches"] == (2 * len(group) if switched else 0)  # H = 200: switches at 200 and 400
        if switched:
            shares = row["detected_share"] + row["preheld_share"] + row["missed_share"]
            assert shares == pytest.approx(1.0, abs=1e-15)
        else:
            assert np.isnan(row["delay_median"]) and np.isnan(row["switch_delay_median"])
        ok = delay[~np.isnan(delay)]
        if ok.size:
            np.testing.assert_allclose(row["delay_median"], np.median(ok), rtol=1e-14)
        else:
            assert np.isnan(row["delay_median"])


def test_csv_keeps_full_precision(reproduced):
    _, out = reproduced
    costs = read_csv(out / "part1_costs.csv")
    direct = run_sweep(part1_sweep()).runs
    np.testing.assert_array_equal(costs["J_total"].to_numpy(), direct["J_total"].to_numpy())
    np.testing.assert_array_equal(costs["E_K"].to_numpy(), direct["E_K"].to_numpy())


def test_manifest_holds_the_full_configuration(reproduced):
    _, out = reproduced
    manifest = json.loads((out / "manifest.json").read_text())
    model = paper_model()
    resolved = manifest["resolved"]
    np.testing.assert_array_equal(resolved["model"]["A"], model.A)
    np.testing.assert_array_equal(resolved["model"]["likelihood_cov"], model.likelihood_cov)
    parts = {p["name"]: p for p in resolved["parts"]}
    assert parts["part1"]["seeds"] == [1]
    assert parts["part2"]["seeds"] == [1018, 1019]
    assert parts["part2"]["scenarios"] == PART2_NAMES
    assert resolved["r_s"] == R_S and resolved["baseline_r_s"] == 0.25
    assert resolved["horizon"] == 600
    assert resolved["detector"] == {
        "floor": 1e-12, "threshold": 0.99, "initial_weight": 0.6, "transition": None,
    }  # fmt: skip
    assert [s["name"] for s in resolved["scenarios"]] == PART1_NAMES
    assert resolved["scenarios"][1]["schedule"] == {"kind": "periodic", "H": 200, "cycle": [0, 1]}
    assert manifest["versions"]["numpy"] == np.__version__
    assert manifest["versions"]["pandas"] == pd.__version__
    assert manifest["command"] == ["dcgame", "reproduce", "--out", str(out), "--mc", "2",
                                   "--seed-start", "1018", "--no-figures"]  # fmt: skip
    assert manifest["elapsed_s"] > 0
    assert set(manifest["files"]) == {*TABLE_COLUMNS, *PARQUET}


def test_stdout_summary_names_the_folder_and_the_reversal(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["reproduce", "--out", str(out), "--mc", "2", "--no-figures", "--seed-start", "5"]) == 0
    text = capsys.readouterr().out
    assert str(out) in text
    for name in PART1_NAMES[1:]:
        assert any(line.strip().startswith(f"{name}: ") for line in text.splitlines()), name
    assert "reverses at r_s" in text or "no reversal" in text
    assert sorted(set(read_csv(out / "part2_runs.csv")["seed"])) == [5, 6]


def test_chunked_part2_equals_one_batch():
    from dcgame.experiment.runner import run_campaign

    sweep = part2_sweep(3, seed_start=2000)
    whole = run_sweep(sweep)
    done = []
    chunked = run_campaign(sweep, None, chunk_size=2, progress=done.append, announce=None)
    assert sum(done) == 3 * 35 * 600  # trajectory-steps
    pd.testing.assert_frame_equal(chunked.runs, whole.runs, check_exact=True)
    pd.testing.assert_frame_equal(chunked.delays, whole.delays, check_exact=True)


def test_subprocess_with_figures(tmp_path):
    out = tmp_path / "with figures"
    proc = _run_cli(["reproduce", "--out", str(out), "--mc", "2"])
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in out.iterdir()} == {*TABLE_COLUMNS, *PARQUET, *FIGURES, "manifest.json"}
    for name in ("figure_part1.png", "figure_part2.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width = int.from_bytes(data[16:20], "big")
        assert 1200 <= width <= 1600  # ~7 in at dpi 200: two-column paper width
    for name in ("figure_part1.pdf", "figure_part2.pdf"):
        assert (out / name).read_bytes()[:5] == b"%PDF-"
    assert "Traceback" not in proc.stderr
    assert str(out) in proc.stdout


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>") for p in folder.rglob("*")
    }


def _assert_one_line_error(stderr: str, *fragments: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--bogus"], ["unrecognized arguments: --bogus"]),
        (["--mc", "-1"], ["--mc", "positive integer", "'-1'"]),
        (["--mc", "0"], ["--mc", "positive integer", "'0'"]),
        (["--mc", "two"], ["--mc", "positive integer"]),
        (["--seed-start", "-3"], ["--seed-start", ">= 0"]),
    ],
)
def test_bad_options_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, args, fragments):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--out", str(out), "--no-figures", *args])
    assert exc.value.code == 2
    _assert_one_line_error(capsys.readouterr().err, *fragments)
    assert list(tmp_path.iterdir()) == []


def test_bad_option_via_subprocess(tmp_path):
    proc = _run_cli(["reproduce", "--out", str(tmp_path / "x"), "--mc", "-1"])
    assert proc.returncode == 2
    _assert_one_line_error(proc.stderr, "--mc")
    assert proc.stdout == "" and list(tmp_path.iterdir()) == []


def test_output_path_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "results"
    target.write_text("precious")
    assert main(["reproduce", "--out", str(target), "--mc", "2", "--no-figures"]) == 2
    captured = capsys.readouterr()
    _assert_one_line_error(captured.err, "--out", "is a file")
    assert captured.out == ""
    assert target.read_text() == "precious" and [p.name for p in tmp_path.iterdir()] == ["results"]
    proc = _run_cli(["reproduce", "--out", str(target), "--mc", "2", "--no-figures"])
    assert proc.returncode == 2
    _assert_one_line_error(proc.stderr, "--out", "is a file")


def test_output_path_under_a_file(tmp_path, capsys):
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    before = _snapshot(tmp_path)
    assert main(["reproduce", "--out", str(blocker / "sub" / "results"), "--mc", "2", "--no-figures"]) == 2
    _assert_one_line_error(capsys.readouterr().err, "--out", "cannot create folder")
    assert _snapshot(tmp_path) == before


def test_unwritable_folder(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(stat.S_IRUSR | stat.S_IXUSR)  # 0o500
    try:
        probe = locked / "probe"
        try:
            probe.write_text("x")
        except PermissionError:
            pass
        else:
            probe.unlink()
            pytest.skip("running as a user (root) who can write into a 0o500 folder")
        assert main(["reproduce", "--out", str(locked), "--mc", "2", "--no-figures"]) == 2
        _assert_one_line_error(capsys.readouterr().err, "--out", "not writable")
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(stat.S_IRWXU)


def test_failed_run_leaves_no_manifest(tmp_path, monkeypatch):
    import dcgame.experiment.runner as runner

    out = tmp_path / "res"
    out.mkdir()
    write_json({"old": True}, out / "manifest.json")

    def broken_run_sweep(sweep, progress=None):
        raise RuntimeError("worker lost")

    monkeypatch.setattr(runner, "run_sweep", broken_run_sweep)
    with pytest.raises(DcgameError, match="holds a different finished run"):  # kept: not this run's
        reproduce(out, n_seeds=1, figures=False, progress=False)
    assert (out / "manifest.json").exists()
    with pytest.raises(RuntimeError, match="worker lost"):  # replaced: removed before the work
        reproduce(out, n_seeds=1, figures=False, progress=False, overwrite=True)
    assert not (out / "manifest.json").exists()
    assert not [p for p in out.rglob("*") if p.is_file() and p.suffix in (".csv", ".json", ".png")
                and p.parent == out]  # fmt: skip


def test_atomic_writes_leave_old_file_and_no_temporary_on_error(tmp_path):
    target = tmp_path / "table.csv"
    write_csv(pd.DataFrame({"a": [1.0, np.nan], "b": pd.array([3, None], dtype="Int64")}), target)
    assert target.read_text() == "a,b\n1.0,3\n,\n"
    with pytest.raises(ZeroDivisionError), atomic_open(target) as handle:
        handle.write("half a table")
        1 / 0  # noqa: B018
    assert target.read_text() == "a,b\n1.0,3\n,\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]


def test_write_json_is_strict_and_converts_numpy(tmp_path):
    path = write_json(
        {"x": np.float64(np.nan), "y": np.arange(3), "z": (np.int64(2), True)}, tmp_path / "m.json"
    )
    assert json.loads(path.read_text()) == {"x": None, "y": [0, 1, 2], "z": [2, True]}


def test_prepare_output_dir_creates_parents(tmp_path, monkeypatch):
    folder = prepare_output_dir(tmp_path / "a" / "b")
    assert folder.is_dir() and list(folder.iterdir()) == []
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x").write_text("")
    with pytest.raises(DcgameError, match="--where: 'x' is a file"):
        prepare_output_dir("x", option="--where")


def test_part2_scenarios_are_the_first_five_of_part1():
    assert [s.name for s in part2_scenarios()] == PART2_NAMES


def test_figures_mark_failed_detections_and_fit_paper_width(reproduced):
    from dcgame.plotting import figure_part1, figure_part2

    _, out = reproduced
    costs = read_csv(out / "part1_costs.csv")
    delays = read_csv(out / "part1_delays.csv")
    summary = read_csv(out / "part2_summary.csv")
    failed = (costs["scenario"] == "H200_beta1") & (costs["r_s"] >= 8)
    costs.loc[failed, "aggregate_delay"] = np.nan
    lost = (summary["scenario"] == "H200_beta4") & (summary["r_s"] == 16)
    summary.loc[lost, ["delay_q25", "delay_median", "delay_q75"]] = np.nan
    summary.loc[lost, "delay_failures"] = 2

    fig1 = figure_part1(costs, delays)
    _, ax_b = fig1.axes
    crosses = [line for line in ax_b.lines if line.get_marker() == "x" and len(line.get_xdata())]
    assert len(crosses) == 1 and sorted(crosses[0].get_xdata()) == [8.0, 16.0]
    width, _ = fig1.get_size_inches()
    assert 6.5 <= width <= 7.5
    assert min(text.get_fontsize() for text in ax_b.get_xticklabels()) >= 7

    fig2 = figure_part2(summary)
    _, ax_b2, ax_c2 = fig2.axes  # (c): the reversal share, from the summary's extra columns
    assert [t.get_text() for t in ax_b2.texts] == ["2✗"]
    assert 6.5 <= fig2.get_size_inches()[0] <= 7.5
    assert ax_c2.get_ylim() == (0.0, 100.0)
    assert ax_b2.get_xscale() == "log" and fig2.axes[0].get_xscale() == "log"
    import matplotlib.pyplot as plt

    plt.close("all")


def test_parquet_round_trip_is_exact_and_atomic(tmp_path):
    from dcgame.io import write_parquet

    frame = pd.DataFrame({
        "seed": np.arange(5), "x": np.random.default_rng(0).standard_normal(5),
        "H": pd.array([None, 200, 200, 260, 300], dtype="Int64"), "name": list("abcde"),
    })  # fmt: skip
    path = write_parquet(frame, tmp_path / "runs.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(path), frame, check_exact=True)
    assert [p.name for p in tmp_path.iterdir()] == ["runs.parquet"]


def test_seeds_beyond_int64_are_refused_before_any_work(tmp_path, capsys):
    from dcgame.cli import main

    out = tmp_path / "never"
    assert main(["reproduce", "--out", str(out), "--seed-start", str(2**63 - 1), "--mc", "2"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"dcgame reproduce: error: --seed-start: the last seed {2**63} exceeds 2^63 - 1"
    )
    assert not out.exists()


def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    from dcgame.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["reproduce", "--out", "", "--mc", "1"]) == 2
    assert (
        capsys.readouterr().err.strip()
        == "dcgame reproduce: error: --out: expected a folder name, got an empty string"
    )
    assert list(tmp_path.iterdir()) == []
