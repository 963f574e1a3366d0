"""Compiled speed of the remedies in the closed loop against the remedy-free step, same process.

Trajectory-steps per second of ``dcgame.engine.simulate`` on the paper's Part II rows (seeds from
1018, every scenario and r_s, T = 600), for the remedy-free step (belief LQR, no excitation, the
paper's metrics) and for each remedy (with the CostMetrics accumulators, as a remedies study runs
them). Medians of repeats, ratios time(remedy) / time(remedy-free); the target is ≤ 1.5. Kernels are
compiled (or loaded) before timing.

    python benchmarks/bench_remedies_compiled.py [--seeds 20] [--repeats 5] [--kernel scalar|lanes]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dcgame.engine import ensure_compiled, resolve_components, simulate
from dcgame.remedies import ActiveDesign, BeliefProbing, CostMetrics, Dither, MarkovJumpLQR, RobustGain
from dcgame.studies.paper import part2_sweep

PI = np.array([[0.99, 0.01], [0.01, 0.99]])

CASES = {
    "remedy-free (paper metrics)": {},
    "remedy-free + CostMetrics": {"metrics": CostMetrics()},
    "dither σ=0.1": {"excitation": Dither(sigma=0.1), "metrics": CostMetrics()},
    "probing entropy": {"excitation": BeliefProbing(sigma_max=0.2), "metrics": CostMetrics()},
    "probing evidence W=20": {
        "excitation": BeliefProbing(sigma_max=0.2, trigger="evidence"),
        "metrics": CostMetrics(),
    },
    "active design (m=1)": {"excitation": ActiveDesign(delta_max=0.3, weight=0.1), "metrics": CostMetrics()},
    "mjls belief": {"control": MarkovJumpLQR(transition=PI, use="belief"), "metrics": CostMetrics()},
    "mjls map": {"control": MarkovJumpLQR(transition=PI, use="map"), "metrics": CostMetrics()},
    "robust": {"control": RobustGain(), "metrics": CostMetrics()},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--kernel", choices=("scalar", "lanes"), default="scalar")
    args = parser.parse_args()
    sweep = part2_sweep(args.seeds)
    batch, _ = sweep.streaming_batch()
    model = sweep.model
    steps = batch.size * batch.horizon
    print(f"{batch.size} trajectories x {batch.horizon} steps = {steps} trajectory-steps ({args.kernel})")
    for options in CASES.values():
        ensure_compiled(model, resolve_components(model, **options), kernel=args.kernel)
    # Interleave the cases within each repeat so that load drifts hit them alike.
    times: dict[str, list[float]] = {name: [] for name in CASES}
    for _ in range(args.repeats):
        for name, options in CASES.items():
            start = time.perf_counter()
            simulate(model, batch, kernel=args.kernel, **options)
            times[name].append(time.perf_counter() - start)
    base = float(np.median(times["remedy-free (paper metrics)"]))
    print(f"{'case':32s} {'median s':>9s} {'steps/s':>12s} {'ratio':>6s}")
    for name, values in times.items():
        median = float(np.median(values))
        print(f"{name:32s} {median:9.3f} {steps / median:12.3e} {median / base:6.2f}")


if __name__ == "__main__":
    main()
