"""Noise generation: the protocol's per-seed ``multivariate_normal`` against dcgame's draws.

docs/protocol.md fixes the stream: for each seed, ``default_rng(seed)``, then
``multivariate_normal(0, Σ_w, size=T)`` and ``multivariate_normal(0, Σ_v, size=T)``. numpy
recomputes the SVD of Σ and checks it at every call; :mod:`dcgame.noise` does that once per
covariance and draws the same numbers (bit for bit, tests/test_noise.py). This prints, for the
paper plant's (Σ_w, Σ_v) and T = 600 (one block: the usual case):

- ``protocol``: the literal per-seed loop (the baseline);
- ``noise_for_seeds``: dcgame's materialised draw;
- ``NoiseStream``: the streamed draw the engine uses, one whole-horizon block, and in blocks of
  150 steps (the measurement noise then comes from generators that first skip w's normals).

With ``--baseline REV`` (a git revision), REV's ``NoiseStream`` runs in the same rounds too.
Medians of ``--repeats`` alternating rounds, in one process, with the ratio to the baseline.

Run: ``python benchmarks/bench_noise.py [--seeds 1000] [--horizon 600] [--repeats 7] [--baseline REV]``
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
import types
from pathlib import Path

import numpy as np

from dcgame.model import paper_model
from dcgame.noise import NoiseStream, noise_for_seeds


def protocol(seeds, W, V, T):
    out = []
    for s in seeds:
        g = np.random.default_rng(int(s))
        out.append((g.multivariate_normal(np.zeros(len(W)), W, size=T),
                    g.multivariate_normal(np.zeros(len(V)), V, size=T)))  # fmt: skip
    return out


def streamed(seeds, W, V, T, block, stream_class=NoiseStream):
    stream = stream_class(seeds, W, V, T)
    return [stream.block(a, min(T, a + block)) for a in range(0, T, block)]


def noise_module_of(rev: str) -> types.ModuleType:
    """``dcgame.noise`` as it was at git revision ``rev``."""
    root = Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "-C", str(root), "show", f"{rev}:src/dcgame/noise.py"],
                            check=True, capture_output=True, text=True).stdout  # fmt: skip
    module = types.ModuleType(f"noise_at_{rev}")
    exec(compile(source, f"{rev}:src/dcgame/noise.py", "exec"), module.__dict__)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--baseline", metavar="REV", help="also time NoiseStream of this git revision")
    args = parser.parse_args()
    model = paper_model()
    W, V, T = np.asarray(model.W), np.asarray(model.V), args.horizon
    seeds = list(range(1018, 1018 + args.seeds))
    cases = {
        "protocol (per-seed multivariate_normal)": lambda: protocol(seeds, W, V, T),
        "noise_for_seeds": lambda: noise_for_seeds(seeds, W, V, T),
        "NoiseStream, one block": lambda: streamed(seeds, W, V, T, T),
        "NoiseStream, blocks of 150": lambda: streamed(seeds, W, V, T, 150),
    }
    if args.baseline:
        old = noise_module_of(args.baseline).NoiseStream
        cases[f"{args.baseline} NoiseStream, one block"] = lambda: streamed(seeds, W, V, T, T, old)
        cases[f"{args.baseline} NoiseStream, blocks of 150"] = lambda: streamed(seeds, W, V, T, 150, old)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeats):
        for name, run in cases.items():
            t = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t)
    base = statistics.median(times[next(iter(cases))])
    print(f"{args.seeds} seeds x T = {T} (n = {len(W)}, p = {len(V)}), medians of {args.repeats}")
    for name, values in times.items():
        med = statistics.median(values)
        print(f"  {name:42s} {1e3 * med:8.1f} ms   {base / med:5.2f} x the protocol loop")


if __name__ == "__main__":
    main()
