"""Where the cold first compilation of a kernel goes: numba's front end, LLVM passes, machine code.

Issue 8 asks that the first run compile no longer than dcgame 0.1's. This benchmark copies ``src/``
(the working tree, or ``--ref REV`` from git) into a fresh folder, so nothing is cached, and in a
child process times the first ``simulate`` call of the paper's Part II workload (one seed) for a
layout (``--kernel lanes``: the lanes layout's exact kernel, 16 lanes, that ``dcgame reproduce``
compiles first; ``scalar``: 1 lane). It reports, per round and as medians over ``--rounds``:

- wall time and process CPU time of the call (the machine is shared: CPU time is the steadier
  figure; compare rounds run side by side, which alternate between the revisions given);
- LLVM time by stage, summed over every code library numba builds: function passes (run when a
  function's IR is added), module passes (run when a library is finalised, after its callees are
  linked in) and machine-code generation (the JIT's ``finalize_object``);
- numba's front end (bytecode to typed IR to LLVM IR), i.e. the rest of the compile pipeline's
  passes (``numba:run_pass`` events, each pass's own time without nested compiles);
- the time inside Python's garbage collector during the call (part of the stages above) and of
  one full collection run after it (what dcgame's pause of the collector while numba compiles
  leaves for later, :mod:`dcgame.engine.collector`);
- the functions that cost most (front end and LLVM seconds) and how many signatures each compiled.

The timings hook numba's code-library methods in the child only (``numba.core.codegen``
internals of numba 0.68; the figures are thread CPU seconds of the compiling thread).

Run: ``python benchmarks/bench_compile.py [--kernel lanes] [--rounds 3] [--ref REV ...] [--top 8]``
(``--ref`` may repeat; ``--ref .`` is the working tree, the default).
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
import collections, json, os, re, sys, time
from numba.core import codegen, event

T = time.thread_time
stages = collections.defaultdict(float)
llvm_by_fn = collections.defaultdict(float)
front_by_fn = collections.defaultdict(float)
signatures = collections.Counter()
stack = []  # [pass name, start, time of nested work]


def timed(stage, method):
    def wrapper(self, *args, **kwargs):
        t = T()
        try:
            return method(self, *args, **kwargs)
        finally:
            d = T() - t
            stages[stage] += d
            llvm_by_fn[self.name] += d
            if stack:
                stack[-1][2] += d
    return wrapper


lib = codegen.CPUCodeLibrary
lib._optimize_functions = timed("llvm function passes", lib._optimize_functions)
lib._optimize_final_module = timed("llvm module passes", lib._optimize_final_module)
codegen.JITCodeLibrary._finalize_specific = timed("machine code", codegen.JITCodeLibrary._finalize_specific)


class Passes(event.Listener):
    def on_start(self, ev):
        stack.append([ev.data["name"], T(), 0.0])

    def on_end(self, ev):
        name, t0, nested = stack.pop()
        d = T() - t0
        stages["numba front end"] += d - nested
        m = re.match(r"(\S+) \[(.*)\]", name)
        if m:
            front_by_fn[m.group(2)] += d - nested
            signatures[m.group(2)] += m.group(1) == "nopython_type_inference"
        if stack:
            stack[-1][2] += d


event.register("numba:run_pass", Passes())
import gc

collecting = []


def on_gc(phase, info):
    if phase == "start":
        collecting.append(T())
    elif collecting:
        stages["garbage collector"] += T() - collecting.pop()


gc.callbacks.append(on_gc)
from dcgame.engine import simulate
from dcgame.studies.paper import part2_sweep

sweep = part2_sweep(1)
batch = sweep.streaming_batch()[0]
wall, cpu = time.perf_counter(), time.process_time()
simulate(sweep.model, batch, kernel=sys.argv[1])
out = {"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu}
t = time.process_time()
gc.collect()  # what the collector left for later (dcgame pauses it while numba compiles)
out["collect after"] = time.process_time() - t
out.update(stages)
names = set(front_by_fn) | set(llvm_by_fn)
out["functions"] = {f: [front_by_fn[f], llvm_by_fn[f], signatures[f]] for f in names}
print(json.dumps(out))
"""

STAGES = ("numba front end", "llvm function passes", "llvm module passes", "machine code")
# Measured inside the stages above (mostly the front end), and the full collection run after the
# call: what pausing the collector during compilation defers (dcgame.engine.collector).
COLLECTOR = ("garbage collector", "collect after")


def export(ref: str, into: Path) -> Path:
    """A fresh copy of ``src/`` at git ``ref`` ('.': the working tree) under ``into``."""
    into.mkdir(parents=True)
    if ref == ".":
        shutil.copytree(ROOT / "src", into / "src", ignore=shutil.ignore_patterns("__pycache__"))
    else:
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", ref, "src"], check=True, capture_output=True
        )
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "src"


def measure(src: Path, kernel: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), DCGAME_CACHE_DIR=str(src.parent / "cache"))  # its own cache
    env.pop("NUMBA_CACHE_DIR", None)
    done = subprocess.run(
        [sys.executable, "-c", CHILD, kernel], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernel", default="lanes", choices=("lanes", "scalar"))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--ref", action="append", help="git revision to measure ('.' = working tree)")
    parser.add_argument("--top", type=int, default=8, help="functions to list")
    args = parser.parse_args()
    refs = args.ref or ["."]
    results: dict[str, list[dict]] = {ref: [] for ref in refs}
    with tempfile.TemporaryDirectory(prefix="dcgame-compile-") as tmp:
        for r in range(args.rounds):
            for i, ref in enumerate(refs if r % 2 == 0 else refs[::-1]):
                load = os.getloadavg()[0]
                res = measure(export(ref, Path(tmp) / f"{r}-{i}"), args.kernel)
                results[ref].append(res)
                line = (
                    f"round {r + 1} {ref}: {res['wall']:.1f} s wall, {res['cpu']:.1f} CPU-s (load {load:.1f})"
                )
                print(line, file=sys.stderr, flush=True)
    print(
        f"cold first compile of the {args.kernel} kernel, paper Part II; medians over {args.rounds} round(s)"
    )
    print(f"{'measure':<24}" + "".join(f"{ref:>14}" for ref in refs))
    for key in ("wall", "cpu", *STAGES, *COLLECTOR):
        row = [statistics.median(x.get(key, 0.0) for x in results[ref]) for ref in refs]
        print(f"{key + ' (s)':<24}" + "".join(f"{v:>14.2f}" for v in row))
    for ref in refs:
        functions = results[ref][-1]["functions"]
        print(f"\n{ref}: costliest functions (last round): front end s, LLVM s, signatures")
        costliest = sorted(functions.items(), key=lambda kv: -(kv[1][0] + kv[1][1]))[: args.top]
        for name, (front, llvm, sigs) in costliest:
            print(f"  {name:<36} {front:>6.2f} {llvm:>6.2f} {sigs:>4}")


if __name__ == "__main__":
    main()
