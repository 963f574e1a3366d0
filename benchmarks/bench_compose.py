"""Paired steady rates of the composed kernel against its composition before issue 8's compile work.

Issue 8 shortened the first compilation by composing the kernel differently: the bodies of the
inlined component functions are pasted into the driver's source (:mod:`dcgame.engine.inline`)
instead of being inlined by numba, and the doubling fallback is called through C callables
(:mod:`dcgame.engine.kernels.fallback`) instead of being linked into the kernel. This benchmark
builds, in one process, the kernel as composed now and as composed before (the composer with
both switched off; ``--check-source REV`` verifies that this reproduces the generated source of
git revision REV byte for byte), and times them on the paper's Part II workload, exact DARE and
gain table, alternating the two kernels call by call. It prints medians of wall time and of
process CPU time, the rates and their ratios (now / before), and checks the results are
bit-identical. Both kernels are compiled (or loaded from the cache) first.

Run: ``python benchmarks/bench_compose.py [--seeds 40] [--repeats 6] [--check-source REV]``
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from dcgame.engine import compiled, compose, simulate
from dcgame.engine.api import resolve_components
from dcgame.gaintable import build_gain_table
from dcgame.studies.paper import part2_sweep

ROOT = Path(__file__).resolve().parents[1]

# The composition before: no pasting, and the dense fallback imported and linked as before.
_BEFORE_FALLBACK = types.SimpleNamespace(FUNCTIONS=(), IMPORTS=(), register=lambda: {})
_BEFORE_DENSE = (
    "from dcgame.engine.kernels.dense import DARE_FAILED, NEWTON_MAX_ITER, NEWTON_RTOL, _newton_step, _sda"
)


@contextlib.contextmanager
def composed_before():
    """The composer as before issue 8's compile work, while the context is active."""
    saved = compose.inline_calls, compose.fallback, compose._DENSE_IMPORT, compose._kernel_source
    source_now = compose._kernel_source

    def source_before(variants, lanes):
        flag = "# Whether the kernel calls the doubling fallback by symbol"
        text = source_now(variants, lanes)
        start = text.index(flag)
        end = text.index("USES_FALLBACK = ", start)
        return text[:start] + text[text.index("\n\n", end) + 2 :]

    compose.inline_calls = lambda source, callees, aliases=None: source
    compose.fallback = _BEFORE_FALLBACK
    compose._DENSE_IMPORT = _BEFORE_DENSE
    compose._kernel_source = source_before
    compose._module_path_of.cache_clear()
    try:
        yield
    finally:
        compose.inline_calls, compose.fallback, compose._DENSE_IMPORT, compose._kernel_source = saved
        compose._module_path_of.cache_clear()


def source_at(rev: str, gain_table: bool) -> str:
    """The generated kernel source of git revision ``rev`` for the paper's components (8 lanes)."""
    code = (
        "from dcgame.engine.compose import kernel_source\n"
        "from dcgame.engine.api import resolve_components\n"
        "from dcgame.studies.paper import part2_sweep\n"
        "from dcgame.gaintable import build_gain_table\n"
        "s = part2_sweep(1); b = s.streaming_batch()[0]\n"
        f"t = build_gain_table(s.model, b.R) if {gain_table} else None\n"
        "import sys; sys.stdout.write(kernel_source(resolve_components(s.model, gain_table=t), 8))\n"
    )
    with_tree = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "src"], check=True, capture_output=True
    )
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(["tar", "-x", "-C", tmp], input=with_tree.stdout, check=True)
        env = dict(os.environ, PYTHONPATH=str(Path(tmp) / "src"))
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
        )
    return out.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=40, help="Part II seeds (35 trajectories each)")
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--check-source", metavar="REV", help="compare 'before' with REV's generated source")
    args = parser.parse_args()

    sweep = part2_sweep(args.seeds)
    model = sweep.model
    batch, _ = sweep.streaming_batch()
    steps = batch.size * sweep.horizon
    table = build_gain_table(model, batch.R)
    small = part2_sweep(1).streaming_batch()[0]
    paths = {"exact": {}, "gain table": {"gain_table": table}}

    modules = {}
    for label in ("before", "now"):
        with composed_before() if label == "before" else contextlib.nullcontext():
            for path, kwargs in paths.items():
                components = resolve_components(model, **kwargs)
                if args.check_source and label == "before":
                    same = compose.kernel_source(components, 8) == source_at(args.check_source, bool(kwargs))
                    print(f"{path}: 'before' source equals {args.check_source}'s: {same}")
                modules[label, path] = compose.kernel_module(components, 8)
    real = compiled.kernel_module

    def run(label: str, path: str, b):
        compiled.kernel_module = lambda components, lanes: modules[label, path]
        try:
            return simulate(model, b, kernel="lanes", **paths[path])
        finally:
            compiled.kernel_module = real

    for label in ("before", "now"):  # compile or load every kernel before timing
        for path in paths:
            run(label, path, small)
    wall = {(label, path): [] for label in ("before", "now") for path in paths}
    cpu = {key: [] for key in wall}
    results = {}
    for r in range(args.repeats):
        for path in paths:
            for label in ("before", "now") if r % 2 == 0 else ("now", "before"):
                t, c = time.perf_counter(), time.process_time()
                results[label, path] = run(label, path, batch)
                wall[label, path].append(time.perf_counter() - t)
                cpu[label, path].append(time.process_time() - c)
    print(
        f"paired kernel rates: Part II, {batch.size} trajectories x T={sweep.horizon}, 8 lanes, "
        f"medians of {args.repeats} alternating repeats, load {os.getloadavg()[0]:.1f}"
    )
    header = f"{'path':<12} {'kernel':<7} {'wall s':>8} {'CPU s':>8} {'traj-steps/s':>14}"
    print(f"{header} {'now/before wall':>16} {'per CPU-s':>10}")
    for path in paths:
        for label in ("before", "now"):
            w, c = statistics.median(wall[label, path]), statistics.median(cpu[label, path])
            ratio = ""
            if label == "now":
                wb, cb = statistics.median(wall["before", path]), statistics.median(cpu["before", path])
                ratio = f"{wb / w:>16.3f} {cb / c:>10.3f}"
            print(f"{path:<12} {label:<7} {w:>8.3f} {c:>8.3f} {steps / w:>14,.0f} {ratio}")
    for path in paths:
        a, b = results["before", path], results["now", path]
        same = all(
            np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True)
            if getattr(a, name) is not None or getattr(b, name) is not None
            else True
            for name in ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats")
        )
        print(f"{path}: results bit-identical: {same}")


if __name__ == "__main__":
    main()
