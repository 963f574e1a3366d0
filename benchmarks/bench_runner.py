"""The runner's overhead: run_campaign (in memory, and in a folder) against one bare run_sweep.

Everything runs through :func:`dcgame.experiment.runner.run_campaign`; this measures what that
costs over a single engine batch of the same sweep (:func:`run_sweep`, the baseline, in the same
process): chunking, fingerprinting, the kernel warm-up, assembling and — with a folder — the
atomic Parquet chunk files. Workload: the paper's Part II preset (5 scenarios × 7 r_s, T = 600)
and ``examples/motor.toml`` (three modes, 9 scenarios × 5 r_s × 20 seeds, T = 1200).

Usage::

    python benchmarks/bench_runner.py [--seeds 20] [--repeats 5]

Figures (medians of the repeats) and ratios are printed, never asserted.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="Part II seeds (default 20)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats per figure (default 5)")
    args = parser.parse_args()

    from threadpoolctl import threadpool_limits

    from dcgame.experiment.presets import part2_sweep
    from dcgame.experiment.runner import resolved_kernel, run_campaign, run_sweep
    from dcgame.experiment.toml import load_study_file, parse_study

    motor = parse_study(load_study_file(Path(__file__).resolve().parents[1] / "examples" / "motor.toml"))
    workloads = {
        f"paper part2, {args.seeds} seeds": part2_sweep(args.seeds),
        "examples/motor.toml": motor.sweep(motor.parts[0]),
    }
    print(
        f"{'workload':28s} {'run_sweep':>10s} {'campaign':>10s} {'ratio':>6s} {'folder':>10s} {'ratio':>6s}"
    )
    for label, sweep in workloads.items():
        import dataclasses

        # The same kernel family for the baseline as the runner picks (it never changes a number).
        sweep = dataclasses.replace(sweep, kernel=resolved_kernel(sweep))
        with threadpool_limits(limits=1):
            run_sweep(sweep)  # compile / load the kernels outside the clock

        def in_folder(sweep=sweep) -> None:
            with tempfile.TemporaryDirectory() as folder:
                run_campaign(sweep, folder, progress=False, announce=None)

        runs = {
            "bare": lambda sweep=sweep: run_sweep(sweep),
            "memory": lambda sweep=sweep: run_campaign(sweep, None, progress=False, announce=None),
            "folder": in_folder,
        }
        # Interleaved repeats, so that a change in the machine's load hits all three alike.
        times: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(args.repeats):
            for name, fn in runs.items():
                with threadpool_limits(limits=1):
                    start = time.perf_counter()
                    fn()
                    times[name].append(time.perf_counter() - start)
        bare, memory, folder = (statistics.median(times[name]) for name in runs)
        row = f"{bare:9.3f}s {memory:9.3f}s {memory / bare:6.3f} {folder:9.3f}s {folder / bare:6.3f}"
        print(f"{label:28s} {row}")


if __name__ == "__main__":
    main()
