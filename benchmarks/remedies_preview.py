"""A preview of the remedies study on the paper plant, with the numpy oracle simulation of tests/.

Until the pluggable step runs the remedies compiled (``dcgame remedies``), this script runs the
per-step numpy simulation ``tests/remedies_sim.py`` on the paper plant: periodic schedule H = 200,
T = 600, β = 1, seeds 1018…, every remedy on top of the paper's belief LQR, and prints per
(remedy, r_s): the median relative state cost 100·J_total/J_total(r_s = 0.25, no remedy) of the
same seed, the median extra LQ cost against the remedy-free loop at the same r_s, the median
probing energy Σ‖δ‖², the median aggregated detection delay (seeds without a failed switch), and
the number of seeds with a failed switch. Figures are printed, never asserted.

Usage::

    python benchmarks/remedies_preview.py --seeds 200 --r-s 0.25,1,4,16
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

from dcgame.model import paper_model
from dcgame.remedies import ActiveDesign, BeliefProbing, Dither, lq_cost, probe_energy, state_cost
from dcgame.schedules import PeriodicSchedule, switch_times

ROOT = Path(__file__).resolve().parents[1]


def _sim():
    spec = importlib.util.spec_from_file_location("remedies_sim", ROOT / "tests" / "remedies_sim.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["remedies_sim"] = module
    spec.loader.exec_module(module)
    return module


REMEDIES = {
    "none": None,
    "dither(0.05)": Dither(sigma=0.05),
    "dither(0.2)": Dither(sigma=0.2),
    "entropy(0.2)": BeliefProbing(sigma_max=0.2, trigger="entropy"),
    "evidence(0.2)": BeliefProbing(sigma_max=0.2, trigger="evidence", window=20, scale=5.0),
    "active(0.1; λ=1)": ActiveDesign(delta_max=0.1, weight=1.0),
    "active(0.3; λ=0.1)": ActiveDesign(delta_max=0.3, weight=0.1),
}


def delays(belief: np.ndarray, modes: np.ndarray, threshold: float = 0.99) -> np.ndarray:
    """Aggregated detection delay per trajectory (NaN if some switch is never detected)."""
    ks = switch_times(modes[0])
    ends = [*ks[1:], modes.shape[1]]
    total = np.zeros(len(belief))
    for k_s, end in zip(ks, ends):
        hit = belief[:, k_s:end, :][np.arange(len(belief))[:, None], np.arange(end - k_s), modes[:, k_s:end]]
        found = hit >= threshold
        first = np.where(found.any(axis=1), np.argmax(found, axis=1), np.nan)
        total = total + first
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--r-s", default="0.25,1,4,16")
    parser.add_argument("--horizon", type=int, default=600)
    args = parser.parse_args()
    sim = _sim()
    model = paper_model()
    seeds = list(range(1018, 1018 + args.seeds))
    r_values = [float(r) for r in args.r_s.split(",")]
    modes = np.tile(PeriodicSchedule(H=200).modes(args.horizon), (len(seeds), 1))
    runs = {}
    start = time.perf_counter()
    for r_s in sorted(set([0.25, *r_values])):
        for name, remedy in REMEDIES.items():
            out = sim.simulate_closed_loop(model, seeds, modes, r_s, remedy=remedy)
            runs[name, r_s] = (
                state_cost(out["state"]),
                lq_cost(out["state"], out["input"], out["mode"], model.Q, r_s * np.eye(1)),
                probe_energy(out["probe"]),
                delays(out["belief"], modes),
            )
    print(f"# {len(seeds)} seeds, T = {args.horizon}, periodic H = 200, beta = 1; "
          f"{time.perf_counter() - start:.0f} s")  # fmt: skip
    print("remedy,r_s,state_cost_rel_median,extra_lq_median,probe_energy_median,delay_median,failed_seeds")
    base = runs["none", 0.25][0]
    for r_s in r_values:
        for name in REMEDIES:
            J, lq, probe, delay = runs[name, r_s]
            extra = lq - runs["none", r_s][1]
            ok = np.isfinite(delay)
            delay_median = np.median(delay[ok]) if ok.any() else float("nan")
            print(
                f"{name},{r_s:g},{np.median(100 * J / base):.1f},{np.median(extra):.1f},"
                f"{np.median(probe):.3g},{delay_median:.0f},{int((~ok).sum())}"
            )


if __name__ == "__main__":
    main()
