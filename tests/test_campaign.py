"""The one runner (dcgame.experiment.runner): invariance to chunking/workers/Dask, resume, refusals."""

from __future__ import annotations

import fcntl
import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame import paper_model
from dcgame.errors import DcgameError
from dcgame.experiment import Scenario, Sweep, SweepResult, run_sweep
from dcgame.experiment.runner import (
    CAMPAIGN_FILE,
    CHUNK_DIR,
    LOCK_FILE,
    assemble,
    plan_chunks,
    run_campaign,
)
from dcgame.schedules import FixedSchedule, PeriodicSchedule

TESTS_DIR = Path(__file__).resolve().parent
SEEDS = tuple(range(1018, 1024))


def tiny_sweep(horizon: int = 60, seeds: tuple[int, ...] = SEEDS) -> Sweep:
    """Paper model, a fixed and a periodic (H = 20, β = 4) scenario, three r_s."""
    scenarios = (
        Scenario("fixed_beta1", FixedSchedule(0), 1.0),
        Scenario("H20_beta4", PeriodicSchedule(20), 4.0),
    )
    return Sweep(paper_model(), scenarios, (0.25, 1.0, 4.0), seeds, horizon, 0.25)


@pytest.fixture(scope="module")
def reference() -> SweepResult:
    return run_sweep(tiny_sweep())


def _assert_same(result: SweepResult, reference: SweepResult) -> None:
    pd.testing.assert_frame_equal(result.runs, reference.runs, check_exact=True)
    pd.testing.assert_frame_equal(result.delays, reference.delays, check_exact=True)


def _files(folder: Path) -> dict[str, bytes]:
    return {
        name: (folder / name).read_bytes() for name in ("campaign_runs.parquet", "campaign_delays.parquet")
    }


def _chunk_files(folder: Path) -> list[str]:
    return sorted(p.name for p in (folder / CHUNK_DIR).iterdir())


# --------------------------------------------------------------------------- invariance


def test_results_and_files_do_not_depend_on_chunk_size_or_workers(
    tmp_path: Path, reference: SweepResult
) -> None:
    outputs = {}
    for chunk_size, workers in [(1, 1), (3, 1), (6, 1), (2, 2)]:
        folder = tmp_path / f"c{chunk_size}w{workers}"
        result = run_campaign(tiny_sweep(), folder, chunk_size=chunk_size, workers=workers, progress=False)
        _assert_same(result, reference)
        assert result.n_chunks == -(-len(SEEDS) // chunk_size) and result.chunks_reused == 0
        assert len(_chunk_files(folder)) == 2 * result.n_chunks
        outputs[(chunk_size, workers)] = _files(folder)
    first = next(iter(outputs.values()))
    assert all(files == first for files in outputs.values())  # byte-identical assembled Parquet
    # The Parquet tables read back to the same frames.
    c1 = tmp_path / "c1w1"
    back = SweepResult(
        pd.read_parquet(c1 / "campaign_runs.parquet"), pd.read_parquet(c1 / "campaign_delays.parquet")
    )
    _assert_same(back, reference)


def test_tables_assembled_in_memory_equal_those_read_back_from_the_folder(
    tmp_path: Path, reference: SweepResult
) -> None:
    """A run assembles the chunks it computed from memory and reads back only reused ones: a
    rerun that reuses every chunk (all read back) gives the same frames, dtypes included."""
    first = run_campaign(tiny_sweep(), tmp_path / "c", chunk_size=2, progress=False)
    files = _files(tmp_path / "c")
    again = run_campaign(tiny_sweep(), tmp_path / "c", chunk_size=2, progress=False, announce=None)
    assert first.chunks_reused == 0 and again.chunks_reused == again.n_chunks
    _assert_same(first, reference)
    _assert_same(again, first)
    assert _files(tmp_path / "c") == files


def test_real_local_dask_cluster_gives_the_same_results(tmp_path: Path, reference: SweepResult) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR
    ) as cluster:
        address = cluster.scheduler_address
        defaults: list[bool] = []

        def no_default_client(steps: int) -> None:  # heard after each chunk, while the client is open
            try:
                distributed.default_client()
            except ValueError:  # "No clients found": the campaign's client is not the process default
                defaults.append(False)
            else:
                defaults.append(True)

        result = run_campaign(
            tiny_sweep(), tmp_path / "dask", chunk_size=1, scheduler=address, progress=no_default_client
        )
        _assert_same(result, reference)
        assert defaults == [False] * len(SEEDS)  # dask.compute elsewhere in the program is not redirected
        # The chunks ran on this scheduler (not on a cluster of the client's own), as tasks named
        # dcgame-chunk-<fingerprint>-<chunk>, whose prefix the dashboard shows
        assert set(cluster.scheduler.task_prefixes) == {"dcgame-chunk"}
        with distributed.Client(cluster, set_as_default=False) as client:
            assert len(client.scheduler_info()["workers"]) == 2
            again = run_campaign(
                tiny_sweep(), tmp_path / "client", chunk_size=4, scheduler=client, progress=False
            )
            assert client.status == "running"  # a client handed in is not closed
        _assert_same(again, reference)
    inline = run_campaign(tiny_sweep(), tmp_path / "inline", chunk_size=1, progress=False)
    assert _files(tmp_path / "dask") == _files(tmp_path / "inline") == _files(tmp_path / "client")
    assert inline.fingerprint == result.fingerprint


