"""Scalar compiled kernel against the SIMD lanes kernel, exact engine and gain table.

Prints trajectory-steps per second (medians of ``--repeats``, repeats interleaved so that both
kernels see the same machine load) of :func:`dcgame.kernel.run_block` and of
:func:`dcgame.kernel_lanes.run_block_lanes`, both driven by the engine's own state setup
(``simulate(kernel="scalar")`` and ``simulate(kernel="lanes")``), on the paper's Part II
batch (T = 600), their ratio, the counted flops per step and the achieved GFlop/s. It checks that
both kernels return the same numbers. With ``--compile-time`` it also times the lanes kernel's
first compilation in a subprocess with an empty numba cache.

Run: ``python benchmarks/bench_lanes.py [--seeds 100] [--repeats 3] [--compile-time]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from dcgame.engine import LANE_WIDTHS, flops_per_step, numba_threads, simulate
from dcgame.gaintable import build_gain_table
from dcgame.studies.paper import part2_sweep

LANES = LANE_WIDTHS["lanes"]


def run(name: str, model, batch, **kwargs):
    """``simulate`` on the compiled path with the ``name`` block kernel ("scalar" or "lanes")."""
    return simulate(model, batch, backend="numba", kernel=name, **kwargs)


def compile_seconds() -> float:
    """Seconds of the lanes kernel's first call in a fresh process with an empty numba cache."""
    code = (
        "import time\n"
        "from dcgame.engine import simulate\n"
        "from dcgame.studies.paper import part2_sweep\n"
        "s = part2_sweep(1); b = s.streaming_batch()[0]\n"
        "simulate(s.model, b, kernel='scalar')\n"  # compiled first, so only the lanes kernel is timed
        "t = time.perf_counter(); simulate(s.model, b, kernel='lanes'); print(time.perf_counter() - t)\n"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, DCGAME_CACHE_DIR=cache)
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="Part II seeds (35 trajectories each)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compile-time", action="store_true", help="also time a cold compilation")
    args = parser.parse_args()
    repeats = max(3, args.repeats)

    sweep = part2_sweep(args.seeds)
    model = sweep.model
    batch, _ = sweep.streaming_batch()
    steps = batch.size * sweep.horizon
    table = build_gain_table(model, batch.R)
    small = part2_sweep(1).streaming_batch()[0]
    t0 = time.perf_counter()
    for name in ("scalar", "lanes"):  # JIT: load (or compile) both kernels before timing
        run(name, model, small)
    warm_up = time.perf_counter() - t0

    paths = {"exact": {}, "gain table": {"gain_table": table}}
    times = {(path, name): [] for path in paths for name in ("scalar", "lanes")}
    results = {}
    for _ in range(repeats):
        for path, kwargs in paths.items():
            for name in ("scalar", "lanes"):
                t = time.perf_counter()
                results[path, name] = run(name, model, batch, **kwargs)
                times[path, name].append(time.perf_counter() - t)

    n, m, p, M = model.n_states, model.n_inputs, model.n_outputs, model.n_modes
    newton = results["exact", "scalar"].dare_stats[:, 0].sum() / steps
    flops = {
        "exact": flops_per_step(n, m, p, M, newton),
        "gain table": flops_per_step(n, m, p, M, 0.0) + 2 * table.degree * m * n,
    }
    print(
        f"dcgame lanes benchmark: Part II, {batch.size} trajectories x T={sweep.horizon}, {LANES} lanes, "
        f"{os.cpu_count()} cpus, {numba_threads()} numba threads, medians of {repeats} (interleaved)"
    )
    print(
        f"{'path':<12} {'kernel':<7} {'wall s':>8} {'traj-steps/s':>14} {'GFlop/s':>8} {'lanes/scalar':>13}"
    )
    for path in paths:
        scalar_rate = steps / statistics.median(times[path, "scalar"])
        for name in ("scalar", "lanes"):
            seconds = statistics.median(times[path, name])
            rate = steps / seconds
            ratio = f"{rate / scalar_rate:>13.2f}" if name == "lanes" else ""
            print(
                f"{path:<12} {name:<7} {seconds:>8.3f} {rate:>14,.0f} "
                f"{rate * flops[path] / 1e9:>8.2f} {ratio}"
            )
    for path in paths:
        a, b = results[path, "scalar"], results[path, "lanes"]
        worst = max(
            float(np.nanmax(np.abs(getattr(b, name) - getattr(a, name)) / np.abs(getattr(a, name))))
            for name in ("J_total", "E_pi", "E_K")
        )
        same = all(
            np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True)
            for name in ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats")
        )
        print(f"{path}: max relative difference lanes vs scalar {worst:.1e}; bit-identical: {same}")
    print(f"flops/step: exact {flops['exact']:,.0f} (mean Newton iterations {newton:.3f}), "
          f"gain table {flops['gain table']:,.0f}; JIT load of both kernels {warm_up:.2f} s")  # fmt: skip
    if args.compile_time:
        print(f"lanes kernel cold compile + first call: {compile_seconds():.1f} s")


if __name__ == "__main__":
    main()
