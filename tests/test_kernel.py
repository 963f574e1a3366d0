"""The compiled kernel against the numpy reference path of the same engine."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.controller import weight_matrices
from dcgame.detector import DetectorConfig
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.model import SwitchedLinearModel
from dcgame.noise import noise_for_seeds
from dcgame.observers import steady_state_kalman_gains
from dcgame.schedules import FixedSchedule, PeriodicSchedule, SwitchTimesSchedule
from dcgame.studies.paper import part1_sweep

RTOL = 1e-10


def assert_same(a, b, rtol=RTOL):
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=0, err_msg=name)
    np.testing.assert_array_equal(a.switch_times, b.switch_times)
    np.testing.assert_array_equal(a.delays, b.delays)
    np.testing.assert_array_equal(a.n_switches, b.n_switches)
    np.testing.assert_array_equal(a.diverged_at, b.diverged_at)


@pytest.fixture(scope="module")
def paper_batch():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    return sweep.model, batch


def test_numba_equals_numpy_on_paper_part1(paper_batch):
    model, batch = paper_batch
    assert_same(simulate(model, batch, backend="numba"), simulate(model, batch, backend="numpy"))


def test_traces_agree_between_backends(paper_batch):
    model, batch = paper_batch
    rows = np.array([3, 11, 30])
    sub = _subset(batch, rows)
    fast = simulate(model, sub, backend="numba", traces=True).traces
    slow = simulate(model, sub, backend="numpy", traces=True).traces
    for name in ("state", "input", "estimate", "belief", "loglik", "gain", "mode"):
        np.testing.assert_allclose(fast[name], slow[name], rtol=1e-9, atol=1e-12, err_msg=name)


def _subset(batch: TrajectoryBatch, rows: np.ndarray) -> TrajectoryBatch:
    return TrajectoryBatch(
        schedules=batch.schedules,
        schedule_index=batch.schedule_index[rows],
        w=batch.w,
        v=batch.v,
        noise_index=batch.noise_index[rows],
        R=batch.R[rows],
        beta=batch.beta[rows],
    )


def test_kernel_results_do_not_depend_on_batch_composition(paper_batch):
    model, batch = paper_batch
    whole = simulate(model, batch, backend="numba")
    rng = np.random.default_rng(5)
    rows = rng.permutation(batch.size)[:9]
    part = simulate(model, _subset(batch, rows), backend="numba")
    for name in ("J_total", "E_pi", "E_K", "delays", "switch_times"):
        np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[rows], err_msg=name)


def random_three_mode_model(seed: int) -> SwitchedLinearModel:
    rng = np.random.default_rng(seed)
    n, m, p, M = 3, 2, 2, 3
    A = np.stack([0.3 * rng.standard_normal((n, n)) + np.diag(rng.uniform(0.7, 1.2, n)) for _ in range(M)])
    B = rng.standard_normal((M, n, m))
    C = rng.standard_normal((M, p, n))
    return SwitchedLinearModel(
        A=A,
        B=B,
        C=C,
        W=0.02 * np.eye(n),
        V=0.05 * np.eye(p),
        likelihood_cov=np.stack([0.1 * np.eye(p), 0.2 * np.eye(p), 0.15 * np.eye(p)]),
        Q=np.stack([np.eye(n), 2 * np.eye(n), np.diag([1.0, 2.0, 3.0])]),
        x0=np.array([1.0, -0.5, 0.3]),
    )


def three_mode_schedules(T: int) -> np.ndarray:
    """Three schedules over modes 0..2: a periodic cycle, explicit switch times, a fixed mode."""
    return np.stack(
        [
            PeriodicSchedule(40, cycle=(0, 2, 1)).modes(T),
            SwitchTimesSchedule(times=(30, 90), modes_after=(1, 2), initial=0).modes(T),
            FixedSchedule(2).modes(T),
        ]
    )


@pytest.mark.parametrize("use_transition", [False, True])
def test_numba_equals_numpy_three_modes(use_transition):
    model = random_three_mode_model(11)
    T = 150
    schedules = three_mode_schedules(T)
    w, v = noise_for_seeds([3, 4], model.W, model.V, T)
    N = 6
    batch = TrajectoryBatch(
        schedules=schedules,
        schedule_index=np.array([0, 1, 2, 0, 1, 2]),
        w=w,
        v=v,
        noise_index=np.array([0, 0, 1, 1, 0, 1]),
        R=np.stack(
            [np.diag([0.5, 2.0]), np.eye(2), 3 * np.eye(2), np.eye(2), np.diag([1.0, 4.0]), np.eye(2)]
        ),
        beta=np.array([1.0, 2.0, 0.5, 4.0, 1.0, 1.5]),
    )
    assert batch.size == N
    transition = np.array([[0.9, 0.05, 0.05], [0.1, 0.8, 0.1], [0.02, 0.08, 0.9]]) if use_transition else None
    detector = DetectorConfig(floor=1e-9, threshold=0.95, transition=transition)
    assert_same(
        simulate(model, batch, detector=detector, backend="numba"),
        simulate(model, batch, detector=detector, backend="numpy"),
    )


def sign_flip_model(a0: float, a1: float) -> SwitchedLinearModel:
    """A scalar two-mode plant whose mode 1 reverses the input's sign (B_1 = −B_0)."""
    return SwitchedLinearModel(
        A=np.array([[[a0]], [[a1]]]),
        B=np.array([[[1.0]], [[-1.0]]]),
        C=np.array([[[1.0]], [[1.0]]]),
        W=np.array([[0.01]]),
        V=np.array([[0.01]]),
        likelihood_cov=np.array([[[0.1]], [[0.1]]]),
        Q=np.array([[[1.0]], [[1.0]]]),
        x0=np.array([1.0]),
    )


