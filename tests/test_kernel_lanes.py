"""The lanes layout (16 lanes) of the composed kernel against the 1-lane layout, through the engine's
own state setup.

Both layouts are generated from the same component code and driven by
``engine.compiled.simulate_compiled`` (``simulate(kernel="scalar")`` and ``simulate(kernel="lanes")``),
so they see identical state, accumulator and noise arrays; both are also compared with the numpy
reference driver in tests/test_kernel.py.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

import dcgame.engine.api as api_module
from dcgame.controller import weight_matrices
from dcgame.detector import DetectorConfig
from dcgame.engine import LANE_WIDTHS, TrajectoryBatch, simulate
from dcgame.gaintable import build_gain_table
from dcgame.model import SwitchedLinearModel
from dcgame.noise import noise_for_seeds
from dcgame.schedules import FixedSchedule, SwitchTimesSchedule
from dcgame.studies.paper import part1_sweep, part2_sweep
from test_kernel import random_three_mode_model, three_mode_schedules

RTOL = 1e-12
LANES = LANE_WIDTHS["lanes"]


@contextlib.contextmanager
def counting(lanes: int):
    """Fails the test unless the engine ran the compiled kernel of width ``lanes``."""
    calls = []
    original = api_module.simulate_compiled

    def counted(*args):
        calls.append(args[-1])
        return original(*args)

    api_module.simulate_compiled = counted
    try:
        yield
    finally:
        api_module.simulate_compiled = original
    assert calls and set(calls) == {lanes}, f"the engine ran kernels of widths {calls}, expected {lanes}"


def run_both(model, batch, **kwargs):
    with counting(1):
        scalar = simulate(model, batch, backend="numba", kernel="scalar", **kwargs)
    with counting(LANES):
        lanes = simulate(model, batch, backend="numba", kernel="lanes", **kwargs)
    return scalar, lanes


def assert_same(a, b, rtol=RTOL):
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=rtol, atol=0, err_msg=name)
    for name in ("switch_times", "switch_from", "switch_to", "delays", "n_switches", "diverged_at"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    # Per trajectory the same Newton iterations and doubling fallbacks: each lane iterated alone.
    np.testing.assert_array_equal(b.dare_stats, a.dare_stats)


def subset(batch: TrajectoryBatch, rows: np.ndarray) -> TrajectoryBatch:
    return TrajectoryBatch(
        schedules=batch.schedules, schedule_index=batch.schedule_index[rows], w=batch.w, v=batch.v,
        noise_index=batch.noise_index[rows], R=batch.R[rows], beta=batch.beta[rows],
    )  # fmt: skip


@pytest.fixture(scope="module")
def part1():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    return sweep.model, batch


@pytest.fixture(scope="module")
def part2():
    sweep = part2_sweep(2)  # 70 trajectories: 4 full groups of 16 and a tail of 6
    batch, _ = sweep.streaming_batch()
    assert batch.size % LANES != 0
    return sweep.model, batch


def test_paper_part1_equals_scalar_kernel(part1):
    model, batch = part1
    assert_same(*run_both(model, batch))


def test_paper_part2_streaming_equals_scalar_kernel(part2):
    model, batch = part2
    scalar, lanes = run_both(model, batch)
    assert_same(scalar, lanes)
    assert np.any(scalar.dare_stats[:, 0] != scalar.dare_stats[0, 0])  # lanes of a group do differ


def test_gain_table_equals_scalar_kernel(part2):
    model, batch = part2
    table = build_gain_table(model, batch.R)
    assert_same(*run_both(model, batch, gain_table=table))


def test_traces_equal_scalar_kernel(part1):
    model, batch = part1
    sub = subset(batch, np.array([3, 11, 30]))
    scalar, lanes = run_both(model, sub, traces=True)
    for name in ("state", "input", "estimate", "belief", "loglik", "gain", "mode"):
        np.testing.assert_allclose(lanes.traces[name], scalar.traces[name], rtol=RTOL, atol=0, err_msg=name)


def test_blocks_of_seven_steps_equal_one_block(part2):
    model, batch = part2
    with counting(LANES):
        one = simulate(model, batch, backend="numba", kernel="lanes")
        split = simulate(model, batch, backend="numba", kernel="lanes", block_steps=7)
    assert_same(one, split, rtol=0)


@pytest.mark.parametrize("use_transition", [False, True])
def test_three_modes_two_inputs_equal_scalar_kernel(use_transition):
    model = random_three_mode_model(11)
    T = 150
    schedules = three_mode_schedules(T)
    w, v = noise_for_seeds([3, 4], model.W, model.V, T)
    rng = np.random.default_rng(2)
    N = 11
    diag = rng.uniform(0.3, 4.0, size=(N, 2))
    batch = TrajectoryBatch(
        schedules=schedules, schedule_index=rng.integers(0, 3, N), w=w, v=v,
        noise_index=rng.integers(0, 2, N), R=np.stack([np.diag(d) for d in diag]),
        beta=rng.uniform(0.5, 4.0, N),
    )  # fmt: skip
    transition = np.array([[0.9, 0.05, 0.05], [0.1, 0.8, 0.1], [0.02, 0.08, 0.9]]) if use_transition else None
    detector = DetectorConfig(floor=1e-9, threshold=0.95, transition=transition)
    assert_same(*run_both(model, batch, detector=detector))


def test_divergence_equals_scalar_kernel():
    # The runaway model of tests/test_kernel.py: mode 1 reverses the input's sign and is unstable,
    # and a detector that barely listens keeps pushing the wrong way.
    model = SwitchedLinearModel(
        A=np.array([[[0.5]], [[1.6]]]), B=np.array([[[1.0]], [[-1.0]]]), C=np.array([[[1.0]], [[1.0]]]),
        W=np.array([[0.01]]), V=np.array([[0.01]]), likelihood_cov=np.array([[[0.1]], [[0.1]]]),
        Q=np.array([[[1.0]], [[1.0]]]), x0=np.array([1.0]),
    )  # fmt: skip
    T = 200
    w, v = noise_for_seeds([1, 2], model.W, model.V, T)
    schedules = np.stack(
        [FixedSchedule(0).modes(T), SwitchTimesSchedule(times=(1,), modes_after=(1,), initial=0).modes(T)]
    )
    N = 10  # a diverging and a healthy trajectory in the same group, and a tail group
    batch = TrajectoryBatch(
        schedules=schedules, schedule_index=np.arange(N) % 2, w=w, v=v, noise_index=(np.arange(N) // 2) % 2,
        R=weight_matrices(np.linspace(0.1, 1.0, N), 1), beta=np.full(N, 1e-9),
    )  # fmt: skip
    detector = DetectorConfig(initial_weight=1e6)
    scalar, lanes = run_both(model, batch, detector=detector, divergence_bound=1e3)
    assert np.any(scalar.diverged_at > 0) and np.any(scalar.diverged_at == -1)
    assert_same(scalar, lanes)


def test_a_trajectory_does_not_depend_on_its_lane_mates(part2):
    # The same trajectories placed in other groups, lanes and neighbours give bit-identical numbers.
    model, streaming = part2
    batch = streaming.materialise(model)
    with counting(LANES):
        whole = simulate(model, batch, backend="numba", kernel="lanes")
        rng = np.random.default_rng(7)
        for size in (5, 13, 29):
            rows = rng.permutation(batch.size)[:size]
            part = simulate(model, subset(batch, rows), backend="numba", kernel="lanes")
            for name in ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats"):
                np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[rows], err_msg=name)
