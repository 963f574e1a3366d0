"""Kernels compiled by a helper process (dcgame.engine.background): the calling process loads them
from numba's cache and computes bit for bit what a kernel compiled in-process computes; a helper
that cannot start or fails changes nothing but the time."""

from __future__ import annotations

import functools
import json
import operator
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dcgame.engine import background, compiled
from dcgame.engine.kernels import fallback, lane_library
from dcgame.experiment import runner
from dcgame.studies.paper import part2_sweep

SRC = Path(__file__).resolve().parents[1] / "src"

# Run in a fresh copy of src/ (nothing compiled, nothing cached): warm up a small Part II sweep,
# then say whether the entry point was loaded from the cache or compiled here, and print the
# runs table.
CHILD = r"""
import dataclasses, json, sys
from dcgame.engine import background
from dcgame.engine.compose import kernel_module
from dcgame.experiment import runner
from dcgame.studies.paper import part2_sweep

started = []
real_start = background.start
background.start = lambda job: started.append(1) or real_start(job)
sweep = dataclasses.replace(part2_sweep(2), kernel="lanes")  # a small run's auto would take 1 lane
cold = runner.warm_up(sweep)
(components,) = runner._sweep_components(sweep)
dispatcher = kernel_module(components, 16).run_block
stats = dispatcher.stats
runs = runner.run_sweep(sweep).runs
print(json.dumps({
    "cold": cold, "helpers": len(started),
    "hits": sum(stats.cache_hits.values()), "misses": sum(stats.cache_misses.values()),
    "runs": runs.to_csv(index=False, float_format="%.17g"),
}))
"""


def _fresh_src(tmp_path: Path) -> Path:
    dest = tmp_path / "src"
    shutil.copytree(SRC, dest, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


@pytest.mark.slow
def test_a_helper_compiles_the_kernel_that_the_parent_loads_and_runs_bit_for_bit(tmp_path) -> None:
    """Cold installation, one kernel: a helper compiles it while the parent compiles the doubling
    fallback; the parent loads the helper's kernel from the cache (no compile of its own), and
    its tables equal, bit for bit, those of this test process, whose kernel numba compiled here
    or loaded from this checkout's cache."""
    # A new installation: a fresh copy of the source and a cache folder of its own (kernels and
    # numba's caches live in DCGAME_CACHE_DIR, not beside the source).
    env = dict(os.environ, PYTHONPATH=str(_fresh_src(tmp_path)), DCGAME_COMPILE_HELPERS="1",
               DCGAME_CACHE_DIR=str(tmp_path / "cache"))  # fmt: skip
    env.pop("NUMBA_CACHE_DIR", None)
    done = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True,
                          timeout=900, check=True)  # fmt: skip
    child = json.loads(done.stdout.strip().splitlines()[-1])
    assert child["cold"] is True
    assert child["helpers"] == 1
    assert child["hits"] >= 1 and child["misses"] == 0  # loaded the helper's kernel, compiled none
    here = runner.run_sweep(part2_sweep(2)).runs.to_csv(index=False, float_format="%.17g")
    assert child["runs"] == here


def test_no_helper_when_the_only_cold_kernel_would_leave_the_parent_idle(monkeypatch) -> None:
    """One cold kernel and the callables it calls by symbol (the fallback, the lane library) already
    compiled: a helper would only make the parent wait."""
    monkeypatch.setattr(runner, "_cold_combinations", lambda kernel, combinations: [0])
    monkeypatch.setattr(fallback, "registered_or_cached", lambda: True)
    monkeypatch.setattr(lane_library, "registered_or_cached", lambda lanes: True)
    monkeypatch.setattr(background, "start", lambda job: pytest.fail("a helper was started"))
    runner._compile_cold(_tiny())


class FinishedHelper:
    """A compile helper that has finished, successfully."""

    def done(self) -> bool:
        return True

    def wait(self, timeout=None) -> bool:
        return True

    def stop(self) -> None:
        pass


def test_a_cold_lane_library_gives_the_parent_work_beside_one_helper(monkeypatch) -> None:
    """One cold kernel, the fallback compiled but not the lane library: the parent compiles the
    library while a helper compiles the kernel."""
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "1")
    monkeypatch.setattr(runner, "_cold_combinations", lambda kernel, combinations: [0])
    monkeypatch.setattr(fallback, "registered_or_cached", lambda: True)
    monkeypatch.setattr(lane_library, "registered_or_cached", lambda lanes: False)
    started, bound = [], []
    from dcgame.engine import compose

    monkeypatch.setattr(compose, "kernel_module", lambda components, lanes: bound.append(lanes))
    monkeypatch.setattr(background, "start", lambda job: started.append(job) or FinishedHelper())
    runner._compile_cold(_tiny())
    assert len(started) == 1
    assert bound == [16]  # the kernel module bound here: its callables compiled in this process


