"""How the belief moves and what the warm-started DARE does about it, step by step (issue 13).

Runs a workload once with the default warm start and ``traces=True``, then replays, trajectory
by trajectory, the compiled DARE's decisions on the recorded beliefs with a one-trajectory copy
of the kernel's logic (the scalar Newton iterate and doubling of ``kernels/dense.py``, the same
acceptance test), for each ``BeliefLQR.warm_start``. It prints

- the share of steps whose belief is bitwise the previous step's, and quantiles of ‖π_k − π_{k−1}‖₁;
- the distribution of Newton iterations per step (−1: the doubling fallback), overall, at
  unchanged and at moved beliefs, and whether the replayed totals equal the run's ``dare_stats``;
- at unchanged beliefs, how often one Newton iterate returns P bitwise equal to P_{k−1};
- per warm start, Newton passes per step per lane and per group of eight (the lanes kernel runs
  a group's passes while any of its lanes iterates).

The replay follows the beliefs of the default run: with another warm start the closed loop would
round differently, so its counts are those of that warm start on these beliefs (its statistics,
not its bits). Workloads: ``paper`` (Part II), ``imm`` (Part II under the IMM rule), ``motor``,
``random`` (``bench_plants.py``'s plants).

Run: ``python benchmarks/warm_start_census.py [paper imm motor random] [--seeds 200]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_plants  # noqa: E402
from dcgame.changedetection import IMMDetector  # noqa: E402
from dcgame.engine import LANE_WIDTHS, simulate  # noqa: E402
from dcgame.engine.kernels.dense import (  # noqa: E402
    NEWTON_MAX_ITER,
    NEWTON_RTOL,
    PREDICT_MAX_RATIO,
    _newton_step,
    _sda,
    upper_triangle,
)
from dcgame.experiment.presets import part2_sweep  # noqa: E402

MODES = {"previous": (False, False), "reuse": (True, False), "predict": (True, True)}


@njit(cache=False)
def _positive_definite(P):
    n = P.shape[0]
    chol = np.zeros((n, n))
    for j in range(n):
        s = P[j, j]
        for k in range(j):
            s -= chol[j, k] * chol[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        chol[j, j] = d
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= chol[i, k] * chol[j, k]
            chol[i, j] = t / d
    return True


@njit(cache=False)
def replay(A, B, Qm, R, beliefs, reuse, predict, iters, passes, bitwise):
    """One trajectory's DARE decisions on its recorded beliefs (T, M): accepted Newton iterations
    per step (0 reused, −1 doubling), Newton passes run, and at an unchanged belief whether the
    first iterate equals P_{k−1} bit for bit (1, 0; −1 elsewhere)."""
    M, n, _ = A.shape
    m = B.shape[2]
    iu, ju = upper_triangle(n)
    nu = iu.shape[0]
    Ab, Bb, Qb = np.empty((n, n)), np.empty((n, m)), np.empty((n, n))
    P, P_prev, P_new, sp, scr = (
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((n, n)),
    )
    K, Acl, S = np.empty((m, n)), np.empty((n, n)), np.empty((n, n))
    stein, rhs, wmm, wmn, BtP = (
        np.empty((nu, nu)),
        np.empty((nu, 1)),
        np.empty((m, m)),
        np.empty((m, n)),
        np.empty((m, n)),
    )
    acc, prev = np.full(M, np.nan), np.full(M, np.nan)
    warm = False
    for k in range(beliefs.shape[0]):
        b = beliefs[k]
        bitwise[k] = -1
        passes[k] = 0
        if reuse and warm and np.all(b == acc):
            iters[k] = 0
            continue
        for a in range(n):
            for j in range(n):
                va = 0.0
                vq = 0.0
                for i in range(M):
                    va = va + A[i, a, j] * b[i]
                    vq = vq + Qm[i, a, j] * b[i]
                Ab[a, j] = va
                Qb[a, j] = vq
            for j in range(m):
                vb = 0.0
                for i in range(M):
                    vb = vb + B[i, a, j] * b[i]
                Bb[a, j] = vb
        used = -1
        if warm:
            start = P.copy()
            if predict:
                uu = 0.0
                du = 0.0
                for i in range(M):
                    d = acc[i] - prev[i]
                    uu += d * d
                    du += (b[i] - acc[i]) * d
                if uu > 0.0 and abs(du / uu) <= PREDICT_MAX_RATIO:
                    s = du / uu
                    for i in range(n):
                        for j in range(n):
                            start[i, j] = P[i, j] + s * (P[i, j] - P_prev[i, j])
            for it in range(NEWTON_MAX_ITER):
                passes[k] = it + 1
                c = _newton_step(Ab, Bb, Qb, R, start, P_new, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP)
                if it == 0 and np.all(b == beliefs[k - 1]):
                    bitwise[k] = 1 if np.all(P_new == P) else 0
                if c < 0.0:
                    break
                start[:, :] = P_new
                if c <= NEWTON_RTOL:
                    if _positive_definite(start):
                        used = it + 1
                        sp[:, :] = start
                    break
        if used < 0:
            if _sda(Ab, Bb, Qb, R, sp):
                if _newton_step(Ab, Bb, Qb, R, sp, scr, K, Acl, S, stein, rhs, iu, ju, wmm, wmn, BtP) >= 0.0:
                    sp[:, :] = scr
        iters[k] = used
        P_prev[:, :] = P
        P[:, :] = sp
        prev[:] = acc
        acc[:] = b
        warm = True


def shares(values: np.ndarray) -> str:
    keys, counts = np.unique(values, return_counts=True)
    return ", ".join(f"{k}: {c / values.size:.2%}" for k, c in zip(keys, counts, strict=True))


def census(label: str, model, batch, detector=None) -> None:
    result = simulate(model, batch, traces=True, detector=detector)
    belief = result.traces["belief"]
    N, T, _ = belief.shape
    same = np.all(belief[:, 1:] == belief[:, :-1], axis=2)
    step = np.abs(belief[:, 1:] - belief[:, :-1]).sum(axis=2)[~same]
    A, B, Q = (np.ascontiguousarray(a) for a in (model.A, model.B, model.Q))
    print(f"== {label}: {N} trajectories x T={T}")
    quantiles = ", ".join(f"{q:.1e}" for q in np.quantile(step, [0.5, 0.9, 0.99]))
    print(f"  belief bitwise unchanged at {same.mean():.2%} of steps k >= 1; where it moved, "
          f"||dpi||_1 quantiles 50/90/99 %: {quantiles}")  # fmt: skip
    for name, (reuse, predict) in MODES.items():
        iters, passes, bitwise = (np.empty((N, T), np.int64) for _ in range(3))
        for t in range(N):
            replay(A, B, Q, np.ascontiguousarray(batch.R[t]), np.ascontiguousarray(belief[t]), reuse, predict,
                   iters[t], passes[t], bitwise[t])  # fmt: skip
        newton = np.where(iters > 0, iters, 0)
        groups = ", ".join(f"per group of {g} {group_passes(passes, g):.3f}" for g in GROUPS)
        print(f"  {name}: Newton iterations/step {newton.sum() / (N * T):.3f}, passes per lane-step "
              f"{passes.mean():.3f}, {groups}")  # fmt: skip
        if name == "previous":
            equal = np.array_equal(newton.sum(1), result.dare_stats[:, 0])
            print(f"    replayed totals equal the run's dare_stats: {equal}")
            later, at_same = iters[:, 1:], same
            print(f"    iterations per step (k >= 1): {shares(later)}")
            print(f"    at unchanged beliefs: {shares(later[at_same])}")
            print(f"    at moved beliefs: {shares(later[~at_same])}")
            flags = bitwise[:, 1:][at_same]
            flags = flags[flags >= 0]
            print(f"    at unchanged beliefs the first iterate is bitwise P_(k-1) at {flags.mean():.2%} "
                  f"of {flags.size}")  # fmt: skip


# Group sizes whose Newton passes are reported: 8 and the lanes kernel's width.
GROUPS = sorted({8, LANE_WIDTHS["lanes"]})


def group_passes(passes: np.ndarray, size: int) -> float:
    """Mean Newton passes per step of a group of ``size`` lanes, consecutive trajectories grouped as
    the lanes kernel groups them (a group iterates while any of its lanes does); NaN below one group."""
    N, T = passes.shape
    if N < size:
        return float("nan")
    return float(passes[: N // size * size].reshape(-1, size, T).max(axis=1).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workloads", nargs="*", default=["paper", "imm", "motor", "random"])
    parser.add_argument("--seeds", type=int, default=200, help="Part II seeds (the IMM workload: a fifth)")
    args = parser.parse_args()
    if "paper" in args.workloads:
        sweep = part2_sweep(args.seeds)
        census(f"paper Part II, {args.seeds} seeds", sweep.model, sweep.streaming_batch()[0])
    if "imm" in args.workloads:
        sweep = part2_sweep(max(1, args.seeds // 5))
        census(f"paper Part II, imm rule, {len(sweep.seeds)} seeds", sweep.model, sweep.streaming_batch()[0],
               detector=IMMDetector())  # fmt: skip
    plants = dict(bench_plants.plant_sweeps(2800))
    for key, label in (("motor", "examples/motor.toml"), ("random", "random n=4 m=2 M=3")):
        if key in args.workloads:
            census(label, plants[label].model, plants[label].streaming_batch()[0])


if __name__ == "__main__":
    main()
