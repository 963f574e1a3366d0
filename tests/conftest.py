"""Shared fixtures: the paper model, the per-step oracle (imported by path), small batch builders."""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from hypothesis import settings

from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch
from dcgame.model import SwitchedLinearModel, paper_model
from dcgame.noise import noise_for_seeds

TESTS = Path(__file__).resolve().parent

# Property-based tests explore new examples on a developer's machine but are reproducible in CI
# (CI=true): a submission must not pass or fail by the luck of the draw.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    settings.load_profile("ci")


# ---- one compiled cache per run ------------------------------------------------------------------
# Under pytest-xdist (`-n auto`, pyproject.toml) every worker is a process of its own and loads the
# kernels from numba's on-disk cache; a kernel nobody has compiled yet would be compiled by each
# worker that needs it at the same time. So the controlling process compiles the kernels the suite
# shares before any worker starts (xdist starts them in its own, trylast, pytest_sessionstart), on
# the usable cores (the runner's compile helpers), and the workers only load them. A warm cache
# costs this a look at the index. DCGAME_TEST_WARMUP=0 skips it.

EXAMPLES = TESTS.parent / "examples"
# The example studies cover every built-in component the suite runs in closed loop (detectors,
# remedies, Markov switching); each in both layouts, and the paper's with the gain table too.
# Largest first, so that the processes finish together.
WARM_STUDIES = ("remedies", "detectors", "motor", "paper", "paper-gain-table")
LAYOUTS = ("scalar", "lanes")


def _study_sweeps(name: str) -> list:
    """The sweeps (one per part) of an example study, as the suite's tests build them."""
    from dcgame.experiment.api import Study

    if name == "remedies":  # the remedies command builds its own sweep from the study file
        from dcgame.commands import remedies as command
        from dcgame.remedies.study import default_transition

        config, table, base = command._study_parts(str(EXAMPLES / "remedies.toml"), 2, 1018)
        remedy_set = (
            command.remedies_from_table(table)
            if table is not None
            else command.default_remedies(default_transition(200.0, config.model.n_modes))
        )
        return [command.remedies_sweep(config, tuple(remedy_set), base, (1018, 1019))[0]]
    config = Study.from_toml(EXAMPLES / f"{name.removesuffix('-gain-table')}.toml").config
    sweeps = [config.sweep(part) for part in config.parts]
    if name.endswith("-gain-table"):
        sweeps = [dataclasses.replace(s, gain_table=(16, 8)) for s in sweeps]
    return sweeps


def warm_jobs(jobs: list[tuple[str, str]]) -> int:
    """Compile the kernels of ``jobs`` ((study, layout) pairs) that are not cached; how many sweeps
    were cold. A study that cannot be built (an API that moved) is skipped: the tests then compile
    on demand, as without this warm-up."""
    from dcgame.experiment import runner

    cold = 0
    for name, kernel in jobs:
        try:
            sweeps = _study_sweeps(name)
        except Exception as exc:  # noqa: BLE001 - a warm-up never fails the run
            print(f"dcgame tests: warm-up skipped {name}: {exc}", file=sys.stderr)
            continue
        for sweep in sweeps:
            sweep = dataclasses.replace(sweep, kernel=kernel)
            if runner.kernels_cold(kernel, sweep):
                cold += 1
                runner.warm_up(sweep)
    return cold


def _all_cached() -> bool:
    from dcgame.experiment import runner

    try:
        return not any(
            runner.kernels_cold(kernel, dataclasses.replace(sweep, kernel=kernel))
            for name in WARM_STUDIES for sweep in _study_sweeps(name) for kernel in LAYOUTS
        )  # fmt: skip
    except Exception:  # noqa: BLE001
        return False


