"""The closed-loop comparison of docs/detectors.md: every detector feeding the controller.

Paper plant, β = 1, ε = 1e-12, at r_s = 0.25 and 16: the periodic schedule H = 200 (T = 600) for
delays, missed switches, false alarms per 1,000 steps and cost; the fixed schedule (mode 0,
T = 3000) for ARL₀. Each detector runs in closed loop through the compiled engine on the same
noise (seeds 1018…). The tempered rule "holds" a mode when its belief reaches 0.99, a decision
rule holds its decision (for ε = 1e-12 the same thing). Prints a markdown table.

    python benchmarks/detectors_closed_loop_table.py [n_seeds] [chunk] [n_fixed]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from dcgame.changedetection import (
    CusumDetector,
    OracleDetector,
    ShiryaevRobertsDetector,
    WindowGLRDetector,
    arl0,
    belief_holds,
    decision_holds,
    detection_records,
    summarise,
)
from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.model import paper_model
from dcgame.noise import noise_for_seeds
from dcgame.schedules import FixedSchedule, PeriodicSchedule

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from detectors_paper_table import _concat  # noqa: E402

R_S = (0.25, 16.0)
T, T_FIXED = 600, 3000
DETECTORS = {
    "tempered Bayes": None,
    "CUSUM h = 5": CusumDetector(h=5.0),
    "CUSUM h = 8": CusumDetector(h=8.0),
    "Shiryaev–Roberts h = 7": ShiryaevRobertsDetector(h=7.0),
    "window GLR W = 20, h = 5": WindowGLRDetector(h=5.0, window=20),
    "oracle": OracleDetector(),
}


def holds_of(name: str, result) -> np.ndarray:
    belief = result.traces["belief"]
    if DETECTORS[name] is None:
        return belief_holds(belief, 0.99)
    return decision_holds(np.argmax(belief, axis=2), belief.shape[2])


def run(n_seeds: int, chunk: int, n_fixed: int) -> None:
    model = paper_model()
    started = time.perf_counter()
    print(
        f"paper plant, beta = 1, closed loop; periodic H = 200, T = {T}, {n_seeds} seeds from 1018; "
        f"fixed mode 0, T = {T_FIXED}, {n_fixed} seeds\n"
    )
    records: dict = {}
    costs: dict = {}
    for schedule_name, schedule, horizon, count in (
        ("periodic", PeriodicSchedule(200), T, n_seeds),
        ("fixed", FixedSchedule(0), T_FIXED, n_fixed),
    ):
        modes_row = schedule.modes(horizon)[None]
        for start in range(0, count, chunk):
            seeds = list(range(1018 + start, 1018 + min(count, start + chunk)))
            w, v = noise_for_seeds(seeds, model.W, model.V, horizon)
            N = len(seeds)
            for rs in R_S:
                batch = TrajectoryBatch(
                    schedules=modes_row, schedule_index=np.zeros(N, dtype=np.int64), w=w, v=v,
                    noise_index=np.arange(N), R=weight_matrices(np.full(N, rs), 1), beta=np.ones(N),
                )  # fmt: skip
                for name, det in DETECTORS.items():
                    result = simulate(model, batch, detector=det, traces=True, kernel="lanes")
                    modes = result.traces["mode"]
                    key = (schedule_name, name, rs)
                    records.setdefault(key, []).append(detection_records(holds_of(name, result), modes))
                    costs.setdefault(key, []).append(result.J_total)
                    del result
    print(
        "| r_s | detector | 0→1 delay median / mean | 1→0 delay median / mean | missed | FA /1000 (periodic) "
        "| ARL₀ fixed mode 0 [95 % CI] | J_total median / mean (periodic) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for rs in R_S:
        for name in DETECTORS:
            switches, runs = _concat(records[("periodic", name, rs)])
            s = summarise(switches, runs)
            cells = []
            for a, b in ((0, 1), (1, 0)):
                sel = (switches.from_mode == a) & (switches.to_mode == b) & ~switches.missed
                d = switches.delay[sel]
                cells.append(f"{np.median(d):g} / {d.mean():.2f}" if d.size else "—")
            _, fixed_runs = _concat(records[("fixed", name, rs)])
            a0 = arl0(fixed_runs)
            arl = (
                f"> {a0.lower:.2g} (no alarm)" if not np.isfinite(a0.estimate)
                else f"{a0.estimate:.3g} [{a0.lower:.3g}, {a0.upper:.3g}]"
            )  # fmt: skip
            J = np.concatenate(costs[("periodic", name, rs)])
            print(
                f"| {rs:g} | {name} | {cells[0]} | {cells[1]} | {s.n_missed} | {s.false_alarms_per_1000:.3g} "
                f"| {arl} | {np.median(J):.1f} / {np.mean(J):.1f} |"
            )
    print(f"\n(elapsed {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    run(*(args + [1000, 250, 500][len(args) :]))
