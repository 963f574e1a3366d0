"""Compiled closed-loop speed of each change detector against the tempered-Bayes step.

The whole step (Kalman bank, detector, exact belief LQR, metrics; the IMM row brings its own
observer, the mixed mode-matched filters, in place of the bank) on the paper's Part II batch
(seeds × 5 scenarios × 7 r_s, T = 600), once per detector, each in both compiled layouts. Prints
trajectory-steps per second, medians of repeats, and the ratio of each detector's time to the
tempered-Bayes run in the same process and layout (the issue's target: within 1.5×). Kernels are
compiled (or loaded from the disk cache) by a warm-up run first, outside the timings. No pass/fail.

Run: ``python benchmarks/bench_detectors_compiled.py [--seeds 4] [--repeats 5] [--layouts scalar lanes]
[--gain-table] [--detectors NAME …]``
"""

from __future__ import annotations

import argparse
import statistics
import time

from dcgame.changedetection import (
    BiasGLRDetector,
    Chi2WindowDetector,
    CusumDetector,
    IMMDetector,
    OracleDetector,
    ShiryaevRobertsDetector,
    WindowGLRDetector,
)
from dcgame.engine import simulate
from dcgame.studies.paper import part2_sweep

DETECTORS = {
    "tempered_bayes": None,
    "cusum h=5": CusumDetector(h=5.0),
    "shiryaev_roberts h=5": ShiryaevRobertsDetector(h=5.0, rho=0.01),
    "window_glr h=5 W=20": WindowGLRDetector(h=5.0, window=20),
    "window_glr sum W=20": WindowGLRDetector(h=5.0, window=20, statistic="sum"),
    "oracle": OracleDetector(),
    "chi2_window h=30 W=10": Chi2WindowDetector(h=30.0, window=10),
    "bias_glr h=15 W=10": BiasGLRDetector(h=15.0, window=10),
    "imm": IMMDetector(),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--layouts", nargs="+", default=["scalar", "lanes"], choices=["scalar", "lanes"])
    parser.add_argument(
        "--gain-table", action="store_true",
        help="control by the Chebyshev gain table (16 intervals, degree 8) instead of a DARE per step, "
        "so that the detector is a larger share of the step",
    )  # fmt: skip
    parser.add_argument(
        "--detectors", nargs="+", default=list(DETECTORS), choices=list(DETECTORS), metavar="NAME",
        help="a subset of the rows (tempered_bayes is always timed: it is the baseline)",
    )  # fmt: skip
    args = parser.parse_args()
    chosen = {n: d for n, d in DETECTORS.items() if n == "tempered_bayes" or n in args.detectors}
    sweep = part2_sweep(args.seeds, gain_table=(16, 8) if args.gain_table else None)
    batch, _ = sweep.batch()
    model = sweep.model
    table = sweep.build_gain_table()
    steps = batch.size * batch.horizon
    control = "gain table" if table is not None else "exact belief LQR (DARE per step)"
    print(f"Part II batch: N = {batch.size} x T = {batch.horizon} = {steps} trajectory-steps; {control}")
    for layout in args.layouts:
        for detector in chosen.values():  # compile or load every kernel before timing
            simulate(model, batch, detector=detector, backend="numba", kernel=layout, gain_table=table)
        medians, newton = {}, {}
        for name, detector in chosen.items():
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                result = simulate(model, batch, detector=detector, backend="numba", kernel=layout,
                                  gain_table=table)  # fmt: skip
                times.append(time.perf_counter() - start)
            medians[name] = statistics.median(times)
            # The exact law's work depends on how the belief moves: Newton iterations and doubling
            # fallbacks of the warm-started DARE per step.
            stats = result.dare_stats
            newton[name] = "" if stats is None else (
                f"   DARE: {stats[:, 0].sum() / steps:.2f} Newton it. + {stats[:, 1].sum() / steps:.4f} "
                "doublings per step"
            )  # fmt: skip
        base = medians["tempered_bayes"]
        print(f"layout {layout} (median of {args.repeats})")
        for name, t in medians.items():
            print(f"  {name:24s} {steps / t / 1e6:7.3f} M traj-steps/s   ratio {t / base:5.2f}{newton[name]}")


if __name__ == "__main__":
    main()
