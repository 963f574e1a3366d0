"""Per-step cost of the remedies' numpy functions against the paper's numpy control step.

For a batch of N trajectories on the paper plant, times (median of repeats, same process):

- baseline: the belief-LQR control step of the numpy reference, ``belief_gain`` (batched DARE)
  plus u = −K(π)x̂;
- each remedy's per-step work on top of it: the dither ``excite``, the entropy and the windowed
  evidence triggers, the active design (quadratic form + exact trust-region solve), and the
  MJLS/robust inputs (their gains are solved once per r_s, timed separately);

and prints each as milliseconds per step and as a ratio to the baseline. Figures are printed,
never asserted. The compiled step (issue 8) will have its own figures.

Usage::

    python benchmarks/bench_remedies.py --n 1000 --repeats 15
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from dcgame.controller import belief_gain
from dcgame.model import paper_model
from dcgame.remedies import (
    ActiveDesign,
    BeliefProbing,
    belief_weighted_input,
    coupled_riccati,
    excite,
    map_mode,
    mjls_gains,
    mode_estimate,
    mode_input,
    robust_gain,
)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    model = paper_model()
    N = args.n
    belief = rng.dirichlet(np.ones(2), N)
    x_bank = rng.standard_normal((N, 2, 3))
    x_hat = np.einsum("ni,nia->na", belief, x_bank)
    R = np.broadcast_to(np.eye(1), (N, 1, 1))
    u0 = rng.standard_normal((N, 1))
    xi = rng.standard_normal((N, 1))
    loglik = rng.standard_normal((N, 2))
    Pi = np.array([[0.98, 0.02], [0.04, 0.96]])
    gains = mjls_gains(model, Pi, R[:1])[0]
    probing = BeliefProbing(sigma_max=0.2, trigger="evidence")
    state = probing.initial_state(N, 2)
    active = ActiveDesign(delta_max=0.2, weight=0.1)

    def baseline():
        K, _ = belief_gain(belief, model, R)
        return -np.einsum("nab,nb->na", K, x_hat)

    cases = {
        "dither excite": lambda: excite(u0, 0.1, xi),
        "entropy trigger": lambda: BeliefProbing(sigma_max=0.2).sigma(belief, loglik, None),
        "evidence trigger (W=20)": lambda: probing.sigma(belief, loglik, state),
        "active design (m=1)": lambda: active.input(x_bank, belief, u0, model, R),
        "mjls belief-weighted input": lambda: belief_weighted_input(gains, x_hat, belief),
        "mjls MAP input": lambda: mode_input(
            gains, mode_estimate(x_bank, map_mode(belief)), map_mode(belief)
        ),
    }
    with threadpool_limits(1):
        base = median_time(baseline, args.repeats)
        print(f"# N = {N}, median of {args.repeats}; baseline belief-LQR step {1e3 * base:.3f} ms")
        print("case,ms_per_step,ratio_to_baseline")
        for name, fn in cases.items():
            t = median_time(fn, args.repeats)
            print(f"{name},{1e3 * t:.4f},{t / base:.4f}")
        once = {
            "coupled Riccati (once per r_s)": lambda: coupled_riccati(
                model.A, model.B, model.Q, np.eye(1), Pi
            ),
            "robust minimax gain (once per r_s)": lambda: robust_gain(model.A, model.B, model.Q, np.eye(1)),
        }
        for name, fn in once.items():
            t = median_time(fn, max(3, args.repeats // 3))
            print(f"{name},{1e3 * t:.4f},{t / base:.4f}")


if __name__ == "__main__":
    main()
