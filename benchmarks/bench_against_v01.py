"""The composed kernel against dcgame 0.1's hand-written kernels: rates and cold compile times.

Issue 8 asks that the pluggable step be no slower than 0.1 (exact and gain-table paths within 5 %)
and compile no longer the first time. 0.1's kernels are gone from the tree, so this benchmark
exports the 0.1 sources from git (``--ref``, default the last commit before the redesign) and the
working tree's ``src/`` into fresh temporary folders — fresh, so both compile from cold — and
runs the same measurement in a child process for each, alternating versions round by round (the
machine is shared: compare the two columns of the same round, and quote medians and ratios).

Each child measures, on the paper's Part II workload (``--seeds`` seeds × 35 trajectories × 600
steps; numba's default threads):

- the first call of each layout (1 lane = ``kernel="scalar"``; ``"lanes"``: 8 lanes in 0.1, 16 now) on a
  one-seed batch, exact and gain-table: the cold compile (0.1 compiles both paths into one kernel
  per layout, so its table call costs nothing; the composed engine compiles one kernel per
  component combination), in wall seconds (``compile_*``) and process CPU seconds
  (``cpu_compile_*``, the steadier figure on a shared machine);
- trajectory-steps per second, median of ``--repeats``, exact and gain-table, per layout.

``--before REV`` adds a third column, another revision of the composed engine (for a before/after
table of a change), measured in the same alternating rounds.

Run: ``python benchmarks/bench_against_v01.py [--seeds 200] [--rounds 1] [--repeats 5] [--ref REV]
[--before REV]`` (from a git checkout; needs ``git``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The last commit with dcgame 0.1's kernels (kernel.py, kernel_lanes.py): the parent of the
# commit that composed the step from components.
DEFAULT_REF = "dfebf73^"

CHILD = r"""
import json, statistics, sys, time
from dcgame.engine import simulate
from dcgame.gaintable import build_gain_table
from dcgame.studies.paper import part2_sweep
seeds, repeats = int(sys.argv[1]), int(sys.argv[2])
sweep = part2_sweep(seeds)
batch, _ = sweep.streaming_batch()
small = part2_sweep(1).streaming_batch()[0]
table = build_gain_table(sweep.model, batch.R)
steps = batch.size * sweep.horizon
out = {}
for kernel in ("scalar", "lanes"):
    for label, kw in (("exact", {}), ("table", {"gain_table": table})):
        t, c = time.perf_counter(), time.process_time(); simulate(sweep.model, small, kernel=kernel, **kw)
        out[f"compile_{kernel}_{label}"] = time.perf_counter() - t
        out[f"cpu_compile_{kernel}_{label}"] = time.process_time() - c
    for label, kw in (("exact", {}), ("table", {"gain_table": table})):
        ts = []
        for _ in range(repeats):
            t = time.perf_counter(); simulate(sweep.model, batch, kernel=kernel, **kw)
            ts.append(time.perf_counter() - t)
        out[f"rate_{kernel}_{label}"] = steps / statistics.median(ts)
print(json.dumps(out))
"""


def export(ref: str | None, into: Path) -> Path:
    """A fresh copy of ``src/`` at git ``ref`` (None: the working tree) under ``into``."""
    into.mkdir(parents=True)
    if ref is None:
        shutil.copytree(ROOT / "src", into / "src", ignore=shutil.ignore_patterns("__pycache__"))
    else:
        command = ["git", "-C", str(ROOT), "archive", ref, "src"]
        archive = subprocess.run(command, check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "src"


def measure(src: Path, seeds: int, repeats: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(src), DCGAME_CACHE_DIR=str(src.parent / "cache"))  # its own cache
    env.pop("NUMBA_CACHE_DIR", None)
    done = subprocess.run([sys.executable, "-c", CHILD, str(seeds), str(repeats)], env=env, check=True,
                          capture_output=True, text=True)  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--ref", default=DEFAULT_REF, help="git revision of the 0.1 baseline")
    parser.add_argument("--before", help="git revision of the composed engine to add as a column")
    args = parser.parse_args()
    refs: dict[str, str | None] = {
        "0.1": args.ref,
        **({"before": args.before} if args.before else {}),
        "now": None,
    }
    results: dict[str, list[dict[str, float]]] = {version: [] for version in refs}
    with tempfile.TemporaryDirectory(prefix="dcgame-bench-") as tmp:
        for r in range(args.rounds):
            order = list(refs) if r % 2 == 0 else list(refs)[::-1]
            for version in order:
                src = export(refs[version], Path(tmp) / f"{version}-{r}")
                load = os.getloadavg()[0]
                results[version].append(measure(src, args.seeds, args.repeats))
                print(f"round {r + 1}: {version} done (load {load:.1f})", file=sys.stderr, flush=True)
    keys = list(results["now"][0])
    print(f"Part II workload, {args.seeds} seeds ({args.seeds * 35} trajectories x 600 steps); "
          f"medians over {args.rounds} round(s), cold caches")  # fmt: skip
    ratios = [f"now/{v}" for v in refs if v != "now"]
    print(f"{'measure':<26}" + "".join(f"{v:>14}" for v in refs) + "".join(f"{r:>12}" for r in ratios))
    for key in keys:
        values = {v: statistics.median(x.get(key, float("nan")) for x in results[v]) for v in refs}
        unit, scale = ("s", 1.0) if "compile" in key else ("M", 1e-6)
        cells = "".join(f"{values[v] * scale:>12.2f}{unit:>2}" for v in refs)
        cells += "".join(f"{values['now'] / values[v]:>12.2f}" for v in refs if v != "now")
        print(f"{key:<26}{cells}")
    print("(s: seconds of the first call, wall or CPU; M: million trajectory-steps per second)")
    print("`dcgame reproduce` compiles the lanes layout's exact kernel first (compile_lanes_exact; 8 lanes")
    print("in 0.1, 16 now); 0.1's first reproduce compiled its 1-lane kernel (0.1's compile_scalar_exact)")


if __name__ == "__main__":
    main()
