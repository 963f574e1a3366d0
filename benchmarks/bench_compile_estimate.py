"""How honest is the first compile's estimate? ``dcgame compile`` in fresh cache folders.

Each run is a new installation as far as compiling goes (``DCGAME_CACHE_DIR`` a new empty folder:
no kernel, no C callables, no ``compile_scale`` record): ``dcgame compile --kernel KERNEL`` compiles
by stage (the C callables, the paper's exact kernel, its gain-table kernel) and prints each stage's
estimate before it and its measured time after. This prints, per run and stage, estimate,
measured and their ratio, and the load average at the start; with ``--write`` the table goes to
``benchmarks/results/bench_compile_estimate.md``.

Run: ``python benchmarks/bench_compile_estimate.py [--runs 3] [--kernel scalar] [--write]``
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGE = re.compile(r"\[(\w+)\] compiling (.+?)(?: \(\d+ kernels?\))?: ~(\d+) s")
DONE = re.compile(r"\[(\w+)\] (.+?) compiled in ([\d.]+) s")


def one_run(kernel: str) -> tuple[float, float, list[tuple[str, float, float]]]:
    """(load at start, wall seconds, [(stage, estimate, measured)]) of one fresh ``dcgame compile``."""
    with tempfile.TemporaryDirectory(prefix="dcgame-estimate-") as folder:
        load = os.getloadavg()[0]
        begin = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "dcgame.cli", "compile", "--kernel", kernel],
            env={**os.environ, "DCGAME_CACHE_DIR": folder}, capture_output=True, text=True, check=True,
        ).stderr  # fmt: skip
        wall = time.perf_counter() - begin
    # Estimates and measurements pair up in order: each stage is announced, then timed.
    estimates = [float(m[3]) for m in STAGE.finditer(out)]
    done = [(m[2], float(m[3])) for m in DONE.finditer(out)]
    return load, wall, [(stage, estimate, measured) for (stage, measured), estimate in zip(done, estimates)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--kernel", choices=("scalar", "lanes", "both"), default="scalar")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args(argv)
    lines = [f"## {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, --kernel {args.kernel}, "
             f"{args.runs} runs", "", "| run | load at start | stage | estimate (s) | measured (s) | "
             "measured / estimate |", "|---|---|---|---|---|---|"]  # fmt: skip
    totals = []
    for run in range(1, args.runs + 1):
        load, wall, stages = one_run(args.kernel)
        for stage, estimate, measured in stages:
            lines.append(f"| {run} | {load:.1f} | {stage} | {estimate:.0f} | {measured:.1f} | "
                         f"{measured / estimate:.2f} |")  # fmt: skip
        estimated = sum(e for _, e, _ in stages)
        measured = sum(m for _, _, m in stages)
        totals.append(measured / estimated)
        lines.append(f"| {run} | {load:.1f} | **all** | {estimated:.0f} | {measured:.1f} | "
                     f"{measured / estimated:.2f} |")  # fmt: skip
        print("\n".join(lines[-len(stages) - 1:]), flush=True)
    if args.write:
        out = ROOT / "benchmarks" / "results" / "bench_compile_estimate.md"
        title = "# bench_compile_estimate: the first compile's estimate against its time\n\n"
        made = "Made by `benchmarks/bench_compile_estimate.py` (its docstring: what it measures).\n\n"
        head = "" if out.exists() else title + made
        with out.open("a", encoding="utf-8") as handle:
            handle.write(head + "\n".join(lines) + "\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