def one_trajectory(
    model: SwitchedLinearModel, modes: np.ndarray, *, r_s: float, beta: float
) -> TrajectoryBatch:
    """A batch of one trajectory on noise seed 1."""
    w, v = noise_for_seeds([1], model.W, model.V, len(modes))
    return TrajectoryBatch(
        schedules=modes[None], schedule_index=np.array([0]), w=w, v=v, noise_index=np.array([0]),
        R=weight_matrices(np.array([r_s]), model.n_inputs), beta=np.array([beta]),
    )  # fmt: skip


def test_fixed_gain_observer_agrees(paper_batch):
    model, batch = paper_batch
    gains = steady_state_kalman_gains(model)
    sub = _subset(batch, np.arange(0, batch.size, 5))
    assert_same(
        simulate(model, sub, observer_gains=gains, backend="numba"),
        simulate(model, sub, observer_gains=gains, backend="numpy"),
    )


def test_divergence_marked_identically():
    # Mode 1 reverses the input's sign and is unstable; with a detector that barely listens
    # (β tiny) and starts sure of mode 0, the controller keeps pushing the wrong way and the state runs away.
    model = sign_flip_model(0.5, 1.6)
    T = 200
    w, v = noise_for_seeds([1], model.W, model.V, T)
    batch = TrajectoryBatch(
        schedules=np.stack(
            [FixedSchedule(0).modes(T), SwitchTimesSchedule(times=(1,), modes_after=(1,), initial=0).modes(T)]
        ),
        schedule_index=np.array([0, 1]),
        w=w,
        v=v,
        noise_index=np.array([0, 0]),
        R=weight_matrices(np.array([0.1, 0.1]), 1),
        beta=np.array([1e-9, 1e-9]),
    )
    # The detector starts all but certain of θ_0 = 0 (weight 1e6 before renormalising); the
    # second trajectory switches to mode 1 at k = 1.
    detector = DetectorConfig(initial_weight=1e6)
    fast = simulate(model, batch, detector=detector, backend="numba", divergence_bound=1e3)
    slow = simulate(model, batch, detector=detector, backend="numpy", divergence_bound=1e3)
    assert fast.diverged_at[0] == -1 and fast.diverged_at[1] > 0
    assert np.isnan(fast.J_total[1]) and np.isfinite(fast.J_total[0])
    # Marked exactly at the first step whose state exceeds the bound in an unbounded run.
    free = simulate(model, batch, detector=detector, backend="numpy", divergence_bound=1e300, traces=True)
    first = int(np.argmax(np.abs(free.traces["state"][1, :, 0]) > 1e3))
    assert first > 0 and fast.diverged_at[1] == first
    assert_same(fast, slow)


def test_backend_argument_is_checked(paper_batch):
    from dcgame.errors import DcgameError

    model, batch = paper_batch
    with pytest.raises(DcgameError, match="backend"):
        simulate(model, batch, backend="fortran")


def test_results_do_not_depend_on_the_number_of_threads(paper_batch):
    import numba

    model, batch = paper_batch
    previous = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = {k: simulate(model, batch, kernel=k) for k in ("scalar", "lanes")}
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = {k: simulate(model, batch, kernel=k) for k in ("scalar", "lanes")}
    finally:
        numba.set_num_threads(previous)
    for k in ("scalar", "lanes"):
        for name in ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats"):
            np.testing.assert_array_equal(getattr(two[k], name), getattr(one[k], name), err_msg=f"{k} {name}")
    np.testing.assert_array_equal(one["lanes"].J_total, one["scalar"].J_total)  # the kernels agree too


