"""Engine speed on the paper's Part II workload vs the plain per-step loop of ``tests/oracle.py``.

Prints trajectory-steps per second (medians over repeats) of

- ``run_sweep`` on Part II (20 seeds × 5 scenarios × 7 r_s × T = 600), default backend;
- the same batch on the numpy reference backend of the engine;
- the per-step loop (scipy DARE every step) on a few of those trajectories, in the same process;

their ratios, and the wall time of ``dcgame reproduce --mc 20 --no-figures`` and with figures
(fresh subprocesses, so imports and JIT-cache loading are included). No pass/fail.

Run: ``python benchmarks/bench_engine.py [--repeats 3] [--oracle-trajectories 2] [--skip-cli]``
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dcgame.engine import simulate
from dcgame.studies.paper import part2_sweep
from dcgame.studies.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def load_oracle():
    spec = importlib.util.spec_from_file_location("dcgame_bench_oracle", ROOT / "tests" / "oracle.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=20, help="Part II seeds (paper: 20)")
    parser.add_argument("--oracle-trajectories", type=int, default=2)
    parser.add_argument("--skip-numpy", action="store_true", help="skip the numpy reference backend")
    parser.add_argument("--skip-cli", action="store_true", help="skip the dcgame reproduce wall times")
    args = parser.parse_args()

    # The 16-lane kernel by name: for a sweep this small, kernel="auto" runs the 1-lane layout
    # while the 16-lane kernel is not compiled yet (dcgame.engine.auto_layout).
    sweep = dataclasses.replace(part2_sweep(args.seeds), kernel="lanes")
    n_traj = len(sweep.seeds) * len(sweep.scenarios) * len(sweep.r_s)
    steps = n_traj * sweep.horizon
    rows: list[tuple[str, float, float, str]] = []  # label, median s, traj-steps/s, detail

    run_sweep(sweep.with_seeds(sweep.seeds[:1]))  # warm-up: JIT cache load, Kalman gains
    t_engine = statistics.median(timed(lambda: run_sweep(sweep), args.repeats))
    rows.append(
        ("engine run_sweep (16 lanes)", t_engine, steps / t_engine, f"{n_traj} traj x {sweep.horizon}")
    )

    if not args.skip_numpy:
        batch, _ = sweep.batch()
        t_numpy = statistics.median(
            timed(
                lambda: simulate(sweep.model, batch, detector=sweep.detector, backend="numpy"), args.repeats
            )
        )
        rows.append(
            ("engine simulate(backend='numpy')", t_numpy, steps / t_numpy, f"{n_traj} traj x {sweep.horizon}")
        )

    oracle = load_oracle()
    scenario = sweep.scenarios[1]  # H200_beta1
    modes = scenario.schedule.modes(sweep.horizon)
    cases = [(sweep.r_s[j % len(sweep.r_s)], sweep.seeds[j % len(sweep.seeds)])
             for j in range(args.oracle_trajectories)]  # fmt: skip

    def run_oracle() -> None:
        for r_s, seed in cases:
            oracle.simulate_one(sweep.model, modes, r_s, scenario.beta, seed)

    t_oracle = statistics.median(timed(run_oracle, args.repeats))
    oracle_steps = len(cases) * sweep.horizon
    rows.append(("per-step loop tests/oracle.py", t_oracle, oracle_steps / t_oracle,
                 f"{len(cases)} traj x {sweep.horizon}"))  # fmt: skip

    cli_rows = []
    if not args.skip_cli:
        env = dict(os.environ)
        for extra, label in ((["--no-figures"], "dcgame reproduce --mc 20 --no-figures"),
                             ([], "dcgame reproduce --mc 20 (with figures)")):  # fmt: skip
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [sys.executable, "-m", "dcgame", "reproduce", "--out", tmp, "--mc", "20", *extra]

                def run_cli(cmd=cmd) -> None:
                    subprocess.run(cmd, check=True, capture_output=True, env=env)

                cli_rows.append((label, statistics.median(timed(run_cli, args.repeats))))

    oracle_rate = oracle_steps / t_oracle
    print(
        f"dcgame engine benchmark (cpus: {os.cpu_count()}, repeats: {args.repeats}, medians, "
        f"numpy {np.__version__})"
    )
    print(f"{'path':<40} {'wall s':>9} {'traj-steps/s':>14} {'x loop':>9}  workload")
    for label, seconds, rate, detail in rows:
        print(f"{label:<40} {seconds:>9.3f} {rate:>14,.0f} {rate / oracle_rate:>9.1f}  {detail}")
    for label, seconds in cli_rows:
        print(f"{label:<40} {seconds:>9.2f} {'':>14} {'':>9}  wall, fresh process")


if __name__ == "__main__":
    main()
