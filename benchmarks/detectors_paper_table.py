"""The worked comparison of docs/detectors.md: detectors and the pre-check on the paper plant.

Simulates the paper's closed loop (tempered Bayes, β = 1, docs/protocol.md) at r_s = 0.25 and 16 on the
periodic schedule H = 200 (T = 600) and on the fixed schedule (mode 0, T = 600), records the
log-likelihood traces, and replays CUSUM, Shiryaev–Roberts and the window-limited GLR on them
(open loop: the controller reacted to the Bayes detector). Prints markdown tables: the pre-check
(drift, growth rate, mean-evidence time) beside the measured per-switch delays, misses, false
alarms and ARL₀, and CUSUM's classical approximations fed with the pre-check's drift.

    python benchmarks/detectors_paper_table.py [n_seeds] [chunk] [n_fixed]
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from dcgame.changedetection import (
    CusumDetector,
    ShiryaevRobertsDetector,
    WindowGLRDetector,
    arl0,
    bayes_evidence_needed,
    belief_holds,
    detectability,
    detection_records,
    replay_holds,
    siegmund_arl,
    summarise,
)
from dcgame.changedetection.metrics import RunRecords, SwitchRecords
from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.model import paper_model
from dcgame.noise import noise_for_seeds
from dcgame.schedules import FixedSchedule, PeriodicSchedule

R_S = (0.25, 16.0)
T = 600
T_FIXED = 3000
H_CUSUM = 5.0
DETECTORS = {
    "cusum h=2": CusumDetector(h=2.0),
    "cusum h=3": CusumDetector(h=3.0),
    "cusum h=5": CusumDetector(h=H_CUSUM),
    "cusum h=8": CusumDetector(h=8.0),
    "shiryaev_roberts h=7": ShiryaevRobertsDetector(h=7.0),
    "window_glr W=20 h=5": WindowGLRDetector(h=5.0, window=20),
}


def _concat(parts: list[tuple[SwitchRecords, RunRecords]]) -> tuple[SwitchRecords, RunRecords]:
    """Records of consecutive chunks as one set (run indices offset)."""
    offsets = np.cumsum([0] + [r.steps.size for _, r in parts[:-1]])

    def joined(records, name, shift):
        return np.concatenate(
            [getattr(x, name) + o if shift else getattr(x, name) for x, o in zip(records, offsets)]
        )

    sw, rr = [p[0] for p in parts], [p[1] for p in parts]
    switches = SwitchRecords(
        **{f.name: joined(sw, f.name, f.name == "run") for f in dataclasses.fields(SwitchRecords)}
    )
    runs = RunRecords(**{f.name: joined(rr, f.name, False) for f in dataclasses.fields(RunRecords)})
    return switches, runs


def run(n_seeds: int, chunk: int, n_fixed: int) -> None:
    model = paper_model()
    started = time.perf_counter()
    print(
        f"paper plant, beta = 1; periodic H = 200, T = {T}, {n_seeds} seeds from 1018; "
        f"fixed mode 0, T = {T_FIXED}, {n_fixed} seeds; chunks of {chunk}\n"
    )
    h_bayes = bayes_evidence_needed()
    pre = {
        h: {(r.from_mode, r.to_mode, r.r_s): r for r in detectability(model, R_S, h=h, dwell=200)}
        for h in (h_bayes, H_CUSUM)
    }
    print("## Pre-check (stationary drift where the loop is stable; mean-evidence time to h otherwise)\n")
    print(
        "| r_s | switch | loop | spectral radius | drift/step | sd/step | mean evidence time h=32.2 | h=5 |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for rs in R_S:
        for j, i in ((0, 1), (1, 0), (0, 0), (1, 1)):
            r = pre[h_bayes][(j, i, rs)]
            t_b, t_c = r.mean_evidence_time, pre[H_CUSUM][(j, i, rs)].mean_evidence_time
            print(
                f"| {rs:g} | {j}->{i} | {'stable' if r.stable else 'unstable'} | {r.spectral_radius:.3f} | "
                f"{r.drift:.3g} | {r.llr_sd:.3g} | {t_b if t_b >= 0 else 'never'} | "
                f"{t_c if t_c >= 0 else 'never'} |"
            )
    records: dict[tuple[str, str, float], list] = {}
    increments: dict[float, np.ndarray] = {}
    costs: dict[tuple[str, float], list] = {}
    for schedule_name, schedule, horizon, count in (
        ("periodic", PeriodicSchedule(200), T, n_seeds),
        ("fixed", FixedSchedule(0), T_FIXED, n_fixed),
    ):
        modes_row = schedule.modes(horizon)[None]
        for start in range(0, count, chunk):
            seeds = list(range(1018 + start, 1018 + min(count, start + chunk)))
            w, v = noise_for_seeds(seeds, model.W, model.V, horizon)
            for rs in R_S:
                N = len(seeds)
                batch = TrajectoryBatch(
                    schedules=modes_row, schedule_index=np.zeros(N, dtype=np.int64), w=w, v=v,
                    noise_index=np.arange(N), R=weight_matrices(np.full(N, rs), 1), beta=np.ones(N),
                )  # fmt: skip
                result = simulate(model, batch, traces=True)
                loglik, modes = result.traces["loglik"], result.traces["mode"]
                if schedule_name == "fixed" and start == 0:
                    increments[rs] = loglik[:, 100:, 1] - loglik[:, 100:, 0]
                costs.setdefault((schedule_name, rs), []).append(result.J_total)
                holds = {"tempered_bayes (closed loop)": belief_holds(result.traces["belief"], 0.99)}
                for name, det in DETECTORS.items():
                    holds[name + " (replay)"] = replay_holds(det, loglik, modes[:, 0])
                for name, hh in holds.items():
                    records.setdefault((schedule_name, name, rs), []).append(detection_records(hh, modes))
                del result, loglik
    print(f"\n## Measured, periodic H = 200 (per switch, pooled over {n_seeds} seeds)\n")
    print(
        "| r_s | detector | switch | n | missed | delay median [p25, p75] | mean | false alarms /1000 steps |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for rs in R_S:
        for name in ["tempered_bayes (closed loop)", *[d + " (replay)" for d in DETECTORS]]:
            switches, runs = _concat(records[("periodic", name, rs)])
            s = summarise(switches, runs)
            for (a, b), _ in s.by_direction.items():
                sel = (switches.from_mode == a) & (switches.to_mode == b)
                d = switches.delay[sel & ~switches.missed]
                q = np.percentile(d, [50, 25, 75]) if d.size else [np.nan] * 3
                print(
                    f"| {rs:g} | {name} | {a}->{b} | {sel.sum()} | {int(np.sum(switches.missed[sel]))} | "
                    f"{q[0]:g} [{q[1]:g}, {q[2]:g}] | {d.mean():.2f} | {s.false_alarms_per_1000:.3g} |"
                )
        print(
            f"| {rs:g} | cost J_total median (closed loop) | | | | "
            f"{np.median(np.concatenate(costs[('periodic', rs)])):.1f} | | |"
        )
    print(f"\n## Measured, fixed mode 0 (false alarms; ARL0 censored at T = {T_FIXED})\n")
    print(
        "| r_s | detector | false alarms /1000 | ARL0 [95% CI] | censored runs "
        "| Siegmund ARL0 from pre-check drift |"
    )
    print("|---|---|---|---|---|---|")
    for rs in R_S:
        fa = pre[h_bayes][(0, 0, rs)]
        for name in ["tempered_bayes (closed loop)", *[d + " (replay)" for d in DETECTORS]]:
            switches, runs = _concat(records[("fixed", name, rs)])
            s = summarise(switches, runs)
            a = arl0(runs)
            h = DETECTORS[name[: -len(" (replay)")]].h if name.startswith("cusum") else None
            approx = f"{siegmund_arl(h, fa.drift, fa.llr_sd):.3g}" if h else ""
            print(
                f"| {rs:g} | {name} | {s.false_alarms_per_1000:.3g} | "
                f"{a.estimate:.4g} [{a.lower:.4g}, {a.upper:.4g}] | "
                f"{a.n_censored}/{a.n_runs} | {approx} |"
            )
    print("\n## LLR increments log L(1) - log L(0) under fixed mode 0 (steps 100.., first chunk)\n")
    print(
        "| r_s | pre-check drift | measured mean | pre-check sd | measured sd | lag-1 autocorr | skewness |"
    )
    print("|---|---|---|---|---|---|---|")
    for rs in R_S:
        x = increments[rs]
        c = x - x.mean()
        lag1 = float(np.mean(c[:, 1:] * c[:, :-1]) / np.mean(c * c))
        skew = float(np.mean(c**3) / np.mean(c * c) ** 1.5)
        fa = pre[h_bayes][(0, 0, rs)]
        print(
            f"| {rs:g} | {fa.drift:.4f} | {x.mean():.4f} | {fa.llr_sd:.4f} | {x.std():.4f} | "
            f"{lag1:.3f} | {skew:.2f} |"
        )
    print(f"\n(elapsed {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    run(*(args + [1000, 250, 500][len(args) :]))
