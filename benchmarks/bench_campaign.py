"""Campaign scaling: trajectories vs wall time and peak memory; 1 vs 2 workers; local vs Dask.

Every measurement runs in a fresh Python process (so that peak-memory figures do not carry over),
which runs the paper's Part II preset (5 scenarios × 7 r_s, T = 600) as a campaign in a temporary
folder and reports:

- wall time of ``run_campaign`` (after imports and a warm-up chunk that loads the compiled kernel),
- trajectories and trajectory-steps per second,
- peak RSS of the measuring process (``resource.getrusage(RUSAGE_SELF)``) and of its largest child
  (``RUSAGE_CHILDREN``: the pool workers or the Dask nannies/workers, reaped at the end),
- the peak of Python-tracked allocations in the measuring process (``tracemalloc``; numpy arrays
  are tracked), which is what grows with the number of trajectories N.

Executors: ``inline-1t`` (workers = 1, numba limited to one thread), ``inline`` (workers = 1,
numba's threads over trajectories), ``processes`` (workers = 2, one thread each), ``dask``
(a LocalCluster of 2 single-threaded worker processes, started before the clock).

Usage::

    python benchmarks/bench_campaign.py                      # default sizes (modest)
    python benchmarks/bench_campaign.py --seeds 20,200,1000 --executors inline,processes,dask

Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

EXECUTORS = ("inline-1t", "inline", "processes", "dask")


def _measure(executor: str, n_seeds: int, chunk_size: int) -> dict[str, float]:
    import resource
    import tracemalloc

    from dcgame.experiment.presets import part2_sweep
    from dcgame.experiment.runner import resolved_kernel, run_campaign, run_sweep

    sweep = part2_sweep(n_seeds)
    # Load the kernel the campaign will run (the layout it resolves) before the clock.
    run_sweep(dataclasses.replace(part2_sweep(1, seed_start=1), kernel=resolved_kernel(sweep)))
    cluster = None
    kwargs: dict[str, object] = {"workers": 1}
    if executor == "processes":
        kwargs = {"workers": 2}
    elif executor == "dask":
        import logging

        from distributed import LocalCluster

        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)  # fmt: skip
        kwargs = {"scheduler": cluster.scheduler_address}
    tracemalloc.start()
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        result = run_campaign(sweep, folder, chunk_size=chunk_size, progress=False, **kwargs)
        wall = time.perf_counter() - started
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    if cluster is not None:
        cluster.close()
    n_traj = len(result.runs)
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {
        "executor": executor,
        "seeds": n_seeds,
        "trajectories": n_traj,
        "wall_s": wall,
        "traj_per_s": n_traj / wall,
        "steps_per_s": n_traj * sweep.horizon / wall,
        "rss_self_mb": self_kb / 1024,
        "rss_child_mb": child_kb / 1024,
        "traced_peak_mb": traced_peak / 2**20,
    }


def _run_one(executor: str, n_seeds: int, chunk_size: int) -> dict[str, float]:
    env = dict(os.environ)
    if executor == "inline-1t":
        env["NUMBA_NUM_THREADS"] = "1"
    command = [sys.executable, __file__, "--one", executor, str(n_seeds), "--chunk-size", str(chunk_size)]
    out = subprocess.run(command, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="20,100,400", help="comma-separated Part II seed counts")
    parser.add_argument("--executors", default=",".join(EXECUTORS), help=f"subset of {','.join(EXECUTORS)}")
    parser.add_argument("--chunk-size", type=int, default=50)
    parser.add_argument("--one", nargs=2, metavar=("EXECUTOR", "SEEDS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(_measure(args.one[0], int(args.one[1]), args.chunk_size)))
        return 0

    from dcgame.engine import simulate  # noqa: F401 - report which backend "auto" means here

    try:
        from dcgame.engine import numba_threads

        backend = f"numba kernel (auto backend), {numba_threads()} numba threads in the parent"
    except ImportError:
        backend = "numpy engine"
    print(f"engine: {backend}; chunk size {args.chunk_size} seeds; Part II preset, T = 600, 35 traj/seed")
    print(f"cpus: {os.cpu_count()}")
    header = (f"{'executor':>10} {'seeds':>6} {'traj':>7} {'wall s':>8} {'traj/s':>8} {'steps/s':>10} "
              f"{'RSS MB':>7} {'child MB':>8} {'traced MB':>9}")  # fmt: skip
    print(header)
    for n_seeds in (int(s) for s in args.seeds.split(",")):
        for executor in args.executors.split(","):
            r = _run_one(executor, n_seeds, args.chunk_size)
            print(f"{r['executor']:>10} {r['seeds']:>6} {r['trajectories']:>7} {r['wall_s']:>8.2f} "
                  f"{r['traj_per_s']:>8.0f} {r['steps_per_s']:>10.3g} {r['rss_self_mb']:>7.0f} "
                  f"{r['rss_child_mb']:>8.0f} {r['traced_peak_mb']:>9.1f}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