def warm_kernel_cache(say=print) -> float:
    """Compile what the suite shares, once, in parallel processes (one per usable core, the
    layouts apart so that no two build the same lane library); seconds spent. A warm cache costs
    a look at the kernel index."""
    import json
    import subprocess

    begin = time.perf_counter()
    if _all_cached():
        return 0.0
    # Dealt out round-robin, layouts alternating: on two cores one process per layout.
    jobs = [(name, kernel) for name in WARM_STUDIES for kernel in LAYOUTS]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    n = max(1, min(cores, len(jobs)))
    groups = [jobs[i::n] for i in range(n)]
    say(f"dcgame tests: compiling the shared kernels once for this run, in {n} processes")
    # Each process may still start the runner's compile helpers for a study with several kernels:
    # when one process has finished its share, the other's helpers use the idle core.
    env = dict(os.environ)
    code = "import json, sys; sys.path.insert(0, sys.argv[1]); import conftest; conftest.warm_jobs(json.loads(sys.argv[2]))"  # noqa: E501
    children = [
        subprocess.Popen([sys.executable, "-c", code, str(TESTS), json.dumps(group)], env=env)
        for group in groups
    ]
    for child in children:
        child.wait()
    elapsed = time.perf_counter() - begin
    say(f"dcgame tests: shared kernels compiled in {elapsed:.0f} s")
    return elapsed


def pytest_sessionstart(session: pytest.Session) -> None:
    config = session.config
    if config.pluginmanager.getplugin("dsession") is None:  # no workers: each kernel compiles once anyway
        return
    if os.environ.get("DCGAME_TEST_WARMUP", "1") == "0":
        return
    reporter = config.pluginmanager.getplugin("terminalreporter")
    warm_kernel_cache(say=(lambda line: reporter.write_line(line)) if reporter else print)


@pytest.fixture(autouse=True)
def _compile_notices_at_no_load(monkeypatch):
    """The compile notices scale with the machine's load (dcgame.engine.compilation.load_factor);
    tests that compare announced times see an idle machine. tests/test_compilation.py tests the
    load factor itself (measured_load_factor)."""
    from dcgame.engine import compilation

    monkeypatch.setattr(compilation, "load_factor", lambda processes=1: 1.0)


