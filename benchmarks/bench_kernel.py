"""Speed of the compiled kernel against the plain loop and against the arithmetic limit.

Prints, in one run, trajectory-steps per second (medians over repeats) of

- the plain per-step loop of ``tests/oracle.py`` (scipy DARE every step), a few trajectories;
- the batched exact engine (compiled kernel, warm-started Newton–Kleinman DARE);
- the optional gain table (piecewise-Chebyshev K(π), two-mode plants);

their ratios, the measured mean Newton iterations per step, the counted flops of one
trajectory-step (:func:`dcgame.kernel.flops_per_step`), the achieved GFlop/s, and the flop-limit
estimate: the machine's dgemm rate (numpy/BLAS, all cores) divided by the flops per step, i.e.
the trajectory-steps per second the algorithm would reach if every core ran at BLAS speed.

Run: ``python benchmarks/bench_kernel.py [--seeds 200] [--repeats 5]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import load_oracle, timed  # noqa: E402
from dcgame.engine import (  # noqa: E402
    flops_per_step,
    numba_threads,
    simulate,  # noqa: E402
)
from dcgame.gaintable import build_gain_table  # noqa: E402
from dcgame.studies.paper import part2_sweep  # noqa: E402


def dgemm_rate(size: int = 2000, repeats: int = 3) -> float:
    """Flop/s of a size×size matrix product (BLAS, all threads): a practical machine peak."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((size, size)), rng.standard_normal((size, size))
    a @ b
    best = min(timed(lambda: a @ b, repeats))
    return 2.0 * size**3 / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200, help="Part II seeds (35 trajectories each)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--oracle-trajectories", type=int, default=2)
    parser.add_argument("--kernel", choices=("lanes", "scalar"), default="lanes", help="compiled kernel")
    args = parser.parse_args()

    sweep = part2_sweep(args.seeds)
    batch, _ = sweep.streaming_batch()
    n = sweep.model.n_states
    steps = batch.size * sweep.horizon
    table = build_gain_table(sweep.model, batch.R)
    table_error = table.max_gain_error(sweep.model)

    kernel = args.kernel
    small = part2_sweep(1).streaming_batch()[0]
    simulate(sweep.model, small, kernel=kernel)  # JIT cache load
    simulate(sweep.model, small, kernel=kernel, gain_table=table)
    exact_result = simulate(sweep.model, batch, kernel=kernel)
    t_exact = statistics.median(timed(lambda: simulate(sweep.model, batch, kernel=kernel), args.repeats))
    t_table = statistics.median(
        timed(lambda: simulate(sweep.model, batch, kernel=kernel, gain_table=table), args.repeats)
    )

    oracle = load_oracle()
    scenario = sweep.scenarios[1]
    modes = scenario.schedule.modes(sweep.horizon)
    cases = [(sweep.r_s[j % len(sweep.r_s)], sweep.seeds[j]) for j in range(args.oracle_trajectories)]
    t_loop = statistics.median(
        timed(lambda: [oracle.simulate_one(sweep.model, modes, r, scenario.beta, s) for r, s in cases], 3)
    )
    loop_rate = len(cases) * sweep.horizon / t_loop

    newton = exact_result.dare_stats[:, 0].sum() / steps
    fallbacks = exact_result.dare_stats[:, 1].sum() / steps
    m, p, M = sweep.model.n_inputs, sweep.model.n_outputs, sweep.model.n_modes
    flops_exact = flops_per_step(n, m, p, M, newton)
    flops_table = flops_per_step(n, m, p, M, 0.0) + 2 * table.degree * m * n
    peak = dgemm_rate()

    exact_rate, table_rate = steps / t_exact, steps / t_table
    print(
        f"dcgame kernel benchmark ({kernel} kernel): {batch.size} trajectories x T={sweep.horizon}, "
        f"{os.cpu_count()} cpus, {numba_threads()} numba threads, medians of {args.repeats}"
    )
    print(f"{'path':<34} {'wall s':>8} {'traj-steps/s':>14} {'x loop':>9} {'x exact':>8}")
    for label, seconds, rate in (
        ("per-step loop (scipy DARE)", t_loop, loop_rate),
        ("exact engine (compiled)", t_exact, exact_rate),
        ("gain table (compiled)", t_table, table_rate),
    ):
        print(
            f"{label:<34} {seconds:>8.3f} {rate:>14,.0f} {rate / loop_rate:>9.0f} {rate / exact_rate:>8.2f}"
        )
    print()
    print(f"mean Newton-Kleinman iterations per step: {newton:.3f}; doubling fallbacks/step: {fallbacks:.2e}")
    print(f"gain table: {table.intervals} intervals x degree {table.degree}; max |K error| "
          f"{table_error[0]:.2e} (relative {table_error[1]:.2e})")  # fmt: skip
    print(f"{'':<34} {'flops/step':>10} {'GFlop/s':>9} {'limit traj-steps/s':>20} {'of limit':>9}")
    for label, flops, rate in (
        ("exact engine", flops_exact, exact_rate),
        ("gain table", flops_table, table_rate),
    ):
        limit = peak / flops
        print(f"{label:<34} {flops:>10,.0f} {rate * flops / 1e9:>9.2f} {limit:>20,.0f} {rate / limit:>9.1%}")
    print(f"machine dgemm rate (BLAS, all cores): {peak / 1e9:.1f} GFlop/s")


if __name__ == "__main__":
    main()
