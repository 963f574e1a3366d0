"""The closed-loop comparison of docs/detectors.md: every detector feeding the controller.

Paper plant, β = 1, ε = 1e-12, at r_s = 0.25 and 16: the periodic schedule H = 200 (T = 600) for
delays, missed switches, false alarms per 1,000 steps and cost; the fixed schedule (mode 0,
T = 3000) for ARL₀. Each detector runs in closed loop through the compiled engine on the same
noise (seeds 1018…). The tempered rule and the IMM (μ_k, Π of mean dwell 200) "hold" a mode when
their belief reaches 0.99, a decision rule holds its decision (for ε = 1e-12 the same thing).
Prints a markdown table, then a second one with 95 % intervals for the main comparisons: every
seed of the periodic schedule has exactly one 0→1 and one 1→0 switch, so per-seed delays, costs
and false-alarm counts are i.i.d. over seeds and paired across detectors and r_s (common random
numbers); the intervals are percentile bootstraps over seeds (:func:`seed_bootstrap_ci`, seeded);
the false-alarm rate's interval is the exact Poisson (Garwood) one of the total count (false
alarms are rare, a bootstrap of mostly-zero counts degenerates), the missed-switch bound a
Wilson interval.

    python benchmarks/detectors_closed_loop_table.py [n_seeds] [chunk] [n_fixed]
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.stats import chi2

from dcgame.changedetection import (
    CusumDetector,
    IMMDetector,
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
from dcgame.experiment.stats import wilson_interval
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
    "IMM (dwell 200)": IMMDetector(),
    "oracle": OracleDetector(),
}


BOOTSTRAP_SEED = 20261218
# Rows added after the table was published draw their bootstrap resamples from their own stream,
# so the intervals of the other rows (one shared stream, drawn row by row) stay what they were.
OWN_STREAM = {"IMM (dwell 200)": BOOTSTRAP_SEED + 1}


def seed_bootstrap_ci(
    statistic,
    columns: tuple[np.ndarray, ...],
    *,
    rng: np.random.Generator,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    block: int = 250,
) -> tuple[float, float, float]:
    """Percentile-bootstrap interval of a statistic of per-seed columns, resampling seeds.

    Parameters
    ----------
    statistic : callable
        ``statistic(*arrays)`` with arrays of shape (b, n) (b resamples of the n seeds, rows
        paired across the columns) returning shape (b,); applied to ``c[None]`` for the estimate.
    columns : tuple of arrays (n,)
        One value per seed each (e.g. a detector's delay and another's on the same seed).
    rng : numpy.random.Generator
        The only source of randomness.
    n_resamples, confidence, block
        B, the level, and how many resamples are drawn at once (memory b·n).

    Returns
    -------
    (estimate, low, high)
    """
    cols = [np.asarray(c, dtype=float) for c in columns]
    n = cols[0].size
    reps = []
    for start in range(0, n_resamples, block):
        idx = rng.integers(0, n, size=(min(block, n_resamples - start), n))
        reps.append(np.asarray(statistic(*[c[idx] for c in cols]), dtype=float))
    reps = np.concatenate(reps)
    alpha = 1.0 - confidence
    low, high = np.quantile(reps, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(statistic(*[c[None] for c in cols])[0]), float(low), float(high)


def _mean(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=1)


def _mean_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a - b).mean(axis=1)


def _gap_share(bayes: np.ndarray, det: np.ndarray, oracle: np.ndarray) -> np.ndarray:
    """(mean J_Bayes − mean J_det) / (mean J_Bayes − mean J_oracle)."""
    return (bayes - det).mean(axis=1) / (bayes - oracle).mean(axis=1)


def _mean_ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a.mean(axis=1) / b.mean(axis=1)


def _nanmean(x: np.ndarray) -> np.ndarray:
    """The mean over detected switches (a missed switch is NaN)."""
    return np.nanmean(x, axis=1)


def _nanmean_ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.nanmean(a, axis=1) / np.nanmean(b, axis=1)


def per_seed_delays(switches, n_runs: int) -> dict[tuple[int, int], np.ndarray]:
    """Delay of each run's switch per direction (NaN if missed); every run of the periodic
    schedule has exactly one switch of each direction (checked)."""
    out = {}
    for a, b in ((0, 1), (1, 0)):
        sel = (switches.from_mode == a) & (switches.to_mode == b)
        if not np.array_equal(np.sort(switches.run[sel]), np.arange(n_runs)):
            raise RuntimeError(f"expected exactly one {a}->{b} switch per run")
        d = np.full(n_runs, np.nan)
        d[switches.run[sel]] = np.where(switches.missed[sel], np.nan, switches.delay[sel])
        out[(a, b)] = d
    return out


def poisson_rate_ci(count: int, exposure: float, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood) interval of a Poisson rate: count events in ``exposure`` units,
    [χ²_{α/2}(2k)/2, χ²_{1−α/2}(2k+2)/2] / exposure, the lower end 0 for k = 0."""
    alpha = 1.0 - confidence
    low = 0.0 if count == 0 else chi2.ppf(alpha / 2.0, 2 * count) / 2.0
    return float(low / exposure), float(chi2.ppf(1.0 - alpha / 2.0, 2 * count + 2) / 2.0 / exposure)