# ---- the quick subset ----------------------------------------------------------------------------
# `pytest -m "not slow"` leaves these out (besides tests marked in their own file). Each is an
# end-to-end run that starts processes (workers, Dask, subprocess CLIs), compiles in a fresh copy
# of the sources, or repeats for more components a check whose first case stays in the subset; by
# node id (a prefix of `file::test[params]`), in one list so that the files stay as they are.
SLOW = (
    # every example study in both layouts (the quick subset keeps the paper and motor examples)
    "test_auto_layout.py::test_both_layouts_give_bit_identical_tables_on_every_example[detectors.toml]",
    "test_auto_layout.py::test_both_layouts_give_bit_identical_tables_on_the_remedies_example",
    # one detector per layout stays (cusum); the others compile kernels of their own
    "test_changedetection_closedloop.py::test_compiled_layouts_agree_with_the_numpy_reference[shiryaev_roberts-",
    "test_changedetection_closedloop.py::test_compiled_layouts_agree_with_the_numpy_reference[window_glr-",
    "test_changedetection_closedloop.py::test_compiled_layouts_agree_with_the_numpy_reference[oracle-",
    "test_changedetection_closedloop.py::test_compiled_layouts_agree_with_the_numpy_reference[window_sum-",
    # worker pools, Dask clusters, kills and resumes (the in-memory and folder checks stay)
    "test_campaign.py::test_results_and_files_do_not_depend_on_chunk_size_or_workers",
    "test_campaign.py::test_real_local_dask_cluster_gives_the_same_results",
    "test_campaign.py::test_dask_worker_with_several_threads_runs_chunks_safely",
    "test_campaign.py::test_resume_after_a_kill_in_the_middle_of_a_chunk",
    "test_campaign.py::test_run_with_workers_killed_half_way_resumes_to_identical_tables",
    "test_campaign.py::test_run_on_a_dask_local_cluster_gives_identical_tables",
    "test_campaign.py::test_progress_counts_every_trajectory_step_across_parts_and_chunks",
    # checks that compile kernels or library variants of their own on every run, warm cache or not
    # (the warm-start options, the lane library beside its in-kernel form, threads racing a compile)
    "test_warm_start.py::test_gains_equal_scipy_dare_at_the_recorded_belief",
    "test_warm_start.py::test_table_gains_equal_scipy_dare_at_the_recorded_belief",
    "test_warm_start.py::test_the_default_kernel_has_no_history_code_and_the_options_share_one_kernel",
    "test_warm_start.py::test_the_table_start_equals_the_numpy_reference_and_the_plain_start",
    "test_lane_library.py::test_the_newton_iterate_by_symbol_equals_the_in_kernel_one_bit_for_bit",
    "test_lane_library.py::test_the_gain_by_symbol_equals_in_kernel_and_numpy",
    "test_lane_library.py::test_the_cholesky_test_by_symbol_and_the_lu_beside_the_shims_equal_the_in_kernel_ones",
    "test_inline.py::test_concurrent_calls_from_threads_give_the_sequential_result",
    "test_lane_algebra.py::test_every_lane_equals_the_dense_lu_bit_for_bit[lanes-1-1]",
    # end-to-end comparisons with outside oracles, subprocess CLIs, worker pools, property runs
    "test_changedetection_imm_closedloop.py::test_closed_loop_equals_a_filterpy_and_scipy_loop",
    "test_engine.py::test_engine_equals_the_per_step_oracle[numpy]",
    "test_components_policies.py::test_policy_runs_compiled_and_equals_its_numpy_reference[policy0",
    "test_cli_reproduce.py::test_subprocess_with_figures",
    "test_experiment_spec.py::test_random_specifications_round_trip_through_toml_and_run_to_identical_tables",
    "test_cli_theory.py::test_margin_honours_a_three_mode_study",
    "test_cli_theory.py::test_codesign_honours_a_three_mode_study",
    "test_detectors_study.py::test_worker_processes_and_chunks_give_the_same_tables",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        nodeid = item.nodeid.removeprefix("tests/")
        if nodeid.startswith(SLOW):
            item.add_marker(pytest.mark.slow)


def load_oracle() -> ModuleType:
    """``tests/oracle.py`` as a module, whether or not ``tests`` is a package."""
    if "dcgame_test_oracle" in sys.modules:
        return sys.modules["dcgame_test_oracle"]
    spec = importlib.util.spec_from_file_location("dcgame_test_oracle", TESTS / "oracle.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    sys.modules["dcgame_test_oracle"] = module
    return module


@pytest.fixture(scope="session")
def model() -> SwitchedLinearModel:
    return paper_model()


@pytest.fixture(scope="session")
def oracle() -> ModuleType:
    return load_oracle()


def make_batch(
    model: SwitchedLinearModel,
    schedules: np.ndarray,
    seeds: list[int],
    cases: list[tuple[int, int, float, float]],
) -> TrajectoryBatch:
    """A batch from distinct schedules (S, T), seeds, and cases (schedule row, seed row, r_s, β)."""
    schedules = np.atleast_2d(np.asarray(schedules, dtype=np.int64))
    w, v = noise_for_seeds(seeds, model.W, model.V, schedules.shape[1])
    cases_arr = np.array(cases, dtype=float)
    return TrajectoryBatch(
        schedules=schedules,
        schedule_index=cases_arr[:, 0].astype(np.int64),
        w=w,
        v=v,
        noise_index=cases_arr[:, 1].astype(np.int64),
        R=weight_matrices(cases_arr[:, 2], model.n_inputs),
        beta=cases_arr[:, 3].copy(),
    )


def random_stabilisable(rng: np.random.Generator, n: int, m: int, batch: tuple[int, ...] = ()):
    """Random (A, B, Q, R): A with spectral radius up to ~1.4, B generic (controllable a.s.),
    Q = GᵀG + 0.1 I (so (A, Q) is observable), R symmetric positive definite."""
    A = rng.standard_normal((*batch, n, n))
    radius = np.max(np.abs(np.linalg.eigvals(A)), axis=-1)[..., None, None]
    A = A / radius * rng.uniform(0.3, 1.4, size=(*batch, 1, 1))
    B = rng.standard_normal((*batch, n, m))
    G = rng.standard_normal((*batch, n, n))
    Q = np.swapaxes(G, -1, -2) @ G + 0.1 * np.eye(n)
    F = rng.standard_normal((*batch, m, m))
    R = F @ np.swapaxes(F, -1, -2) + 0.5 * np.eye(m)
    return A, B, Q, R
