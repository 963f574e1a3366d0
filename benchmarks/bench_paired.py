"""Two revisions of the engine against each other: alternating processes, the same workload, warm caches.

A change inside the compiled step is measured against the revision before it. Each revision's
``src/`` (``--ref REV`` from git, ``.`` the working tree) is exported into a folder of its own with
a numba cache of its own; a first process per revision compiles (not timed), then the rounds
alternate one process per revision. Each process times ``--repeats`` calls of
:func:`dcgame.engine.simulate` on one batch of the workload and reports the median CPU time (all
threads) and wall time of a call, and a digest of every result array. The benchmark prints each
round, the medians of the per-round ratios (first revision / second: above 1 means the second is
faster) and whether the digests agree (they must, for a change that promises the same numbers).

Workloads: ``paper`` (Part II, ``--seeds`` seeds, 35 trajectories each), ``imm`` (the same under the
IMM rule), ``table`` (the same through the gain table), ``motor`` (``examples/motor.toml``) and
``random`` (``bench_plants.py``'s random 4-state plant), the last two with about 35 trajectories per
seed.

Run: ``python benchmarks/bench_paired.py --ref HEAD~1 --ref . [--workload paper] [--seeds 40]
[--rounds 6] [--repeats 10]``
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

CHILD = r"""
import hashlib, json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[4])
from dcgame.engine import simulate

workload, seeds, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
# The 16-lane kernel by name: "auto" would run a small batch in the 1-lane layout on a cold cache.
kwargs = {"kernel": "lanes"}
if workload in ("paper", "imm", "table"):
    from dcgame.studies.paper import part2_sweep
    sweep = part2_sweep(seeds)
else:
    import bench_plants
    label = {"motor": "examples/motor.toml", "random": "random n=4 m=2 M=3"}[workload]
    sweep = dict(bench_plants.plant_sweeps(seeds * 35))[label]
batch = sweep.streaming_batch()[0]
if workload == "imm":
    from dcgame.changedetection import IMMDetector
    kwargs["detector"] = IMMDetector()
if workload == "table":
    from dcgame.gaintable import build_gain_table
    kwargs["gain_table"] = build_gain_table(sweep.model, batch.R)
result = simulate(sweep.model, batch, **kwargs)  # compiled or loaded: not timed
cpu, wall = [], []
for _ in range(repeats):
    w, c = time.perf_counter(), time.process_time()
    result = simulate(sweep.model, batch, **kwargs)
    wall.append(time.perf_counter() - w)
    cpu.append(time.process_time() - c)
digest = hashlib.sha256()
for name in sorted(vars(result)):
    value = getattr(result, name)
    if isinstance(value, np.ndarray):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(value).tobytes())
print(json.dumps({"cpu": sorted(cpu)[len(cpu) // 2], "wall": sorted(wall)[len(wall) // 2],
                  "digest": digest.hexdigest()[:16]}))
"""


def export(ref: str, into: Path) -> Path:
    """``src/`` of git ``ref`` (or the working tree for ``.``) in ``into``; returns ``into/src``."""
    if ref == ".":
        shutil.copytree(ROOT / "src", into / "src", ignore=shutil.ignore_patterns("__pycache__"))
    else:
        into.mkdir(parents=True, exist_ok=True)
        command = ["git", "-C", str(ROOT), "archive", ref, "src"]
        archive = subprocess.run(command, check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "src"


def run_child(src: Path, cache: Path, args: argparse.Namespace) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache), DCGAME_CACHE_DIR=str(cache))
    command = [sys.executable, "-c", CHILD, args.workload, str(args.seeds), str(args.repeats)]
    done = subprocess.run([*command, str(ROOT / "benchmarks")], env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench_paired: the child for {src} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref", action="append", help="git revision, or . for the working tree (give two)")
    parser.add_argument("--workload", default="paper", choices=["paper", "imm", "table", "motor", "random"])
    parser.add_argument("--seeds", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    refs = args.ref or ["HEAD", "."]
    if len(refs) != 2:
        parser.error("--ref: give exactly two revisions")
    with tempfile.TemporaryDirectory(prefix="dcgame-paired-") as tmp:
        trees = [(ref, export(ref, Path(tmp) / f"r{i}"), Path(tmp) / f"c{i}") for i, ref in enumerate(refs)]
        for _ref, src, cache in trees:
            args_warm = argparse.Namespace(**{**vars(args), "repeats": 1})
            run_child(src, cache, args_warm)  # compile into this revision's own cache
        rows: dict[str, list[dict]] = {ref: [] for ref in refs}
        for r in range(args.rounds):
            order = trees if r % 2 == 0 else trees[::-1]
            for ref, src, cache in order:
                out = run_child(src, cache, args)
                rows[ref].append(out)
                print(f"round {r + 1} {ref:>12}: {out['cpu']:.4f} CPU-s, {out['wall']:.4f} s wall, "
                      f"{out['digest']}")  # fmt: skip
    a, b = refs
    cpu = [x["cpu"] / y["cpu"] for x, y in zip(rows[a], rows[b], strict=True)]
    wall = [x["wall"] / y["wall"] for x, y in zip(rows[a], rows[b], strict=True)]
    print(f"{args.workload}, {args.seeds} seeds, {args.rounds} rounds x {args.repeats} repeats; medians:")
    for ref in refs:
        print(f"  {ref:>12}: {statistics.median(o['cpu'] for o in rows[ref]):.4f} CPU-s, "
              f"{statistics.median(o['wall'] for o in rows[ref]):.4f} s wall")  # fmt: skip
    for what, ratios in (("CPU", cpu), ("wall", wall)):
        listed = ", ".join(f"{v:.3f}" for v in ratios)
        print(f"  {a} / {b} per round, {what}: {listed}; median {statistics.median(ratios):.3f}")
    digests = {o["digest"] for ref in refs for o in rows[ref]}
    print("  results bit-identical" if len(digests) == 1 else f"  RESULTS DIFFER: digests {sorted(digests)}")


if __name__ == "__main__":
    main()
