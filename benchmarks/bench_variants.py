"""Paired steady rates of the pruned default kernel against the kernel with the warm-start history.

``BeliefLQR``'s default warm start (``"previous"``) keeps no history, so its kernel is composed
without the reuse/predictor bookkeeping (``BeliefLQR.compiled_constants`` folded in by the
composer). The kernel with that code compiled in is the one ``"reuse"`` and ``"predict"`` run,
and its generated source is byte for byte the default kernel's before the pruning; run with the
options off (``"previous"``) it does what the default kernel did. This benchmark times both, in
one process, on the paper's Part II workload (the lanes layout, exact DARE), alternating call by
call, and prints medians of wall time and process CPU time, rates, their ratios (pruned / full) and whether
the results are bit-identical. Both kernels are compiled (or loaded from the cache) first.

Run: ``python benchmarks/bench_variants.py [--seeds 40] [--repeats 6]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import numpy as np

from dcgame.components.control import BeliefLQR
from dcgame.engine import simulate
from dcgame.engine.kernels.lanes import LANE_WIDTHS
from dcgame.studies.paper import part2_sweep

FIELDS = ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats", "diverged_at")


@dataclasses.dataclass(frozen=True, eq=False)
class HistoryCompiledIn(BeliefLQR):
    """``"previous"`` on the kernel with the warm-start history compiled in (switched off by the
    run-time options): the default kernel as it was before the pruning."""

    def compiled_constants(self) -> dict[str, bool]:
        return {"BELIEF_LQR_HISTORY": True}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=40, help="Part II seeds (35 trajectories each)")
    parser.add_argument("--repeats", type=int, default=6)
    args = parser.parse_args()

    sweep = part2_sweep(args.seeds)
    model = sweep.model
    batch, _ = sweep.streaming_batch()
    steps = batch.size * sweep.horizon
    small = part2_sweep(1).streaming_batch()[0]
    kernels = {"full": HistoryCompiledIn(), "pruned": BeliefLQR()}

    def run(label: str, b):
        return simulate(model, b, backend="numba", kernel="lanes", control=kernels[label])

    for label in kernels:  # compile or load both before timing
        run(label, small)
    wall = {label: [] for label in kernels}
    cpu = {label: [] for label in kernels}
    results = {}
    for r in range(args.repeats):
        for label in ("full", "pruned") if r % 2 == 0 else ("pruned", "full"):
            t, c = time.perf_counter(), time.process_time()
            results[label] = run(label, batch)
            wall[label].append(time.perf_counter() - t)
            cpu[label].append(time.process_time() - c)
    print(
        f"paired kernel rates: Part II exact, {batch.size} trajectories x T={sweep.horizon}, "
        f"{LANE_WIDTHS['lanes']} lanes, "
        f"medians of {args.repeats} alternating repeats, load {os.getloadavg()[0]:.1f}"
    )
    head = f"{'kernel':<7} {'wall s':>8} {'CPU s':>8} {'traj-steps/s':>14}"
    print(f"{head} {'pruned/full wall':>17} {'per CPU-s':>10}")
    for label in kernels:
        w, c = statistics.median(wall[label]), statistics.median(cpu[label])
        ratio = ""
        if label == "pruned":
            wf, cf = statistics.median(wall["full"]), statistics.median(cpu["full"])
            ratio = f"{wf / w:>17.3f} {cf / c:>10.3f}"
        print(f"{label:<7} {w:>8.3f} {c:>8.3f} {steps / w:>14,.0f} {ratio}")
    pairs = [(round(a, 3), round(b, 3)) for a, b in zip(cpu["full"], cpu["pruned"], strict=True)]
    print("per repeat, CPU s (full, pruned):", pairs)
    differ = [
        n for n in FIELDS
        if not np.array_equal(getattr(results["full"], n), getattr(results["pruned"], n), equal_nan=True)
    ]  # fmt: skip
    print(f"results bit-identical (NaN = NaN): {not differ}" + (f"; differ: {differ}" if differ else ""))


if __name__ == "__main__":
    main()
