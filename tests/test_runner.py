"""dcgame.experiment.runner beyond tests/test_campaign.py: sweeps over several detector settings,
what a campaign folder records, progress totals, and a breakdown in a folder that already
existed (the mutation run of benchmarks/results/mutation.md found these untested)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame import paper_model
from dcgame.detector import DetectorConfig
from dcgame.errors import DcgameError, NumericalBreakdown
from dcgame.experiment import Scenario, Sweep, SweepResult, run_sweep
from dcgame.experiment.api import Study
from dcgame.experiment.runner import CAMPAIGN_FILE, CHUNK_DIR, assemble, plan_chunks, run_campaign
from dcgame.schedules import FixedSchedule, PeriodicSchedule
from test_breakdown import breaking_study
from test_campaign import tiny_sweep

SEEDS = (1018, 1019, 1020)


def two_detector_sweep() -> Sweep:
    """Three scenarios; the middle one has its own detector, so the sweep runs as two batches."""
    scenarios = (
        Scenario("fixed_beta1", FixedSchedule(0), 1.0),
        Scenario("H20_own", PeriodicSchedule(20), 1.0, DetectorConfig(initial_weight=0.9)),
        Scenario("H20_beta4", PeriodicSchedule(20), 4.0),
    )
    return Sweep(paper_model(), scenarios, (0.25, 1.0), SEEDS, 50, 0.25)


def two_rule_sweep() -> Sweep:
    """Two scenarios with the same detector settings that differ only in the rule's component
    (tempered Bayes, CUSUM): two component combinations, so two engine batches."""
    from dcgame.changedetection import CusumDetector

    scenarios = (
        Scenario("H20_bayes", PeriodicSchedule(20), 1.0),
        Scenario("H20_cusum", PeriodicSchedule(20), 1.0, rule=CusumDetector(h=5.0)),
    )
    return Sweep(paper_model(), scenarios, (0.25, 1.0), SEEDS, 50, 0.25)


@pytest.mark.parametrize("make", [two_detector_sweep, two_rule_sweep], ids=["detectors", "rules"])
def test_a_sweep_over_two_detector_settings_equals_its_scenarios_run_alone(make) -> None:
    """A sweep whose scenarios need several engine batches (other detector settings, or another
    rule with the same settings: _combination_key 6 merged the latter) equals them run alone."""
    sweep = make()
    both = run_sweep(sweep)
    alone = [run_sweep(dataclasses.replace(sweep, scenarios=(s,))) for s in sweep.scenarios]
    # rows seed-major, then scenario in the sweep's order, then r_s; delays also by switch time
    keys = ["seed", "scenario", "r_s"]
    order = {s.name: i for i, s in enumerate(sweep.scenarios)}

    def arranged(frame: pd.DataFrame, extra: list[str]) -> pd.DataFrame:
        rank = frame.assign(_s=frame["scenario"].map(order))
        return (
            rank.sort_values(["seed", "_s", "r_s", *extra], kind="stable")
            .drop(columns="_s")
            .reset_index(drop=True)
        )

    runs = arranged(pd.concat([a.runs for a in alone], ignore_index=True), [])
    delays = arranged(pd.concat([a.delays for a in alone], ignore_index=True), ["switch_time"])

    def plain(frame: pd.DataFrame) -> pd.DataFrame:  # concatenation may turn a string column into object
        strings = [c for c in ("scenario", "schedule", "direction", "outcome") if c in frame]
        return frame.astype(dict.fromkeys(strings, object))

    pd.testing.assert_frame_equal(plain(both.runs), plain(runs), check_exact=True)
    pd.testing.assert_frame_equal(plain(both.delays), plain(delays), check_exact=True)
    assert list(both.runs[keys].itertuples(index=False)) == sorted(
        both.runs[keys].itertuples(index=False), key=lambda r: (r.seed, order[r.scenario], r.r_s)
    )
    assert len(both.delays) > 0


def test_the_campaign_file_records_the_chunk_count(tmp_path: Path) -> None:
    sweep = two_detector_sweep()
    run_campaign(sweep, tmp_path / "c", chunk_size=2, progress=False, announce=None)
    stored = json.loads((tmp_path / "c" / CAMPAIGN_FILE).read_text())
    assert stored["n_chunks"] == 2 and stored["format"] == 3  # seeds 1018-1019 and 1020


def test_progress_adds_up_to_every_trajectory_step(tmp_path: Path) -> None:
    sweep = two_detector_sweep()
    heard: list[int] = []
    run_campaign(sweep, None, chunk_size=2, progress=heard.append, announce=None)
    assert sum(heard) == 3 * 3 * 2 * 50  # seeds x scenarios x r_s x T
    assert all(h > 0 for h in heard)


def test_a_breakdown_leaves_an_existing_empty_campaign_folder_in_place(tmp_path: Path) -> None:
    config = Study.from_dict(breaking_study()).config
    folder = tmp_path / "broken_campaign"
    folder.mkdir()
    with pytest.raises(NumericalBreakdown):
        run_campaign(config.sweep("broken"), folder, chunk_size=2, progress=False, announce=None)
    assert folder.is_dir() and list(folder.iterdir()) == []
    fresh = tmp_path / "fresh"
    with pytest.raises(NumericalBreakdown):
        run_campaign(config.sweep("broken"), fresh, chunk_size=2, progress=False, announce=None)
    assert not fresh.exists()


# --------------------------------------------------------------------------- gain table, fixed observer


def test_a_sweep_runs_its_gain_table_and_its_fixed_observer_gains() -> None:
    """The sweep's gain table and fixed observer gains reach the engine: its costs equal the numpy
    reference driver's given the same table and gains, and differ from the exact DARE with the
    time-varying Kalman filters (so dropping either setting is visible)."""
    from dcgame.engine import simulate
    from dcgame.observers import steady_state_kalman_gains

    model = paper_model()
    gains = steady_state_kalman_gains(model)
    scenarios = (Scenario("H20", PeriodicSchedule(20), 1.0),)
    exact = Sweep(model, scenarios, (0.25, 1.0), (1018, 1019), 40, 0.25, kernel="scalar")
    sweep = dataclasses.replace(exact, gain_table=(1, 2), observer_gains=gains)
    runs = run_sweep(sweep).runs
    batch, _ = sweep.streaming_batch()
    built = sweep.build_gain_table()
    for table, observer, label in (
        (built, gains, "both"),
        (None, gains, "gains only"),
        (built, None, "table only"),
    ):
        reference = simulate(model, batch, detector=sweep.detector, observer_gains=observer,
                             gain_table=table, backend="numpy")  # fmt: skip
        gap = _relative_gap(runs["J_total"].to_numpy(), reference.J_total)
        if label == "both":
            assert gap.max() < 1e-9
        else:  # each setting alone moves every cost by more than rounding
            assert gap.min() > 1e-6, label
    assert _relative_gap(run_sweep(exact).runs["J_total"].to_numpy(), runs["J_total"].to_numpy()).min() > 1e-6


def _relative_gap(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))


# --------------------------------------------------------------------------- progress and notices


def test_the_progress_bar_starts_at_the_reused_count_on_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    """What a resumed run shows first: label, the steps already done out of the total (scaled
    units), nothing on stdout, and no residue once closed (``leave=False``)."""
    from dcgame.experiment.runner import _progress, progress_bar

    step, close = _progress(True, 1000, 300)
    first = capsys.readouterr()
    assert first.out == ""
    assert first.err.startswith("\rdcgame:  30%|") and " 300/1.00k [" in first.err and "step/s]" in first.err
    step(200)
    close()
    rest = capsys.readouterr()
    assert rest.out == "" and not rest.err.endswith("\n")
    fresh = progress_bar(10, enabled=False)  # a new bar (the Study API's) starts at 0
    assert (fresh.n, fresh.total) == (0, 10)
    fresh.close()


def test_a_campaign_notice_goes_to_stderr_and_resumed_progress_includes_reused_chunks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = two_detector_sweep()
    folder = tmp_path / "c"
    run_campaign(sweep, folder, chunk_size=2, progress=False, announce=None)
    for path in (folder / CHUNK_DIR).glob("chunk000001_*"):  # lose the second chunk (seed 1020)
        path.unlink()
    capsys.readouterr()
    heard: list[int] = []
    result = run_campaign(sweep, folder, chunk_size=2, progress=heard.append)  # default notices
    captured = capsys.readouterr()
    assert captured.out == ""
    assert f"resuming from {folder}: reused 1 of 2 chunks\n" in captured.err
    per_seed = 3 * 2 * 50  # scenarios x r_s x T
    assert heard[0] == 2 * per_seed  # the reused chunk's two seeds, first and at once
    assert sum(heard) == 3 * per_seed and result.chunks_reused == 1


@pytest.mark.parametrize("threads", [1, 2])
def test_an_interrupted_campaign_counts_every_chunk_it_kept(tmp_path: Path, monkeypatch, threads) -> None:
    """One chunk at a time, Ctrl-C in the third chunk keeps exactly the first two. With chunks in
    threads, the second may still be running beside the third when the interrupt comes (then
    it is not kept): the count is the number of chunk files, one or two."""
    from dcgame.experiment import runner
    from dcgame.experiment.runner import CampaignInterrupted

    monkeypatch.setattr(runner, "chunk_threads", lambda n_chunks: threads)
    sweep = dataclasses.replace(two_detector_sweep(), seeds=(1018, 1019, 1020, 1021))
    per_chunk = 3 * 2 * 50
    heard: list[int] = []

    def progress(steps: int) -> None:  # Ctrl-C once more than two chunks' steps were heard
        heard.append(steps)
        if sum(heard) > 2 * per_chunk:
            raise KeyboardInterrupt

    with pytest.raises(CampaignInterrupted) as caught:
        run_campaign(sweep, tmp_path / "c", chunk_size=1, progress=progress, announce=None)
    _join_chunk_threads()
    kept = len(list((tmp_path / "c" / CHUNK_DIR).glob("*.runs.parquet")))
    assert (caught.value.chunks_done, caught.value.n_chunks) == (kept, 4)
    assert str(caught.value) == f"{kept} of 4 chunks finished"
    assert kept == 2 if threads == 1 else kept in (1, 2)


# --------------------------------------------------------------------------- assembly checks


@pytest.fixture(scope="module")
def chunk_parts() -> tuple[Sweep, list[SweepResult], SweepResult]:
    """tiny_sweep (6 seeds, 2 scenarios, 3 r_s; H = 20 switches at 20 and 40) in chunks of 2."""
    sweep = tiny_sweep()
    return (
        sweep,
        [run_sweep(sweep.with_seeds(c.seeds)) for c in plan_chunks(sweep.seeds, 2)],
        run_sweep(sweep),
    )


def _replace(part: SweepResult, runs: pd.DataFrame | None = None, delays: pd.DataFrame | None = None):
    return SweepResult(
        runs=part.runs if runs is None else runs, delays=part.delays if delays is None else delays
    )


def test_assembly_sorts_the_delays_of_one_run_by_switch_time(chunk_parts) -> None:
    sweep, parts, reference = chunk_parts
    assert reference.delays.groupby(["seed", "scenario", "r_s"]).size().max() == 2  # two switches per run
    shuffled = [_replace(p, delays=p.delays.iloc[::-1].reset_index(drop=True)) for p in parts]
    result = assemble(shuffled[::-1], sweep)
    pd.testing.assert_frame_equal(result.delays, reference.delays, check_exact=True)
    pd.testing.assert_frame_equal(result.runs, reference.runs, check_exact=True)


def test_assembly_refuses_a_seed_of_another_sweep(chunk_parts) -> None:
    sweep, parts, _ = chunk_parts
    stranger = run_sweep(sweep.with_seeds((2000,)))
    with pytest.raises(DcgameError, match=r"^campaign: seed 2000 is not a seed of this sweep \(6 rows\)$"):
        assemble([*parts, stranger], sweep)


def test_assembly_refuses_a_duplicated_key_with_different_values(chunk_parts) -> None:
    """Each seed has its 6 rows, but two of them claim the same (seed, scenario, r_s): the rows
    differ (their costs do), so only a check on the key columns sees it."""
    sweep, parts, _ = chunk_parts
    runs = parts[0].runs.copy()
    runs.loc[1, "r_s"] = runs.loc[0, "r_s"]  # seed 1018, fixed_beta1: r_s 1.0 relabelled 0.25
    assert runs.loc[0, "J_total"] != runs.loc[1, "J_total"]
    with pytest.raises(DcgameError, match=r"^campaign: duplicate \(seed, scenario, r_s\) rows$"):
        assemble([_replace(parts[0], runs=runs), *parts[1:]], sweep)
    delays = parts[0].delays.copy()
    twin = delays.iloc[[0]].assign(delay=delays["delay"].iloc[0] + 1)
    with pytest.raises(
        DcgameError, match=r"^campaign: duplicate \(seed, scenario, r_s, switch_time\) delay rows$"
    ):
        assemble([_replace(parts[0], delays=pd.concat([delays, twin], ignore_index=True)), *parts[1:]], sweep)


def test_a_chunk_file_with_wrong_rows_is_refused_in_one_line(chunk_parts) -> None:
    from dcgame.experiment.runner import _check_chunk

    sweep, parts, reference = chunk_parts
    chunk = plan_chunks(sweep.seeds, 2)[0]  # seeds 1018, 1019
    runs, delays = parts[0].runs, parts[0].delays
    path = Path("chunk000000.runs.parquet")
    _check_chunk(runs, delays, chunk, sweep, path)  # the chunk as written passes
    with pytest.raises(DcgameError, match=(
        r"^chunk000000\.runs\.parquet: holds seeds \[1018, 1019\]\.\.\. with \[5, 6\] rows each, "
        r"expected seeds 1018\.\.1019 with 6 rows each; delete it to recompute$"
    )):  # fmt: skip
        _check_chunk(runs.iloc[:-1], delays, chunk, sweep, path)
    relabelled = runs.copy()
    relabelled.loc[1, "r_s"] = relabelled.loc[0, "r_s"]
    whole = plan_chunks(sweep.seeds, 6)[0]  # six seeds: the message lists the first five
    with pytest.raises(DcgameError, match=(
        r"^chunk000000\.runs\.parquet: holds seeds \[1018, 1019, 1020, 1021, 1022\]\.\.\. with \[5, 6\] rows "
        r"each, expected seeds 1018\.\.1023 with 6 rows each; delete it to recompute$"
    )):  # fmt: skip
        _check_chunk(reference.runs.iloc[:-1], reference.delays, whole, sweep, path)
    with pytest.raises(DcgameError, match=(
        r"^chunk000000\.runs\.parquet: duplicate \(seed, scenario, r_s\) rows; delete it to recompute$"
    )):  # fmt: skip
        _check_chunk(relabelled, delays, chunk, sweep, path)
    with pytest.raises(DcgameError, match=(
        r"^chunk000000\.runs\.parquet: delay rows of seeds outside the chunk; delete it to recompute$"
    )):  # fmt: skip
        _check_chunk(runs, parts[1].delays, chunk, sweep, path)


def test_a_replaced_campaign_that_finished_no_chunk_records_its_own_chunk_count(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(tiny_sweep(), out, chunk_size=3, progress=False, announce=None)  # 2 chunks
    for chunk in (out / CHUNK_DIR).glob("*.parquet"):
        chunk.unlink()
    result = run_campaign(tiny_sweep(horizon=80), out, chunk_size=2, progress=False, announce=None)
    stored = json.loads((out / CAMPAIGN_FILE).read_text())
    assert (stored["n_chunks"], stored["fingerprint"], stored["format"]) == (3, result.fingerprint, 3)
    assert stored["config"]["horizon"] == 80 and stored["config"]["chunk_size"] == 2


def test_warm_up_warms_each_component_combination_once_asking_about_the_sweeps_own(monkeypatch) -> None:
    """Sweeps that differ in a component class (none, CUSUM, Shiryaev–Roberts in the rule's slot)
    each get their warm-up run and compile notice; a repeat gets neither; the cache is asked
    about the sweep's components, not the paper's."""
    from dcgame.changedetection import CusumDetector, ShiryaevRobertsDetector
    from dcgame.experiment import runner

    monkeypatch.setattr(runner, "_WARMED", set())
    asked: list = []
    ran: list = []
    monkeypatch.setattr(runner, "kernels_cold", lambda kernel, sweep=None: asked.append(sweep) or True)
    monkeypatch.setattr(runner, "run_sweep", lambda sweep, **kwargs: ran.append(sweep))
    notices: list[str] = []
    paper = tiny_sweep()

    def with_rule(rule):
        return dataclasses.replace(
            paper, scenarios=tuple(dataclasses.replace(s, rule=rule) for s in paper.scenarios)
        )

    cusum, sr = with_rule(CusumDetector(h=5.0)), with_rule(ShiryaevRobertsDetector())
    assert [runner.warm_up(s, announce=notices.append) for s in (paper, cusum, sr, cusum)] == [
        True,
        True,
        True,
        False,
    ]
    assert len(asked) == 3 and asked[0] is paper and asked[1] is cusum and asked[2] is sr
    assert [type(r.scenarios[0].rule) for r in ran] == [type(None), CusumDetector, ShiryaevRobertsDetector]
    # one trajectory per combination: the first scenario only, its first seed, the baseline r_s
    assert all(len(r.scenarios) == 1 and len(r.seeds) == 1 and r.r_s == (paper.baseline_r_s,) for r in ran)
    assert len(notices) == 3 and all(
        n.startswith("compiling kernels, once per installation: ~") for n in notices
    )


def test_extra_columns_keep_one_value_per_run_with_nullable_types() -> None:
    """Floats as float64, integers as Int64, booleans as boolean; a name the runs table has
    already gets ``extra_``; other shapes and kinds are left out."""
    from dcgame.experiment.runner import extra_columns

    runs = pd.DataFrame({"seed": [1, 2, 3], "J_total": [1.0, 2.0, 3.0]})
    extra = {
        "energy": np.array([0.5, 1.5, 2.5], dtype=np.float32),
        "alarms": np.array([0, 2, 1], dtype=np.int32),
        "missed": np.array([True, False, True]),
        "J_total": np.array([9.0, 8.0, 7.0]),
        "per_step": np.zeros((3, 4)),
        "label": np.array(["a", "b", "c"]),
    }
    out = extra_columns(runs.copy(), extra)
    assert list(out.columns) == ["seed", "J_total", "energy", "alarms", "missed", "extra_J_total"]
    assert out["energy"].dtype == np.float64 and out["energy"].tolist() == [0.5, 1.5, 2.5]
    assert str(out["alarms"].dtype) == "Int64" and out["alarms"].tolist() == [0, 2, 1]
    assert str(out["missed"].dtype) == "boolean" and out["missed"].tolist() == [True, False, True]
    assert out["J_total"].tolist() == [1.0, 2.0, 3.0] and out["extra_J_total"].tolist() == [9.0, 8.0, 7.0]


def test_a_scenarios_own_control_law_is_not_given_the_sweeps_gain_table() -> None:
    """The sweep's gain table replaces the default belief LQR only: a scenario that brings its own
    control law runs with it, as it does in a sweep without a table (the engine refuses a table
    and a control law together)."""
    from dcgame.components.control import BeliefLQR

    class NumpyBeliefLQR(BeliefLQR):  # the exact law on the numpy path only (no compiled form)
        compiled_step = None

    model = paper_model()
    own = Scenario("H20_own", PeriodicSchedule(20), 1.0, control=NumpyBeliefLQR())
    exact = Sweep(model, (own,), (0.25, 1.0), (1018,), 40, 0.25, kernel="scalar")
    tabled = dataclasses.replace(exact, gain_table=(1, 2))
    pd.testing.assert_frame_equal(run_sweep(tabled).runs, run_sweep(exact).runs, check_exact=True)


def test_auto_resolves_to_a_real_layout_and_an_explicit_layout_is_kept() -> None:
    """resolved_kernel's contract (the rule itself: tests/test_auto_layout.py). Kills
    resolved_kernel 3 (``"AUTO"``: auto passed through unresolved, so kernels_cold, which knows
    only real layouts, never announced a compile)."""
    from dcgame.experiment.runner import resolved_kernel

    one = dataclasses.replace(tiny_sweep(horizon=1, seeds=(1,)), scenarios=tiny_sweep().scenarios[:1])
    assert one.kernel == "auto" and one.n_trajectories * one.horizon == 3
    assert resolved_kernel(one) in ("lanes", "scalar")
    assert resolved_kernel(dataclasses.replace(one, kernel="scalar")) == "scalar"
    assert resolved_kernel(dataclasses.replace(one, kernel="lanes")) == "lanes"


def test_a_campaign_bar_on_stderr_counts_towards_the_whole_run(capsys: pytest.CaptureFixture[str]) -> None:
    """run_campaign's own bar has the run's total (3 seeds × 3 scenarios × 2 r_s × 50 steps =
    900), so it shows a percentage (kills run_campaign 86: a bar without a total)."""
    run_campaign(two_detector_sweep(), None, chunk_size=2, progress=True, announce=None)
    err = capsys.readouterr().err
    assert err.startswith("\rdcgame:   0%|          | 0.00/900 [")


def test_the_assembled_tables_record_the_sweeps_fingerprint_whatever_the_chunk_size(tmp_path: Path) -> None:
    """The assembled Parquet files carry {"sweep_fingerprint": …} in their dcgame metadata: the same
    for any chunk size, another for another sweep (kills run_campaign 198, a misspelt key)."""
    import pyarrow.parquet as pq

    from dcgame.experiment.runner import _META_KEY, sweep_fingerprint

    def meta(folder: Path, kind: str) -> dict:
        return json.loads(pq.read_schema(folder / f"campaign_{kind}.parquet").metadata[_META_KEY])

    sweep = two_detector_sweep()
    for chunk_size in (1, 3):
        run_campaign(sweep, tmp_path / f"c{chunk_size}", chunk_size=chunk_size, progress=False, announce=None)
    expected = {"sweep_fingerprint": sweep_fingerprint(sweep)}
    assert [meta(tmp_path / f, k) for f in ("c1", "c3") for k in ("runs", "delays")] == [expected] * 4
    assert sweep_fingerprint(dataclasses.replace(sweep, horizon=60)) != expected["sweep_fingerprint"]


def test_a_process_pool_is_used_only_for_more_than_one_worker_and_chunk(monkeypatch) -> None:
    """The dispatch of run_campaign (its docstring: workers > 1 → a pool of processes): the pool
    is asked for with the worker count when there are several chunks to run, never for one chunk
    or one worker (kills run_campaign 110, ``workers > 2``, whose tables are the same). The pool
    is replaced by a recorder that runs the chunks here; the tables are unchanged."""
    from dcgame.experiment import runner

    pools: list[tuple[int, int]] = []

    def recorded(tasks, workers):
        pools.append((len(tasks), workers))
        return runner._run_inline(tasks)

    monkeypatch.setattr(runner, "_run_processes", recorded)
    sweep = two_detector_sweep()
    reference = run_sweep(sweep)
    for chunk_size, workers, expected in [(1, 2, [(3, 2)]), (3, 2, []), (1, 1, []), (2, 5, [(2, 5)])]:
        pools.clear()
        heard: list[int] = []
        result = run_campaign(sweep, None, chunk_size=chunk_size, workers=workers, progress=heard.append,
                              announce=None)  # fmt: skip
        assert pools == expected, (chunk_size, workers)
        assert sum(heard) == 3 * 3 * 2 * 50
        pd.testing.assert_frame_equal(result.runs, reference.runs, check_exact=True)


def test_a_chunk_in_a_worker_runs_with_one_blas_thread_and_one_numba_thread(monkeypatch) -> None:
    """What _task (the function worker processes and Dask run) promises in its docstring: BLAS /
    OpenMP and numba limited to one thread while the chunk runs, restored afterwards (kills _task
    2, 3 and 5: no limit, or two threads, which change no number, only oversubscribe the cores)."""
    import numba
    from threadpoolctl import threadpool_info

    from dcgame.experiment import runner

    seen: list[tuple[int, list[int]]] = []

    def fake_run_sweep(sweep, **kwargs):
        seen.append((numba.get_num_threads(), [pool["num_threads"] for pool in threadpool_info()]))
        return "tables"

    monkeypatch.setattr(runner, "run_sweep", fake_run_sweep)
    before = numba.get_num_threads()
    assert runner._task((7, tiny_sweep())) == (7, "tables")
    assert seen[0][0] == 1 and seen[0][1] and set(seen[0][1]) == {1}
    assert numba.get_num_threads() == before


def test_without_distributed_a_scheduler_is_refused_in_one_line(monkeypatch) -> None:
    """dask.distributed missing (an import that fails): the campaign stops with the package's
    message, not an ImportError (kills _run_dask 1–3)."""
    import sys

    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # `from dask.distributed import …` fails
    with pytest.raises(DcgameError) as caught:
        run_campaign(tiny_sweep(), None, chunk_size=3, scheduler="tcp://127.0.0.1:8786", progress=False,
                     announce=None)  # fmt: skip
    assert str(caught.value) == "scheduler: dask.distributed is not installed"


def test_a_scheduler_that_cannot_be_reached_is_named_in_one_line(monkeypatch, tmp_path: Path) -> None:
    """The Python API's path (the CLI asks check_scheduler first): distributed's connection error
    becomes one line naming the address and keeping distributed's reason, and a folder this
    campaign created is removed again (kills _run_dask 14). distributed's Client is replaced by
    one that fails as an unreachable scheduler does, so the test does not wait 30 s."""
    import dask.distributed

    def unreachable(address, **kwargs):
        raise OSError(f"Timed out trying to connect to {address} after 30 s")

    monkeypatch.setattr(dask.distributed, "Client", unreachable)
    with pytest.raises(DcgameError) as caught:
        run_campaign(tiny_sweep(), tmp_path / "c", chunk_size=3, scheduler="tcp://10.0.0.1:8786",
                     progress=False, announce=None)  # fmt: skip
    assert str(caught.value) == (
        "scheduler: cannot connect to the Dask scheduler at 'tcp://10.0.0.1:8786' "
        "(Timed out trying to connect to tcp://10.0.0.1:8786 after 30 s)"
    )
    assert not (tmp_path / "c").exists()


def test_the_process_pool_is_spawned_with_one_process_per_worker_up_to_the_chunks(monkeypatch) -> None:
    """What _run_processes promises (run_campaign's docstring): processes started with ``spawn``
    (never ``fork``, the default on Linux, which copies a parent holding numba and BLAS threads),
    min(workers, chunks) of them, one chunk per task, and an initializer after which the worker
    ignores Ctrl-C (the parent handles it) and BLAS uses one thread. The pool is replaced by a
    recorder that runs the tasks here (kills _run_processes 2, 6, 7, 9, 12, 16 and 20 and _init_worker
    1-6, whose tables are the same)."""
    import signal
    import types

    from threadpoolctl import threadpool_info, threadpool_limits

    from dcgame.experiment import runner

    made: list[dict] = []

    class FakePool:
        def __init__(self, processes, initializer=None):
            made.append({"processes": processes, "initializer": initializer})

        def imap_unordered(self, func, tasks, chunksize=1):
            made[-1]["chunksize"] = chunksize
            return map(func, tasks)

        def close(self): ...
        def terminate(self): ...
        def join(self): ...

    class FakeContext:
        Pool = FakePool

    methods: list = []
    fake = types.SimpleNamespace(get_context=lambda method=None: methods.append(method) or FakeContext())
    monkeypatch.setattr(runner, "multiprocessing", fake)  # runner's name only: numba uses the real one
    sweep = two_detector_sweep()
    reference = run_sweep(sweep)
    for chunk_size, workers, processes in [(1, 2, 2), (2, 5, 2)]:  # 3 chunks and 2 workers; 2 chunks and 5
        result = run_campaign(
            sweep, None, chunk_size=chunk_size, workers=workers, progress=False, announce=None
        )
        pd.testing.assert_frame_equal(result.runs, reference.runs, check_exact=True)
        assert methods[-1] == "spawn"
        assert (made[-1]["processes"], made[-1]["chunksize"]) == (processes, 1)
    initializer = made[-1]["initializer"]
    assert callable(initializer)
    previous = signal.getsignal(signal.SIGINT)
    try:
        with threadpool_limits(limits=2):  # restored on leaving, with what the initializer set
            initializer()
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
            assert {pool["num_threads"] for pool in threadpool_info()} == {1}
    finally:
        signal.signal(signal.SIGINT, previous)


def test_warm_up_warms_each_warm_start_kernel_once(monkeypatch) -> None:
    """BeliefLQR's warm start selects compiled code ("previous" has its own kernel, "reuse" and
    "predict" share one): a sweep that changes only that parameter gets its own warm-up run, one
    that changes it between the two options that share a kernel does not."""
    from dcgame.components.control import BeliefLQR
    from dcgame.experiment import runner

    monkeypatch.setattr(runner, "_WARMED", set())
    monkeypatch.setattr(runner, "kernels_cold", lambda kernel, sweep=None: True)
    ran: list = []
    monkeypatch.setattr(runner, "run_sweep", lambda sweep, **kwargs: ran.append(sweep))
    paper = tiny_sweep()

    def with_control(control):
        return dataclasses.replace(
            paper, scenarios=tuple(dataclasses.replace(s, control=control) for s in paper.scenarios)
        )

    sweeps = [with_control(BeliefLQR(warm_start=ws)) for ws in ("previous", "reuse", "predict", "previous")]
    assert [runner.warm_up(s) for s in sweeps] == [True, True, False, False]
    assert [r.scenarios[0].control.warm_start for r in ran] == ["previous", "reuse"]


# --------------------------------------------------------------------------- chunks in threads


def test_whole_chunks_get_threads_only_with_two_chunks_per_thread(monkeypatch) -> None:
    """chunk_threads' rule (its docstring): numba's thread count once there are at least two
    chunks per thread, else 1 (the split over trajectories)."""
    from dcgame.engine import compiled
    from dcgame.experiment import runner

    for threads, cases in [(2, [(1, 1), (3, 1), (4, 2), (50, 2)]), (1, [(100, 1)]), (4, [(7, 1), (8, 4)])]:
        monkeypatch.setattr(compiled, "compiled_threads", lambda threads=threads: threads)
        assert [runner.chunk_threads(n) for n, _ in cases] == [want for _, want in cases], threads


def _recording_run_sweep(monkeypatch, *, pause: float = 0.2, fail: int | None = None) -> dict:
    """Replace the runner's run_sweep by one that records, per chunk (its first seed), the
    thread, numba's and BLAS's thread counts and how many chunks were running at once."""
    import threading
    import time

    import numba
    from threadpoolctl import threadpool_info

    from dcgame.experiment import runner

    real = runner.run_sweep
    record: dict = {"started": [], "finished": [], "stopped": [], "threads": set(), "counts": set(),
                    "running": 0, "most": 0}  # fmt: skip
    lock = threading.Lock()

    def recorded(sweep, progress=None):
        seed = sweep.seeds[0]
        with lock:
            record["started"].append(seed)
            record["threads"].add(threading.current_thread().name.rsplit("-", 1)[0])
            # BLAS pools only: OpenMP's thread count is per thread (and nothing here uses it)
            blas = (p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
            record["counts"].add((numba.get_num_threads(), *blas))
            record["running"] += 1
            record["most"] = max(record["most"], record["running"])
        try:
            if fail == seed:
                raise DcgameError(f"seed {seed}: broken on purpose")
            time.sleep(pause)
            result = real(sweep, progress=progress)
            record["finished"].append(seed)
            return result
        except runner._ChunkStopped:
            record["stopped"].append(seed)
            raise
        finally:
            with lock:
                record["running"] -= 1

    monkeypatch.setattr(runner, "run_sweep", recorded)
    return record


def _join_chunk_threads() -> None:
    import threading

    for thread in threading.enumerate():
        if thread.name.startswith("dcgame-chunk"):
            thread.join(30)


def test_chunks_run_in_threads_give_the_tables_of_one_chunk_at_a_time(monkeypatch) -> None:
    """Two chunks at a time in threads of their own (one numba and one BLAS thread each, as
    _run_chunk_threads promises), six chunks: the same tables bit for bit as one chunk at a
    time, every trajectory-step heard once, and this thread's thread counts as before."""
    import numba
    from threadpoolctl import threadpool_info

    from dcgame.experiment import runner

    sweep = tiny_sweep()
    monkeypatch.setattr(runner, "chunk_threads", lambda n_chunks: 1)
    one_at_a_time = run_campaign(sweep, None, chunk_size=1, progress=False, announce=None)
    record = _recording_run_sweep(monkeypatch)
    monkeypatch.setattr(runner, "chunk_threads", lambda n_chunks: 2)
    blas_before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    numba_before = numba.get_num_threads()
    heard: list[int] = []
    threaded = run_campaign(sweep, None, chunk_size=1, progress=heard.append, announce=None)
    assert record["threads"] == {"dcgame-chunk"} and record["counts"] == {(1, *[1] * len(blas_before))}
    assert record["most"] == 2 and sorted(record["finished"]) == list(sweep.seeds)
    assert sum(heard) == len(sweep.seeds) * 2 * 3 * sweep.horizon
    assert numba.get_num_threads() == numba_before
    assert [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"] == blas_before
    pd.testing.assert_frame_equal(threaded.runs, one_at_a_time.runs, check_exact=True)
    pd.testing.assert_frame_equal(threaded.delays, one_at_a_time.delays, check_exact=True)


def test_a_chunk_that_fails_stops_the_others_and_no_further_chunk_starts(monkeypatch) -> None:
    """The second chunk raises: the campaign raises its error, the chunk running beside it
    leaves at its next time block (_ChunkStopped), and the four chunks queued never start."""
    from dcgame.experiment import runner

    sweep = tiny_sweep()
    record = _recording_run_sweep(monkeypatch, pause=0.3, fail=sweep.seeds[1])
    monkeypatch.setattr(runner, "chunk_threads", lambda n_chunks: 2)
    with pytest.raises(DcgameError, match="broken on purpose"):
        run_campaign(sweep, None, chunk_size=1, progress=False, announce=None)
    _join_chunk_threads()
    assert sorted(record["started"]) == list(sweep.seeds[:2])
    assert record["stopped"] == [sweep.seeds[0]] and record["finished"] == []


def test_closing_the_chunk_threads_stops_the_running_chunks_at_their_next_block(monkeypatch) -> None:
    """What Ctrl-C does to the inline runner (the campaign closes it): chunk 0 finishes at once,
    chunks 1 and 2 (started beside it and as it was taken) report progress every 10 ms for 2 s;
    closing the generator after the first result stops both at their next report, and the
    three chunks queued never start."""
    import threading
    import time

    from dcgame.experiment import runner

    started, finished, stopped = [], [], []

    def fake_run_sweep(sweep, progress=None):
        index = sweep.seeds[0] - SEEDS[0]
        started.append(index)
        try:
            for _ in range(1 if index == 0 else 200):
                progress(1)
                time.sleep(0.01)
        except runner._ChunkStopped:
            stopped.append(index)
            raise
        finished.append(index)
        return index

    monkeypatch.setattr(runner, "run_sweep", fake_run_sweep)
    sweep = tiny_sweep()
    tasks = [(i, sweep.with_seeds((SEEDS[0] + i,))) for i in range(6)]
    results = runner._run_inline(tasks, None, 2)
    began = time.perf_counter()
    assert next(results) == (0, 0)
    results.close()
    _join_chunk_threads()
    assert time.perf_counter() - began < 1.5  # not the 2 s the two running chunks would take
    assert sorted(started) == [0, 1, 2] and finished == [0] and sorted(stopped) == [1, 2]
    assert not [t for t in threading.enumerate() if t.name.startswith("dcgame-chunk")]