def test_with_helpers_disabled_nothing_is_handed_over(monkeypatch) -> None:
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "0")
    monkeypatch.setattr(runner, "_cold_combinations", lambda kernel, combinations: [0, 0])
    monkeypatch.setattr(fallback, "registered_or_cached", lambda: False)
    monkeypatch.setattr(background, "start", lambda job: pytest.fail("a helper was started"))
    runner._compile_cold(_tiny())


def test_the_parent_takes_the_last_kernel_and_the_helper_the_first(monkeypatch) -> None:
    """Two cold kernels on two cores: the helper is handed the first, the parent compiles the
    second itself (a tiny run of one scenario), then waits for the helper."""
    sweep = part2_sweep(1)
    two = runner.dataclasses.replace(sweep, scenarios=sweep.scenarios[:2], kernel="lanes")
    handed, ran, waited = [], [], []

    class FakeHelper:
        def done(self) -> bool:
            return False

        def wait(self, timeout=None) -> bool:
            waited.append(timeout)
            return True

        def stop(self) -> None:
            pass

    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "1")
    from dcgame.engine import compose

    monkeypatch.setattr(runner, "_sweep_components", lambda sweep: ["first", "second"])
    monkeypatch.setattr(runner, "_cold_combinations", lambda kernel, combinations: [0, 1])
    modules = []
    monkeypatch.setattr(compose, "kernel_module", lambda components, lanes: modules.append(components))
    monkeypatch.setattr(background, "start", lambda job: handed.append(job) or FakeHelper())
    monkeypatch.setattr(runner, "run_sweep", lambda sweep: ran.append(sweep))
    runner._compile_cold(two)
    assert [job.args[0].scenarios for job in handed] == [(two.scenarios[0],)]
    assert [s.scenarios for s in ran] == [(two.scenarios[1],)]
    assert all(len(s.seeds) == 1 for s in [*ran, *(job.args[0] for job in handed)])
    assert waited == [runner._HELPER_TIMEOUT_S]
    assert modules == ["first", "second"]  # each kernel module bound (the fallback compiled here)


def test_start_returns_none_for_a_job_that_does_not_pickle() -> None:
    assert background.start(lambda: None) is None


def test_a_failing_helper_reports_failure_and_cleans_up() -> None:
    helper = background.start(functools.partial(operator.truediv, 1, 0))  # ZeroDivisionError
    assert helper is not None
    assert helper.wait(timeout=300) is False
    assert not helper.job_file.exists()


def test_a_helper_that_succeeds_reports_success() -> None:
    helper = background.start(functools.partial(operator.add, 1, 2))
    assert helper is not None and helper.wait(timeout=300) is True
    assert not helper.job_file.exists()


@pytest.mark.parametrize(("value", "expected"), [("0", 0), ("3", 3), ("-2", 0), ("two", 0)])
def test_helpers_allowed_reads_the_environment(monkeypatch, value, expected) -> None:
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", value)
    assert background.helpers_allowed() == expected


def test_helpers_allowed_defaults_to_the_usable_cpus_minus_one(monkeypatch) -> None:
    monkeypatch.delenv("DCGAME_COMPILE_HELPERS", raising=False)
    assert background.helpers_allowed() == len(os.sched_getaffinity(0)) - 1


def test_compile_only_mode_compiles_and_never_runs_the_kernel(monkeypatch) -> None:
    """In a helper's mode the kernel call stops with KernelCompiled before any step runs: the
    state arrays it would update stay as they were."""
    from dcgame.engine import simulate

    sweep = _tiny()
    batch = sweep.streaming_batch()[0]
    simulate(sweep.model, batch, kernel="lanes")  # the kernel is compiled (or loaded) in this process
    seen = []
    real = compiled.assemble_result
    monkeypatch.setattr(compiled, "assemble_result", lambda *a, **k: seen.append(1) or real(*a, **k))
    monkeypatch.setattr(compiled, "COMPILE_ONLY", True)
    with pytest.raises(compiled.KernelCompiled):
        simulate(sweep.model, batch, kernel="lanes")
    assert seen == []


def test_placeholders_never_replace_the_real_fallback() -> None:
    """Once the real C callables are bound, bind_placeholders leaves them (a process that runs
    kernels never gets the abort placeholder)."""
    real = fallback.register()
    fallback.bind_placeholders()
    assert fallback.register() == real
    assert np.all([address != 0 for address in real.values()])


def _tiny():
    sweep = part2_sweep(1)
    return runner.dataclasses.replace(
        sweep, scenarios=sweep.scenarios[:1], r_s=(sweep.baseline_r_s,), kernel="lanes"
    )


