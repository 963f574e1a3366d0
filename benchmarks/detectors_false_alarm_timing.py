"""Where the closed-loop false alarms of docs/detectors.md fall on the periodic schedule.

Paper plant, β = 1, periodic H = 200, T = 600 (switches 0→1 at k = 200, 1→0 at k = 400), the
same seeds and detectors as benchmarks/detectors_closed_loop_table.py, each in closed loop.
Prints per detector and r_s the number of false alarms, of runs with one, and how many runs have
their first false alarm within 10 steps after a switch (a rule flipping back right after it
decided the new mode) against the rest.

    python benchmarks/detectors_false_alarm_timing.py [n_seeds]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from dcgame.changedetection import detection_records
from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.model import paper_model
from dcgame.noise import noise_for_seeds
from dcgame.schedules import PeriodicSchedule

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detectors_closed_loop_table import DETECTORS, R_S, T, holds_of  # noqa: E402

NAMES = ("CUSUM h = 5", "CUSUM h = 8", "Shiryaev–Roberts h = 7", "tempered Bayes")


def run(n_seeds: int) -> None:
    model = paper_model()
    seeds = list(range(1018, 1018 + n_seeds))
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    N = len(seeds)
    modes_row = PeriodicSchedule(200).modes(T)[None]
    print(f"periodic H = 200, T = {T}, seeds 1018…{1017 + n_seeds}, closed loop\n")
    print(
        "| r_s | detector | false alarms | runs with one "
        "| first within 10 steps after k = 200 | after k = 400 | elsewhere |"
    )
    print("|---|---|---|---|---|---|---|")
    for rs in R_S:
        batch = TrajectoryBatch(
            schedules=modes_row, schedule_index=np.zeros(N, dtype=np.int64), w=w, v=v,
            noise_index=np.arange(N), R=weight_matrices(np.full(N, rs), 1), beta=np.ones(N),
        )  # fmt: skip
        for name in NAMES:
            result = simulate(model, batch, detector=DETECTORS[name], traces=True, kernel="lanes")
            _, runs = detection_records(holds_of(name, result), result.traces["mode"])
            f = runs.first_false_alarm[runs.first_false_alarm >= 0]
            after = [int(((f >= k) & (f < k + 10)).sum()) for k in (200, 400)]
            print(
                f"| {rs:g} | {name} | {int(runs.n_false_alarms.sum())} | {f.size} | {after[0]} | {after[1]} "
                f"| {f.size - sum(after)} |"
            )


if __name__ == "__main__":
    run(*[int(a) for a in sys.argv[1:2]] or [2000])
