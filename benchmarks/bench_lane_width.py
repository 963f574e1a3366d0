"""The lanes kernel's width L: trajectory-step rates of L = 8 against L = 16, paired, bit-identical.

Issue 13 lists "16 lanes where the vector width allows". The composer generates the lanes layout
for any L (``LANE_WIDTHS["lanes"]``, 16 since this measurement; 8 before). For each workload of
``bench_plants.py`` — the paper's Part II (exact and gain table), ``examples/motor.toml``, the
random 4-state 2-input 3-mode plant, and the paper plant under the IMM rule — this runs the same
batch at every width given, the widths alternating within each of ``--repeats`` rounds, and prints
the median wall and per-CPU-second rates, the ratio of the CPU rates against the first width, and
whether every result array equals the first width's bit for bit. Each width's kernel is compiled
(or loaded) before anything is timed; the first call's CPU seconds are printed. 32 lanes do not
compile with numba 0.68 (the helpers' 32-element tuple literals).

Run: ``python benchmarks/bench_lane_width.py [--widths 8,16] [--trajectories 2800] [--repeats 7]``
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_plants import plant_sweeps  # noqa: E402
from dcgame.changedetection import IMMDetector  # noqa: E402
from dcgame.engine import LANE_WIDTHS, simulate  # noqa: E402
from dcgame.gaintable import build_gain_table  # noqa: E402

FIELDS = ("E_K", "E_pi", "J_total", "delays", "dare_stats", "diverged")


@contextlib.contextmanager
def lane_width(lanes: int):
    """The engine's ``kernel="lanes"`` layout at width ``lanes`` while the block runs."""
    previous = LANE_WIDTHS["lanes"]
    LANE_WIDTHS["lanes"] = lanes
    try:
        yield
    finally:
        LANE_WIDTHS["lanes"] = previous


def identical(a, b) -> bool:
    """Every result array of ``a`` equals ``b``'s bit for bit (NaN where NaN)."""
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            if x is not y:
                return False
        elif not np.array_equal(x, y, equal_nan=True):
            return False
    return True


def workloads(trajectories: int):
    """(label, model, batch, keyword arguments of simulate)."""
    for label, sweep in plant_sweeps(trajectories):
        batch, _ = sweep.streaming_batch()
        yield label, sweep.model, batch, {}
        if label.startswith("paper"):
            table = build_gain_table(sweep.model, batch.R)
            yield "paper, gain table", sweep.model, batch, {"gain_table": table}
            yield "paper, imm rule", sweep.model, batch, {"detector": IMMDetector()}


def run(width: int, model, batch, kwargs: dict):
    """The batch on the lanes layout at ``width``."""
    with lane_width(width):
        return simulate(model, batch, backend="numba", kernel="lanes", **kwargs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--widths", default="8,16", help="comma-separated widths; the first is the baseline")
    parser.add_argument("--trajectories", type=int, default=2800)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    widths = [int(w) for w in args.widths.split(",")]
    print(f"lane widths {widths}, medians of {args.repeats} alternating rounds; rates in trajectory-steps/s")
    for label, model, batch, kwargs in workloads(args.trajectories):
        steps = batch.size * batch.horizon
        first, wall, cpu = {}, {w: [] for w in widths}, {w: [] for w in widths}

        for width in widths:
            start = time.process_time()
            first[width] = run(width, model, batch, kwargs)
            print(f"  {label}: L={width} first call {time.process_time() - start:.1f} CPU-s", flush=True)
        for _ in range(args.repeats):
            for width in widths:
                start, cpu0 = time.perf_counter(), time.process_time()
                run(width, model, batch, kwargs)
                wall[width].append(time.perf_counter() - start)
                cpu[width].append(time.process_time() - cpu0)
        base = statistics.median(cpu[widths[0]])
        for width in widths:
            w, c = statistics.median(wall[width]), statistics.median(cpu[width])
            print(f"{label:<22} L={width:<3d} wall {steps / w:>12,.0f}   per CPU-s {steps / c:>12,.0f}   "
                  f"x{base / c:.2f} per CPU-s vs L={widths[0]}   bit-identical: "
                  f"{identical(first[widths[0]], first[width])}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