def test_thread_slices_cover_every_trajectory_once():
    from dcgame.engine import thread_slices

    for N in (0, 1, 7, 8, 49, 70, 1001):
        for threads in (1, 2, 3, 16):
            for align in (1, 8):
                parts = thread_slices(N, threads, align)
                covered = np.concatenate([np.arange(N)[p] for p in parts]) if parts else np.array([])
                np.testing.assert_array_equal(covered, np.arange(N))
                assert len(parts) <= max(1, threads)
                assert all(p.start % align == 0 for p in parts)


@pytest.mark.parametrize("kernel", ["scalar", "lanes", None])
def test_unsolvable_riccati_equation_is_an_error_on_every_backend(kernel):
    # B_1 = -B_0 with a belief held at (0.5, 0.5): the averaged input matrix is zero while A is
    # unstable, so no stabilising DARE solution exists. No backend may return numbers for it.
    from dcgame.errors import DcgameError

    model = sign_flip_model(1.2, 1.2)
    batch = one_trajectory(model, FixedSchedule(0).modes(20), r_s=1.0, beta=1.0)
    detector = DetectorConfig(initial_weight=0.5)  # the likelihoods of the two modes are identical
    options = {"backend": "numpy"} if kernel is None else {"backend": "numba", "kernel": kernel}
    with pytest.raises(DcgameError, match="DARE"), np.errstate(all="ignore"):
        simulate(model, batch, detector=detector, **options)


def test_bad_engine_inputs_are_named(paper_batch):
    import dataclasses

    from dcgame.errors import DcgameError

    model, batch = paper_batch
    cases = [
        ({"observer_gains": np.zeros((1, 2, 3, 3))}, None, "observer_gains: expected shape"),
        ({"observer_gains": np.zeros((0, 2, 3, 2))}, None, "observer_gains: expected shape"),
        ({"observer_gains": np.full((1, 2, 3, 2), np.nan)}, None, "observer_gains: contains non-finite"),
        ({}, {"beta": batch.beta[:, None]}, r"batch.beta: expected shape \(49,\)"),
        ({}, {"schedule_index": batch.schedule_index.astype(float)}, "schedule_index: expected integers"),
        ({}, {"beta": batch.beta[:0], "schedule_index": batch.schedule_index[:0], "noise_index":
              batch.noise_index[:0], "R": batch.R[:0]}, "at least one trajectory"),
    ]  # fmt: skip
    for options, change, message in cases:
        bad = dataclasses.replace(batch, **change) if change else batch
        with pytest.raises(DcgameError, match=message):
            simulate(model, bad, **options)


def test_a_diverged_run_is_not_counted_as_a_failed_detection():
    model = sign_flip_model(0.5, 1.6)
    batch = one_trajectory(model, PeriodicSchedule(50).modes(200), r_s=0.1, beta=1e-9)
    result = simulate(model, batch, detector=DetectorConfig(initial_weight=1e6), divergence_bound=1e3)
    assert result.diverged_at[0] > 50  # after the first switch, which it never detects
    assert result.n_switches[0] == 3 and np.isnan(result.delays[0, :3]).all()
    assert result.failed_switches[0] == 0 and np.isnan(result.aggregate_delay[0])


def test_compile_status_and_ensure_compiled_announce_only_what_is_not_cached(paper_batch, monkeypatch):
    import dcgame.engine.api as api
    from dcgame.engine import compile_status, ensure_compiled, resolve_components

    model, batch = paper_batch
    components = resolve_components(model)
    simulate(model, batch, kernel="scalar")  # loads (or compiles) the default 1-lane kernel
    status = compile_status(components, 1)
    assert status["loaded"] and status["cached"] and status["estimate_s"] == 0.0
    assert status["path"].endswith(".py") and "dcgame_kernel_l1_" in status["path"]
    said = []
    done = ensure_compiled(model, announce=lambda message, seconds: said.append(message))
    assert said == [] and done["compiled_s"] == 0.0
    # As a fresh installation would see it: not loaded, not on disk -> announced, then compiled.
    fresh = dict(status, loaded=False, cached=False, estimate_s=15.0)
    monkeypatch.setattr(api, "compile_status", lambda *args: fresh if not said else status)
    recorded = []  # what the installation learns of its compile speed (not written here)
    monkeypatch.setattr(
        api, "record_compile", lambda announced, measured: recorded.append((announced, measured))
    )
    done = ensure_compiled(model, announce=lambda message, seconds: said.append((message, seconds)))
    assert said == [("compiling kernels, once per installation: ~15 s", 15.0)]
    assert done["loaded"] and done["compiled_s"] > 0.0
    assert recorded == [(15.0, done["compiled_s"])]