def test_dask_worker_with_several_threads_runs_chunks_safely(tmp_path: Path, reference: SweepResult) -> None:
    # Several chunks at once in the threads of one worker process: the kernels release the GIL and
    # keep no shared state, so the results are those of the single-threaded run.
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=3, processes=True, dashboard_address=":0", silence_logs=logging.ERROR
    ) as cluster:
        address = cluster.scheduler_address
        folder = tmp_path / "threads"
        result = run_campaign(tiny_sweep(), folder, chunk_size=1, scheduler=address, progress=False)
    _assert_same(result, reference)


# --------------------------------------------------------------------------- resume


_KILLED_CAMPAIGN = """
import signal, sys, time
# Ctrl-C as in a terminal, even when this test was started in the background of a
# non-interactive shell, whose children inherit SIGINT ignored.
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, {tests!r})
import dcgame.experiment.runner as campaign
from test_campaign import tiny_sweep

from pathlib import Path
real_run_sweep = campaign.run_sweep
chunks = Path({out!r}) / campaign.CHUNK_DIR

def slow_run_sweep(sweep, progress=None):
    # Slow chunks, so that the kill lands inside one; once a chunk is on disk, much slower, so
    # that the kill lands inside the next one however late the test (on a loaded machine)
    # notices the first.
    time.sleep(120 if any(chunks.glob("*.runs.parquet")) else 0.3)
    return real_run_sweep(sweep, progress=progress)

campaign.run_sweep = slow_run_sweep
campaign.run_campaign(tiny_sweep(), {out!r}, chunk_size=1, progress=False)
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_resume_after_a_kill_in_the_middle_of_a_chunk(
    tmp_path: Path, reference: SweepResult, sig: int
) -> None:
    out = tmp_path / "killed"
    code = textwrap.dedent(_KILLED_CAMPAIGN.format(tests=str(TESTS_DIR), out=str(out)))
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300  # a cold kernel cache compiles first (60–80 s when loaded)
        while not list((out / CHUNK_DIR).glob("*.runs.parquet")):
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no chunk written within 300 s"
            time.sleep(0.01)
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    finished = sorted(p.name for p in (out / CHUNK_DIR).glob("*.runs.parquet"))
    assert 1 <= len(finished) < len(SEEDS)
    assert not (out / "campaign_runs.parquet").exists()

    seen: list[int] = []
    resumed = run_campaign(tiny_sweep(), out, chunk_size=1, progress=seen.append)
    _assert_same(resumed, reference)
    assert resumed.chunks_reused == len(finished)
    per_seed = 2 * 3 * 60  # trajectory-steps: scenarios x r_s x horizon
    assert seen[0] == len(finished) * per_seed and sum(seen) == len(SEEDS) * per_seed
    assert _chunk_files(out) == sorted(f"{c.name}.{k}.parquet" for c in plan_chunks(SEEDS, 1)
                                       for k in ("runs", "delays"))  # fmt: skip
    clean = run_campaign(tiny_sweep(), tmp_path / "clean", chunk_size=1, progress=False)
    assert _files(out) == _files(tmp_path / "clean")
    assert (out / CAMPAIGN_FILE).read_bytes() == (tmp_path / "clean" / CAMPAIGN_FILE).read_bytes()
    assert clean.fingerprint == resumed.fingerprint


def test_leftover_temporary_files_are_not_taken_for_chunks(tmp_path: Path, reference: SweepResult) -> None:
    out = tmp_path / "c"
    first = run_campaign(tiny_sweep(), out, chunk_size=2, progress=False)
    chunk = plan_chunks(SEEDS, 2)[1]
    (out / CHUNK_DIR / f"{chunk.name}.runs.parquet").unlink()
    # What a kill during the write of that chunk leaves: a half-written temporary file.
    leftover = out / CHUNK_DIR / f".{chunk.name}.runs.parquet.k3j2h1.tmp"
    leftover.write_bytes(b"PAR1 half a file")
    again = run_campaign(tiny_sweep(), out, chunk_size=2, progress=False)
    _assert_same(again, reference)
    assert again.chunks_reused == first.n_chunks - 1
    assert not leftover.exists()
    assert not [p for p in (out / CHUNK_DIR).iterdir() if p.name.startswith(".")]


def test_a_damaged_chunk_file_is_reported_not_mixed_in(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    bad = out / CHUNK_DIR / f"{plan_chunks(SEEDS, 3)[0].name}.runs.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(
        DcgameError, match=rf"^{bad}: cannot read this campaign file .*delete it to recompute$"
    ):
        run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)


# --------------------------------------------------------------------------- refusals and checks


def test_a_different_configuration_in_the_same_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    stored = (out / CAMPAIGN_FILE).read_bytes()
    with pytest.raises(DcgameError) as err:
        run_campaign(tiny_sweep(horizon=80), out, chunk_size=3, progress=False)
    assert str(err.value) == (
        f"{out}: holds a campaign with a different configuration (horizon (60 in the folder, 80 requested)); "
        f"use another folder, or delete {CAMPAIGN_FILE} and {CHUNK_DIR}/ there to start over"
    )
    with pytest.raises(DcgameError, match=r"chunk_size \(3 in the folder, 2 requested\)"):
        run_campaign(tiny_sweep(), out, chunk_size=2, progress=False)
    with pytest.raises(
        DcgameError, match=r"seeds \(6 seeds 1018\.\.1023 in the folder, 8 seeds 1018\.\.1025 requested\)"
    ):
        run_campaign(tiny_sweep(seeds=tuple(range(1018, 1026))), out, chunk_size=3, progress=False)
    other = Sweep(paper_model(), tiny_sweep().scenarios[:1], (0.25, 1.0, 4.0), SEEDS, 60, 0.25)
    with pytest.raises(DcgameError, match=r"different configuration \(scenarios\)"):
        run_campaign(other, out, chunk_size=3, progress=False)
    assert (out / CAMPAIGN_FILE).read_bytes() == stored
    config = json.loads(stored)["config"]
    assert config["seeds"] == list(SEEDS) and config["horizon"] == 60 and config["chunk_size"] == 3


def test_chunks_without_a_campaign_file_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    (out / CAMPAIGN_FILE).unlink()
    with pytest.raises(DcgameError, match=r"chunks/ holds chunk files .* but there is no campaign\.json"):
        run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)


def test_a_folder_in_use_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "c"
    out.mkdir()
    with open(out / LOCK_FILE, "a") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(DcgameError, match=rf"^{out}: another campaign is running in this folder$"):
            run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)


def test_bad_arguments_write_nothing(tmp_path: Path) -> None:
    out = tmp_path / "never"
    cases = [
        ({"chunk_size": 0}, "chunk_size: expected a positive integer, got 0"),
        ({"workers": 0}, "workers: expected a positive integer, got 0"),
        ({"workers": 2, "scheduler": "tcp://127.0.0.1:1"}, "workers: the Dask cluster decides the workers"),
        ({"scheduler": " "}, "scheduler: expected a Dask scheduler address"),
        ({"tables_prefix": "a/b"}, "tables_prefix: expected a file-name prefix"),
    ]
    for kwargs, message in cases:
        with pytest.raises(DcgameError, match=f"^{message}"):
            run_campaign(tiny_sweep(), out, progress=False, **kwargs)
    with pytest.raises(DcgameError, match="^seeds: seed 1018 appears twice"):
        run_campaign(tiny_sweep(seeds=(1018, 1019, 1018)), out, progress=False)
    assert not out.exists()


def test_assembly_detects_a_lost_or_doubly_counted_seed(reference: SweepResult) -> None:
    sweep = tiny_sweep()
    parts = [run_sweep(sweep.with_seeds(c.seeds)) for c in plan_chunks(SEEDS, 2)]
    _assert_same(assemble(parts[::-1], sweep), reference)  # order of arrival does not matter
    with pytest.raises(DcgameError, match=r"^campaign: seed 1020 is missing \(2 missing seeds\)$"):
        assemble([parts[0], parts[2]], sweep)
    with pytest.raises(
        DcgameError, match=r"^campaign: seed 1018 has 12 rows, expected 6 \(counted twice\?\)$"
    ):
        assemble([parts[0], *parts], sweep)


# --------------------------------------------------------------------------- dcgame reproduce


def test_reproduce_resumes_part2_after_a_crash_and_matches_a_clean_run(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    import dcgame.experiment.runner as campaign
    from dcgame.cli import main

    real_run_sweep = campaign.run_sweep
    calls = {"n": 0}

    def crashing_run_sweep(sweep: Sweep, progress=None) -> SweepResult:
        if len(sweep.scenarios) != 5:  # Part I, or a one-trajectory compilation warm-up
            return real_run_sweep(sweep, progress=progress)
        calls["n"] += 1
        if calls["n"] == 3:  # the third Part II chunk: the "machine" goes down
            raise KeyboardInterrupt
        return real_run_sweep(sweep, progress=progress)

    out = tmp_path / "resumed"
    args = ["reproduce", "--out", str(out), "--mc", "6", "--chunk-size", "2", "--no-figures"]
    monkeypatch.setattr(campaign, "run_sweep", crashing_run_sweep)
    assert main(args) == 130
    err = capsys.readouterr().err
    assert (
        f"interrupted: 2 of 3 chunks of this part are kept under {out}/; run `dcgame reproduce --out {out} "
        in err
    )
    assert "again to resume" in err
    chunks = sorted(p.name for p in (out / "part2_campaign" / CHUNK_DIR).glob("*.runs.parquet"))
    assert chunks == ["chunk000000_seeds1018-1019.runs.parquet", "chunk000001_seeds1020-1021.runs.parquet"]
    assert not (out / "manifest.json").exists()
    calls["n"] = -100  # no more crashes
    assert main(args) == 0
    assert calls["n"] == -100 + 1  # only the missing chunk ran
    monkeypatch.setattr(campaign, "run_sweep", real_run_sweep)
    clean = tmp_path / "clean"
    assert main(["reproduce", "--out", str(clean), "--mc", "6", "--workers", "2", "--no-figures"]) == 0
    for name in ("part2_runs.csv", "part2_summary.csv", "part1_costs.csv"):
        assert (out / name).read_bytes() == (clean / name).read_bytes(), name
    assert not (out / "part2_campaign").exists()  # removed once the run is complete


def test_reproduce_refuses_workers_with_a_scheduler_and_writes_nothing(tmp_path: Path, capsys) -> None:
    from dcgame.cli import main

    out = tmp_path / "never"
    assert main(["reproduce", "--out", str(out), "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dcgame reproduce: error: --workers: the Dask cluster decides the workers; "
                   "do not combine with --scheduler"]  # fmt: skip
    assert not out.exists()


def test_a_campaign_that_finished_no_chunk_may_be_replaced(tmp_path: Path) -> None:
    # An earlier run that stopped before its first chunk left only campaign.json: nothing can be
    # mixed in, so another configuration may start there (with chunks present it is refused, above).
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    for chunk in (out / CHUNK_DIR).glob("*.parquet"):
        chunk.unlink()
    result = run_campaign(tiny_sweep(horizon=80), out, chunk_size=3, progress=False)
    assert json.loads((out / CAMPAIGN_FILE).read_text())["config"]["horizon"] == 80
    assert result.chunks_reused == 0


def test_reproduce_checks_the_scheduler_before_any_work(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    from dcgame.experiment.runner import check_scheduler

    # Nothing listens on port 1: distributed gives up after the timeout with an OSError, whose
    # type the message names (the only detail it keeps of distributed's long text).
    with pytest.raises(
        DcgameError, match=r"^--scheduler: cannot reach a Dask scheduler at 'tcp://127.0.0.1:1' \(OSError\)$"
    ):
        check_scheduler("tcp://127.0.0.1:1", timeout_s=1.0)


# --------------------------------------------------------------------------- dcgame run

_RUN_SEEDS = 10


def _run_study_file(tmp_path: Path, horizon: int = 2500) -> Path:
    """The paper plant, a fixed and a periodic scenario, three r_s, ten seeds: ten chunks of one seed."""
    from dcgame.experiment.presets import paper_study_data
    from dcgame.experiment.toml import dumps_toml

    data = paper_study_data()
    data.update(horizon=horizon, outputs={"columns": "extended", "figures": False})
    data["controller"] = {"r_s": [0.25, 1.0, 4.0], "baseline_r_s": 0.25}
    data["schedules"] = [{"name": "fixed", "kind": "fixed", "mode": "nominal"},
                         {"name": "H50", "kind": "periodic", "H": 50}]  # fmt: skip
    data["scenarios"] = [{"schedule": "fixed", "beta": 1}, {"schedule": "H50", "beta": 4}]
    data["parts"] = [
        {"name": "mc", "seeds": {"start": 1018, "count": _RUN_SEEDS}, "tables": ["runs", "summary", "delays"]}
    ]
    path = tmp_path / "study.toml"
    path.write_text(dumps_toml(data))
    return path


def _tables(folder: Path) -> dict[str, bytes]:
    return {name: (folder / name).read_bytes() for name in ("mc_runs.csv", "mc_summary.csv", "mc_delays.csv")}


def test_run_with_workers_killed_half_way_resumes_to_identical_tables(tmp_path: Path, capsys) -> None:
    from dcgame.cli import main

    study = _run_study_file(tmp_path)
    out = tmp_path / "killed"
    args = ["run", str(study), "--out", str(out), "--workers", "2", "--chunk-size", "1", "--no-figures"]
    proc = subprocess.Popen([sys.executable, "-m", "dcgame", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)  # fmt: skip
    chunk_dir = out / "mc_campaign" / CHUNK_DIR
    try:
        deadline = time.monotonic() + 120
        while not list(chunk_dir.glob("*.runs.parquet")):
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no chunk written within 120 s"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    finished = list(chunk_dir.glob("*.runs.parquet"))
    assert 1 <= len(finished) < _RUN_SEEDS
    assert not (out / "manifest.json").exists()

    assert main(args) == 0
    captured = capsys.readouterr()
    reused = json.loads((out / "manifest.json").read_text())["chunks_reused"]
    assert reused >= len(finished)
    assert f"resumed: reused {reused} finished chunks" in captured.out
    assert f"reused {reused} of {_RUN_SEEDS} chunks" in captured.err
    assert not (out / "mc_campaign").exists()  # removed once the run is complete
    clean = tmp_path / "clean"
    assert main(["run", str(study), "--out", str(clean), "--no-figures"]) == 0
    assert _tables(out) == _tables(clean)


def test_run_on_a_dask_local_cluster_gives_identical_tables(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    from dcgame.cli import main

    study = _run_study_file(tmp_path, horizon=200)
    inline = tmp_path / "inline"
    assert main(["run", str(study), "--out", str(inline), "--no-figures"]) == 0
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR
    ) as cluster:
        out = tmp_path / "dask"
        args = ["run", str(study), "--out", str(out), "--chunk-size", "3", "--no-figures",
                "--scheduler", cluster.scheduler_address]  # fmt: skip
        assert main(args) == 0
    assert _tables(out) == _tables(inline)


# --------------------------------------------------------------------------- progress


def test_progress_counts_every_trajectory_step_across_parts_and_chunks(tmp_path: Path) -> None:
    from dcgame.experiment.api import Study
    from dcgame.experiment.toml import load_study_file

    data = load_study_file(_run_study_file(tmp_path, horizon=50))
    data["parts"].append({"name": "single", "seeds": [3], "scenarios": ["fixed_beta1"]})
    study = Study.from_dict(data)
    seen: list[int] = []
    study.run(chunk_size=3, progress=seen.append)
    assert sum(seen) == (2 * 3 * _RUN_SEEDS + 1 * 3 * 1) * 50 == study.n_steps()
    assert len(seen) >= 4 + 1  # at least once per chunk: 4 chunks of part mc, 1 of part single
    seen.clear()
    study.run(tmp_path / "workers", chunk_size=3, workers=2, progress=seen.append)
    assert sum(seen) == study.n_steps()


def test_compilation_is_announced_before_any_progress_when_the_cache_is_cold(monkeypatch) -> None:
    import dcgame.experiment.runner as runner

    events: list[str] = []
    monkeypatch.setattr(runner, "_WARMED", set())  # as in a fresh process
    monkeypatch.setattr(runner, "kernels_cold", lambda kernel, sweep=None: True)
    runner.run_campaign(tiny_sweep(), None, chunk_size=2, progress=lambda n: events.append("step"),
                        announce=events.append)  # fmt: skip
    notice = runner.compile_notice(runner.resolved_kernel(tiny_sweep()), 1)
    assert events[0] == notice and notice.startswith("compiling kernels, once per installation: ~")
    assert set(events[1:]) == {"step"}
    events.clear()
    runner.run_campaign(tiny_sweep(), None, chunk_size=2, progress=lambda n: None, announce=events.append)
    assert events == []  # warmed up in this process already: no second announcement
    monkeypatch.setattr(runner, "_WARMED", set())
    monkeypatch.setattr(runner, "kernels_cold", lambda kernel, sweep=None: False)
    runner.run_campaign(tiny_sweep(), None, chunk_size=2, progress=lambda n: None, announce=events.append)
    assert events == []


def test_kernels_cold_looks_at_the_numba_cache_of_the_kernel_module() -> None:
    import dcgame.experiment.runner as runner

    sweep = tiny_sweep(seeds=(1,))
    runner.run_sweep(sweep)  # compiled and cached by now (numba cache=True)
    assert runner.kernels_cold(runner.resolved_kernel(sweep), sweep) is False
    assert runner.kernels_cold("no-such-kernel") is False  # unknown layout: never claims a compile


def test_a_fresh_process_sees_the_kernel_cache_on_disk() -> None:
    """compile_status reads numba's on-disk index (no false 'compiling kernels' notice on a warm
    cache): after a run here, a new process finds the kernel cached without compiling it."""
    import subprocess
    import sys

    import dcgame.experiment.runner as runner

    sweep = tiny_sweep(seeds=(1,))
    runner.run_sweep(sweep)
    code = ("from dcgame.engine import resolve_components\n"
            "from dcgame.engine.compose import compile_status\n"
            "from dcgame.model import paper_model\n"
            "s = compile_status(resolve_components(paper_model()), 1)\n"
            "print(s['loaded'], s['cached'])\n")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "True"]


# --------------------------------------------------------------------------- content checksums


def _rewrite(path: Path, edit) -> None:
    """Rewrite a chunk file with ``edit(frame)`` applied, keeping its metadata (a valid file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    frame = edit(table.to_pandas())
    new = pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata(table.schema.metadata)
    pq.write_table(new, path, compression="zstd")


def test_a_valid_chunk_file_with_one_changed_value_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    bad = out / CHUNK_DIR / f"{plan_chunks(SEEDS, 3)[1].name}.runs.parquet"

    def nudge(frame: pd.DataFrame) -> pd.DataFrame:
        frame.loc[4, "J_total"] = frame.loc[4, "J_total"] * (1 + 1e-12)
        return frame

    _rewrite(bad, nudge)
    with pytest.raises(DcgameError, match=rf"^{bad}: its runs table does not match the checksum .*"):
        run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)


