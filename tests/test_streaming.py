"""Time blocks and streamed noise: a run split into blocks equals one run; memory stays flat in T."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.model import paper_model
from dcgame.noise import NoiseStream, noise_for_seeds
from dcgame.schedules import PeriodicSchedule
from dcgame.studies.paper import part1_sweep
from dcgame.studies.sweep import Scenario, Sweep, run_sweep, tabulate


def test_noise_stream_blocks_concatenate_to_the_protocol_draw():
    model = paper_model()
    w, v = noise_for_seeds([1, 1018], model.W, model.V, 700)
    stream = NoiseStream([1, 1018], model.W, model.V, 700, skip_chunk=101)
    blocks = [stream.block(a, b) for a, b in ((0, 1), (1, 333), (333, 700))]
    np.testing.assert_array_equal(np.concatenate([b[0] for b in blocks], axis=1), w)
    np.testing.assert_array_equal(np.concatenate([b[1] for b in blocks], axis=1), v)
    with pytest.raises(ValueError, match="starting at 700"):
        stream.block(0, 10)


@pytest.mark.parametrize("block_steps", [1, 7, 200, 599])
def test_blocked_run_equals_single_block(block_steps):
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    whole = simulate(sweep.model, batch, block_steps=10_000)
    split = simulate(sweep.model, batch, block_steps=block_steps)
    for name in (
        "J_total",
        "E_pi",
        "E_K",
        "delays",
        "switch_times",
        "switch_from",
        "switch_to",
        "n_switches",
    ):
        np.testing.assert_array_equal(getattr(split, name), getattr(whole, name), err_msg=name)


def test_streaming_batch_equals_array_batch_and_tables_agree():
    sweep = part1_sweep()
    batch, labels = sweep.batch()
    streamed, labels2 = sweep.streaming_batch()
    a = simulate(sweep.model, batch)
    b = simulate(sweep.model, streamed, block_steps=128)
    for name in ("J_total", "E_pi", "E_K", "delays", "switch_times"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    # directions recorded by the engine agree with the schedules themselves
    rows, cols = np.nonzero(a.switch_times >= 0)
    modes = batch.schedules[batch.schedule_index[rows]]
    np.testing.assert_array_equal(
        a.switch_from[rows, cols], modes[np.arange(len(rows)), a.switch_times[rows, cols] - 1]
    )
    np.testing.assert_array_equal(
        a.switch_to[rows, cols], modes[np.arange(len(rows)), a.switch_times[rows, cols]]
    )
    table = tabulate(labels, a, sweep.baseline_r_s)
    pd_equal = run_sweep(sweep).runs
    np.testing.assert_array_equal(table.runs["J_total"].to_numpy(), pd_equal["J_total"].to_numpy())
    # the numpy path materialises a streaming batch
    sub = simulate(sweep.model, streamed, backend="numpy")
    np.testing.assert_allclose(sub.J_total, a.J_total, rtol=1e-10)


def _long_sweep(horizon: int) -> Sweep:
    return Sweep(paper_model(), (Scenario("H200_beta8", PeriodicSchedule(200), 8.0),), (0.25, 4.0), (7,),
                 horizon, 0.25)  # fmt: skip


def test_long_horizon_beta8_finite_and_memory_flat_in_T():
    def peak(horizon: int):
        tracemalloc.start()
        result = run_sweep(_long_sweep(horizon))
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return result, top

    short, short_peak = peak(10_000)
    long, long_peak = peak(100_000)
    runs = long.runs
    assert np.all(np.isfinite(runs[["J_total", "E_pi", "E_K", "aggregate_delay"]].to_numpy(dtype=float)))
    # every one of the (T-1)//H switches is listed and detected (the belief never gets stuck)
    assert len(long.delays) == 2 * ((100_000 - 1) // 200)
    assert not long.delays["failed"].any()
    # ten times the horizon: the per-switch table grows tenfold (it is output), the rest must not
    per_switch_bytes = 2 * 8 * 6 * len(long.delays)
    assert long_peak < short_peak + per_switch_bytes + 4_000_000, (short_peak, long_peak)


def test_block_steps_checked():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    with pytest.raises(DcgameError, match="block_steps"):
        simulate(sweep.model, batch, block_steps=0)


def test_markov_schedule_blocks_continue_one_chain():
    from dcgame.schedules import MarkovSchedule

    chain = MarkovSchedule(np.array([[0.9, 0.1, 0.0], [0.05, 0.9, 0.05], [0.2, 0.0, 0.8]]), seed=7)
    whole = chain.modes(1000)
    for size in (1, 97, 1000):
        blocks = [chain.modes_block(a, min(1000, a + size)) for a in range(0, 1000, size)]
        np.testing.assert_array_equal(np.concatenate(blocks), whole)
    np.testing.assert_array_equal(chain.modes_block(300, 400), whole[300:400])  # out of order: recomputed
