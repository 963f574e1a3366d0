"""The whole command against the engine: ``dcgame reproduce --mc MC --no-figures`` in this process.

Issue 13 asks for the whole command within 15 % of the engine's rate. This runs, alternating in
one process (kernels compiled before anything is timed):

- the engine alone: :func:`dcgame.engine.simulate` on one streamed Part II batch of the paper's
  preset (``--engine-seeds`` seeds × 35 trajectories × T = 600), numba's threads over
  trajectories — the baseline;
- ``dcgame reproduce --mc MC --no-figures --out DIR`` with whole chunks run in threads of their
  own (:func:`dcgame.experiment.runner.chunk_threads`, the default) and with one chunk at a time
  (the runner before, forced here by patching that function).

For each it prints wall seconds, CPU seconds (all threads of the process), the Part II
trajectory-step rate (Part II steps over wall time, Part I's work counted against the command)
and the ratio to the engine's rate of the same round; then medians. Every run's CSV tables are
digested and must agree between the two runner variants. Figures are printed, never asserted.

Run: ``python benchmarks/bench_whole_command.py [--mc 1000] [--rounds 3] [--engine-seeds 120]``
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def digest(folder: str) -> str:
    h = hashlib.sha256()
    for path in sorted(Path(folder).glob("*.csv")):
        h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()[:16]


def reproduce(mc: int, threaded: bool) -> tuple[float, float, str]:
    from dcgame.cli import main as cli_main
    from dcgame.experiment import runner

    original = runner.chunk_threads
    if not threaded:
        runner.chunk_threads = lambda n_chunks: 1
    try:
        with tempfile.TemporaryDirectory() as out, open(os.devnull, "w") as sink:
            cpu, start = cpu_seconds(), time.perf_counter()
            with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
                code = cli_main(["reproduce", "--mc", str(mc), "--no-figures", "--out", out])
            wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
            if code != 0:
                raise SystemExit(f"dcgame reproduce exited {code}")
            return wall, cpu, digest(out)
    finally:
        runner.chunk_threads = original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mc", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--engine-seeds", type=int, default=120, help="seeds of the engine's batch")
    args = parser.parse_args()

    from dcgame.engine import simulate
    from dcgame.experiment.presets import paper_study

    study = paper_study()
    sweep = study.sweep(study.parts[-1])
    sweep = sweep.with_seeds(tuple(range(1018, 1018 + args.engine_seeds)))
    batch, _ = sweep.streaming_batch()
    engine_steps = batch.size * sweep.horizon
    part2_steps = args.mc * 35 * 600

    reproduce(20, True)  # compile every kernel the command uses
    simulate(sweep.model, batch, kernel="lanes")  # the kernel reproduce --mc MC runs (>= 1e7 steps)
    rows: dict[str, list[tuple[float, float, float]]] = {"engine": [], "threads": [], "one chunk": []}
    digests: set[str] = set()
    print(f"{'round':>5} {'run':<10} {'wall s':>8} {'CPU s':>8} {'traj-steps/s':>14} {'/ engine':>9}")
    for r in range(args.rounds):
        cpu, start = cpu_seconds(), time.perf_counter()
        simulate(sweep.model, batch, kernel="lanes")
        wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
        engine_rate = engine_steps / wall
        rows["engine"].append((wall, cpu, engine_rate))
        print(f"{r + 1:>5} {'engine':<10} {wall:>8.2f} {cpu:>8.2f} {engine_rate:>14,.0f} {1.0:>9.2f}")
        order = [True, False] if r % 2 == 0 else [False, True]
        for threaded in order:
            wall, cpu, tables = reproduce(args.mc, threaded)
            digests.add(tables)
            label = "threads" if threaded else "one chunk"
            rate = part2_steps / wall
            rows[label].append((wall, cpu, rate))
            ratio = rate / engine_rate
            print(f"{r + 1:>5} {label:<10} {wall:>8.2f} {cpu:>8.2f} {rate:>14,.0f} {ratio:>9.2f}")
    engine = statistics.median(rate for _, _, rate in rows["engine"])
    print("\nmedians (engine: one batch of", f"{batch.size} trajectories x T={sweep.horizon})")
    for label, values in rows.items():
        wall = statistics.median(v[0] for v in values)
        cpu = statistics.median(v[1] for v in values)
        rate = statistics.median(v[2] for v in values)
        print(
            f"  {label:<10} {wall:8.2f} s wall {cpu:8.2f} CPU-s {rate:14,.0f} steps/s  "
            f"{rate / engine:.2f} of the engine"
        )
    ratios = [a[0] / b[0] for a, b in zip(rows["threads"], rows["one chunk"], strict=True)]
    print(f"  threads / one chunk, wall per round: {', '.join(f'{x:.2f}' for x in ratios)}")
    print(f"  tables identical in every run: {len(digests) == 1}")


if __name__ == "__main__":
    main()