def test_a_dropped_delay_row_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    bad = out / CHUNK_DIR / f"{plan_chunks(SEEDS, 3)[0].name}.delays.parquet"
    _rewrite(bad, lambda frame: frame.iloc[1:].reset_index(drop=True))
    with pytest.raises(DcgameError, match=rf"^{bad}: holds \d+ delays rows, \d+ were written"):
        run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)


def test_a_one_bit_flip_in_a_data_page_is_refused(tmp_path: Path) -> None:
    """A flipped bit that pyarrow still reads (into other values) is caught by the digest."""
    import pyarrow.parquet as pq

    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    path = out / CHUNK_DIR / f"{plan_chunks(SEEDS, 3)[0].name}.runs.parquet"
    data = path.read_bytes()
    original = pq.read_table(path).to_pandas()
    footer = int.from_bytes(data[-8:-4], "little")
    probe = tmp_path / "probe.parquet"
    for offset in range(4, len(data) - footer - 8):  # the data pages, before the footer
        flipped = bytearray(data)
        flipped[offset] ^= 0x10
        probe.write_bytes(bytes(flipped))
        try:
            frame = pq.read_table(probe).to_pandas()
        except Exception:  # noqa: BLE001 - a flip pyarrow refuses was refused before, too
            continue
        if frame.shape == original.shape and not frame.equals(original):
            break
    else:  # pragma: no cover - the file format changed
        pytest.skip("no readable one-bit flip found")
    path.write_bytes(bytes(flipped))
    with pytest.raises(DcgameError, match=rf"^{path}: its runs table does not match the checksum"):
        run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)