def _fmt(est: float, low: float, high: float, digits: int = 3) -> str:
    return f"{est:.{digits}g} [{low:.{digits}g}, {high:.{digits}g}]"


def interval_table(records: dict, costs: dict) -> None:
    """Print the 95 % intervals of the main comparisons (see the module docstring)."""
    shared = np.random.default_rng(BOOTSTRAP_SEED)
    streams = {name: np.random.default_rng(seed) for name, seed in OWN_STREAM.items()}
    per_seed: dict = {}
    for rs in R_S:
        for name in DETECTORS:
            switches, runs = _concat(records[("periodic", name, rs)])
            n = runs.steps.size
            per_seed[(name, rs)] = {
                "delay": per_seed_delays(switches, n),
                "J": np.concatenate(costs[("periodic", name, rs)]),
                "fa": int(runs.n_false_alarms.sum()),
                "kilosteps": float(runs.steps.sum()) / 1000.0,
                "missed": int(switches.missed.sum()),
                "switches": int(switches.missed.size),
            }
    print(
        "\n95 % intervals (bootstrap over seeds, B = 2000, seed "
        f"{BOOTSTRAP_SEED}; paired on the same noise). Delay gain = tempered Bayes' delay minus the "
        "detector's, per switch; cost gain = J_Bayes − J_det per run; gap closed = cost gain / "
        "(J_Bayes − J_oracle); FA: exact Poisson interval of the count n.\n"
    )
    print(
        "| r_s | detector | delay gain 0→1 | delay gain 1→0 | mean J_total | cost gain | gap closed "
        "| FA /1000 (periodic) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for rs in R_S:
        bayes, oracle = per_seed[("tempered Bayes", rs)], per_seed[("oracle", rs)]
        for name in DETECTORS:
            rng = streams.get(name, shared)
            x = per_seed[(name, rs)]
            gains = [
                _fmt(*seed_bootstrap_ci(_mean_difference, (bayes["delay"][d], x["delay"][d]), rng=rng))
                if name != "tempered Bayes" and not np.isnan(x["delay"][d]).any()
                else "—"
                for d in ((0, 1), (1, 0))
            ]
            J = _fmt(*seed_bootstrap_ci(_mean, (x["J"],), rng=rng), 4)
            if name == "tempered Bayes":
                cost_gain = gap = "—"
            else:
                cost_gain = _fmt(*seed_bootstrap_ci(_mean_difference, (bayes["J"], x["J"]), rng=rng))
                gap = _fmt(*seed_bootstrap_ci(_gap_share, (bayes["J"], x["J"], oracle["J"]), rng=rng), 2)
            rate = x["fa"] / x["kilosteps"]
            fa = f"{_fmt(rate, *poisson_rate_ci(x['fa'], x['kilosteps']), 2)} (n = {x['fa']})"
            print(f"| {rs:g} | {name} | {gains[0]} | {gains[1]} | {J} | {cost_gain} | {gap} | {fa} |")
    clean = [x for (name, _), x in per_seed.items() if OWN_STREAM.get(name) is None]
    missed = max(x["missed"] for x in clean)
    switches = min(x["switches"] for x in clean)
    _, upper = wilson_interval(missed, switches)
    print(
        f"\nMissed switches: at most {missed} of {switches} for every detector but "
        f"{', '.join(OWN_STREAM)} and every r_s (Wilson 95 % upper bound of the missed share "
        f"{float(upper):.2g})."
    )
    for (name, rs), x in per_seed.items():
        if OWN_STREAM.get(name) is not None:
            low, high = wilson_interval(x["missed"], x["switches"])
            print(
                f"{name}, r_s = {rs:g}: {x['missed']} of {x['switches']} switches missed "
                f"(share {x['missed'] / x['switches']:.3g} [{float(low):.3g}, {float(high):.3g}])"
            )
    lo, hi = R_S
    print(
        f"\nBlindness: mean 1→0 delay at r_s = {hi:g} divided by that at r_s = {lo:g} (same seeds), "
        "95 % bootstrap interval over seeds\n"
    )
    print(f"| detector | mean 1→0 delay r_s = {lo:g} | r_s = {hi:g} | ratio |")
    print("|---|---|---|---|")
    for name in DETECTORS:
        if name == "oracle":
            continue
        rng = streams.get(name, shared)
        a, b = per_seed[(name, lo)]["delay"][(1, 0)], per_seed[(name, hi)]["delay"][(1, 0)]
        # With missed switches: means over the detected ones (a lower bound of the delay), marked.
        mean, ratio, mark = (
            (_nanmean, _nanmean_ratio, " (detected switches only)")
            if np.isnan(a).any() or np.isnan(b).any() else (_mean, _mean_ratio, "")
        )  # fmt: skip
        print(
            f"| {name}{mark} | {_fmt(*seed_bootstrap_ci(mean, (a,), rng=rng))} "
            f"| {_fmt(*seed_bootstrap_ci(mean, (b,), rng=rng))} "
            f"| {_fmt(*seed_bootstrap_ci(ratio, (b, a), rng=rng))} |"
        )


def holds_of(name: str, result) -> np.ndarray:
    belief = result.traces["belief"]
    if DETECTORS[name] is None or isinstance(DETECTORS[name], IMMDetector):
        return belief_holds(belief, 0.99)  # belief rules hold a mode at 0.99, as the paper's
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
                    if name in OWN_STREAM:  # the IMM's belief also held at a lower level, 0.9
                        low = detection_records(belief_holds(result.traces["belief"], 0.9), modes)
                        records.setdefault((*key, 0.9), []).append(low)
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
    interval_table(records, costs)
    for name in OWN_STREAM:
        print(f"\n{name} holding a mode at belief 0.9 instead of 0.99 (periodic schedule):\n")
        print("| r_s | 0→1 delay median / mean | 1→0 delay median / mean | missed 0→1 | missed 1→0 |")
        print("|---|---|---|---|---|")
        for rs in R_S:
            switches, _ = _concat(records[("periodic", name, rs, 0.9)])
            cells, missed = [], []
            for a, b in ((0, 1), (1, 0)):
                way = (switches.from_mode == a) & (switches.to_mode == b)
                d = switches.delay[way & ~switches.missed]
                cells.append(f"{np.median(d):g} / {d.mean():.2f}" if d.size else "—")
                missed.append(f"{int(switches.missed[way].sum())} of {int(way.sum())}")
            print(f"| {rs:g} | {cells[0]} | {cells[1]} | {missed[0]} | {missed[1]} |")
        lo, hi = R_S
        a = per_seed_delays(_concat(records[("periodic", name, lo, 0.9)])[0], n_seeds)[(1, 0)]
        b = per_seed_delays(_concat(records[("periodic", name, hi, 0.9)])[0], n_seeds)[(1, 0)]
        if not (np.isnan(a).any() or np.isnan(b).any()):
            rng = np.random.default_rng(OWN_STREAM[name] + 1)
            ratio = _fmt(*seed_bootstrap_ci(_mean_ratio, (b, a), rng=rng))
            print(f"\nBlindness at 0.9: mean 1→0 delay at r_s = {hi:g} / at r_s = {lo:g}: {ratio}")
    print(f"\n(elapsed {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    run(*(args + [1000, 250, 500][len(args) :]))
