"""The first run after installing: wall time and CPU time of a cold command, with and without compile helpers.

Each round copies ``src/`` into a fresh folder (nothing compiled, nothing cached: what a new
installation sees) and runs one command there in a child process, once with
``DCGAME_COMPILE_HELPERS=0`` (every kernel and the doubling fallback compiled in the command's own
process, one after the other) and once with the default (compile helpers on the spare cores,
:mod:`dcgame.engine.background`), alternating which goes first. It prints per round and as medians:
wall seconds, CPU seconds of the command and every process it waited for (helpers included), and
the ratio helpers / none; and checks that both wrote the same tables, byte for byte. With
``--v01`` a third run per round exports dcgame 0.1's sources from git (the last commit before the
redesign, as ``bench_against_v01.py``) and runs the same command there cold: issue 8's baseline
for the first run, measured the same day.

Run: ``python benchmarks/bench_first_run.py [--study reproduce|PATH.toml] [--rounds 3] [--v01]``
(``reproduce`` runs ``dcgame reproduce --mc 20 --no-figures``; a study file runs ``dcgame run``).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {"none": {"DCGAME_COMPILE_HELPERS": "0"}, "helpers": {}}
V01_REF = "dfebf73^"  # the last commit with 0.1's hand-written kernels (bench_against_v01.py)


def cold_run(study: str, extra_env: dict[str, str], into: Path, ref: str | None = None) -> dict:
    """Run the command once in a fresh copy of src/ (the working tree, or git ``ref``); wall and
    CPU seconds, and a digest of its tables."""
    src = into / "src"
    if ref is None:
        shutil.copytree(ROOT / "src", src, ignore=shutil.ignore_patterns("__pycache__"))
    else:
        into.mkdir(parents=True)
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", ref, "src"], check=True, capture_output=True
        )
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    out = into / "out"
    if study == "reproduce":
        command = ["reproduce", "--mc", "20", "--no-figures", "--out", str(out)]
    else:
        command = ["run", str(Path(study).resolve()), "--out", str(out)]
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "DCGAME_COMPILE_HELPERS")}
    env.update(extra_env, PYTHONPATH=str(src), DCGAME_CACHE_DIR=str(into / "cache"))  # a new installation
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dcgame.cli", *command], env=env, cwd=into, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    digest = hashlib.sha256()
    for path in sorted(out.rglob("*.csv")):
        digest.update(path.name.encode() + path.read_bytes())
    return {"wall": wall, "cpu": cpu, "tables": digest.hexdigest()[:16]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", default="reproduce", help="'reproduce' or a study file for dcgame run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--v01", action="store_true", help="also run dcgame 0.1's sources cold")
    args = parser.parse_args()
    names = [*VARIANTS, *(["0.1"] if args.v01 else [])]
    results: dict[str, list[dict]] = {name: [] for name in names}
    with tempfile.TemporaryDirectory(prefix="dcgame-first-run-") as tmp:
        for r in range(args.rounds):
            order = names if r % 2 == 0 else names[::-1]
            for name in order:
                load = os.getloadavg()[0]
                env, ref = (VARIANTS[name], None) if name in VARIANTS else ({}, V01_REF)
                res = cold_run(args.study, env, Path(tmp) / f"{r}-{name}", ref)
                results[name].append(res)
                print(f"round {r + 1} {name:>7}: {res['wall']:6.1f} s wall, {res['cpu']:6.1f} CPU-s "
                      f"(load {load:.1f}), tables {res['tables']}", file=sys.stderr, flush=True)  # fmt: skip
    print(f"cold first run of {args.study!r}, {args.rounds} round(s), medians; helpers allowed by default: "
          f"{len(os.sched_getaffinity(0)) - 1}")  # fmt: skip
    print(f"{'':<10}{'wall s':>10}{'CPU s':>10}")
    for name in names:
        wall = statistics.median(x["wall"] for x in results[name])
        cpu = statistics.median(x["cpu"] for x in results[name])
        print(f"{name:<10}{wall:>10.1f}{cpu:>10.1f}")
    ratios = [h["wall"] / n["wall"] for h, n in zip(results["helpers"], results["none"], strict=True)]
    print("helpers / none, wall, per round: " + ", ".join(f"{x:.2f}" for x in ratios)
          + f"; median {statistics.median(ratios):.2f}")  # fmt: skip
    if args.v01:
        v01 = [h["wall"] / o["wall"] for h, o in zip(results["helpers"], results["0.1"], strict=True)]
        print("helpers / 0.1, wall, per round: " + ", ".join(f"{x:.2f}" for x in v01)
              + f"; median {statistics.median(v01):.2f}")  # fmt: skip
    same = {x["tables"] for name in VARIANTS for x in results[name]}
    print("tables identical in every run" if len(same) == 1 else f"TABLES DIFFER: {sorted(same)}")


if __name__ == "__main__":
    main()