def test_combinations_that_share_a_kernel_are_compiled_once(monkeypatch) -> None:
    """Two CUSUM thresholds are two combinations but one kernel: one compile, not two at once."""
    from dcgame.engine import compose, resolve_components
    from dcgame.model import paper_model

    paths = {0: "a.py", 1: "a.py", 2: "b.py"}
    calls = iter(range(3))

    def status(components, lanes):
        return {"loaded": False, "cached": False, "path": paths[next(calls)]}

    monkeypatch.setattr(compose, "compile_status", status)
    components = resolve_components(paper_model())
    assert runner._cold_combinations("lanes", [components] * 3) == [0, 2]


@pytest.mark.parametrize(
    ("helpers", "ready", "kernels", "expected"),
    [
        ("0", False, 1, lambda K, S: S + K),  # one process: the callables, then the kernel
        ("0", True, 5, lambda K, S: 5 * K),
        ("1", False, 1, lambda K, S: K),  # a helper compiles the kernel, this process the callables
        ("1", True, 1, lambda K, S: K),  # the kernel alone, here
        ("1", False, 5, lambda K, S: (S + 5 * K) / 2),  # two processes share the work
        ("3", True, 2, lambda K, S: K),  # never less than one kernel
    ],
)
def test_the_compile_notice_follows_how_the_work_is_shared(monkeypatch, helpers, ready, kernels, expected):
    from dcgame.engine import compilation

    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", helpers)
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: ready)
    monkeypatch.setattr(compilation, "compile_scale", lambda: 1.0)  # the reference machine's times
    seconds = expected(compilation.COMPILE_SECONDS[16], compilation.CALLABLES_SECONDS)
    notice = runner.compile_notice("lanes", kernels)
    assert notice.startswith(f"compiling kernels, once per installation: ~{seconds:.0f} s")
    on = min(kernels, 1 + int(helpers))
    tail = f"({kernels} kernels on {on} process{'es' if on > 1 else ''})" if kernels > 1 else " s"
    assert notice.endswith(tail)
    # On a machine that measured itself at 0.4 of the reference, every term scales alike.
    monkeypatch.setattr(compilation, "compile_scale", lambda: 0.4)
    assert runner.compile_notice_seconds("lanes", kernels) == pytest.approx(0.4 * seconds)


def test_on_a_new_installation_the_helper_starts_before_the_source_is_generated(monkeypatch, tmp_path):
    """Nothing generated in the kernel directory yet: every kernel is cold, so the compile helper
    starts before this process spends its ~0.3 s generating the kernel's source, and
    ``_compile_cold`` is handed that helper instead of starting another."""
    from dcgame.engine import compilation, compose

    events: list[str] = []
    real_source = compose._kernel_source
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "1")
    monkeypatch.setattr(compilation, "kernel_directory", lambda: tmp_path)
    monkeypatch.setattr(compose, "_kernel_source", lambda *a: events.append("generate") or real_source(*a))
    monkeypatch.setattr(background, "start", lambda job: events.append("start") or FinishedHelper())
    handed = []
    monkeypatch.setattr(runner, "_compile_cold", lambda tiny, cold, combos, started: handed.append(started))
    monkeypatch.setattr(runner, "run_sweep", lambda sweep: None)
    monkeypatch.setattr(runner, "_WARMED", set())
    monkeypatch.setattr(compose, "_MODULES", {})  # as in a new process: no kernel loaded
    monkeypatch.setattr(lane_library, "registered_or_cached", lambda lanes: False)  # nor the library
    compose._module_path_of.cache_clear()
    try:
        assert runner.warm_up(runner.dataclasses.replace(part2_sweep(1), kernel="lanes")) is True
    finally:
        compose._module_path_of.cache_clear()
    assert events == ["start", "generate"]
    ((index, helper),) = handed[0].items()
    assert index == 0 and isinstance(helper, FinishedHelper)


def test_where_kernels_were_generated_before_no_helper_starts_early(monkeypatch, tmp_path) -> None:
    from dcgame.engine import compilation

    (tmp_path / "index").mkdir()
    (tmp_path / "index" / ("0" * 32)).write_text("dcgame_kernel_l16_" + "0" * 20)
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "1")
    monkeypatch.setattr(compilation, "kernel_directory", lambda: tmp_path)
    monkeypatch.setattr(background, "start", lambda job: pytest.fail("a helper was started early"))
    tiny = _tiny()
    assert runner._start_helpers_early(tiny, runner._sweep_components(tiny)) == {}
    (tmp_path / "index" / ("0" * 32)).unlink()
    # Nothing generated, but one kernel and its callables compiled: the parent compiles it itself.
    monkeypatch.setattr(fallback, "registered_or_cached", lambda: True)
    monkeypatch.setattr(lane_library, "registered_or_cached", lambda lanes: True)
    assert runner._start_helpers_early(tiny, runner._sweep_components(tiny)) == {}
    monkeypatch.setattr(lane_library, "registered_or_cached", lambda lanes: False)
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "0")  # nothing generated, but no helpers allowed
    assert runner._start_helpers_early(tiny, runner._sweep_components(tiny)) == {}