def test_the_digest_of_a_table_read_back_is_the_digest_written(tmp_path: Path) -> None:
    from dcgame.experiment.runner import table_digest

    out = tmp_path / "c"
    first = run_campaign(tiny_sweep(), out, chunk_size=2, progress=False)
    again = run_campaign(tiny_sweep(), out, chunk_size=2, progress=False)  # every chunk read back
    assert again.chunks_reused == first.n_chunks
    assert table_digest(again.runs) == table_digest(first.runs)
    assert table_digest(again.delays) == table_digest(first.delays)
    changed = first.runs.copy()
    changed.loc[0, "J_total"] = -changed.loc[0, "J_total"]
    assert table_digest(changed) != table_digest(first.runs)
    # Parquet keeps a missing float as null, not its NaN payload: a negative NaN reads back as NaN.
    nan, negative_nan = first.runs.copy(), first.runs.copy()
    for frame, value in ((nan, np.nan), (negative_nan, np.copysign(np.nan, -1.0))):
        column = frame["J_total"].to_numpy().copy()
        column[0] = value
        frame["J_total"] = column
    assert np.signbit(negative_nan["J_total"].to_numpy()[0]) and not np.signbit(nan["J_total"].to_numpy()[0])
    assert table_digest(negative_nan) == table_digest(nan)


def test_temporary_leftovers_of_the_campaign_file_and_tables_are_removed(tmp_path: Path, reference) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    leftovers = [out / ".campaign.json.ab12cd.tmp", out / ".campaign_runs.parquet.x9y8z7.tmp"]
    mine = out / ".notes.tmp"  # not a name a campaign writes: kept
    for path in [*leftovers, mine]:
        path.write_bytes(b"half")
    again = run_campaign(tiny_sweep(), out, chunk_size=3, progress=False)
    _assert_same(again, reference)
    assert not any(p.exists() for p in leftovers) and mine.exists()
