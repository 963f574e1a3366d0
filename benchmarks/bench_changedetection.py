"""Per-step speed of the change detectors' numpy reference steps beside the tempered Bayes update.

Prints the median time of one step over a batch (N trajectories, M = 2 modes) and its ratio to
the tempered-Bayes numpy step (:func:`dcgame.detector.tempered_update`), all measured in this
process, medians of repeats. The compiled forms (and the issue's 1.5× target against the compiled
tempered-Bayes step) await the pluggable step; these figures are the numpy reference only.

    python benchmarks/bench_changedetection.py [N]
"""

from __future__ import annotations

import sys
import timeit

import numpy as np

from dcgame.changedetection import imm
from dcgame.changedetection.statistics import (
    cusum_init,
    cusum_step,
    shiryaev_init,
    shiryaev_step,
    window_glr_init,
    window_glr_step,
)
from dcgame.detector import tempered_update
from dcgame.model import paper_model
from dcgame.observers import observer_step, steady_state_kalman_gains


def median_seconds(fn, repeats: int = 7, number: int = 20) -> float:
    return float(np.median(timeit.repeat(fn, repeat=repeats, number=number))) / number


def main(N: int = 10_000) -> None:
    rng = np.random.default_rng(0)
    model = paper_model()
    loglik = rng.normal(size=(N, 2))
    belief = np.full((N, 2), 0.5)
    beta = np.ones(N)
    cases = {
        "tempered_bayes": lambda: tempered_update(belief, loglik, beta, 1e-12),
        "cusum": (lambda s: lambda: cusum_step(s, loglik, 5.0))(cusum_init(np.zeros(N, int), 2)),
        "shiryaev_roberts": (lambda s: lambda: shiryaev_step(s, loglik, 5.0))(
            shiryaev_init(np.zeros(N, int), 2)
        ),
        "window_glr W=20": (lambda s: lambda: window_glr_step(s, loglik, 5.0))(
            window_glr_init(np.zeros(N, int), 2, 20)
        ),
    }
    x_hat, u, y = np.zeros((N, 2, 3)), np.zeros((N, 1)), rng.normal(size=(N, 2))
    L = steady_state_kalman_gains(model)[0]
    state = imm.imm_init(belief, 3)
    transition = np.array([[0.99, 0.01], [0.01, 0.99]])
    bank = {
        "observer bank + tempered_bayes": lambda: (
            observer_step(x_hat, u, y, model.A, model.B, model.C, L),
            tempered_update(belief, loglik, beta, 1e-12),
        ),
        "imm (mixing + filters + mu)": lambda: imm.imm_step(state, u, y, model, transition),
    }
    print(f"numpy reference steps, N = {N}, M = 2 (median of 7 x 20 calls)")
    times = {name: median_seconds(fn) for name, fn in cases.items()}
    base = times["tempered_bayes"]
    for name, t in times.items():
        print(f"  {name:32s} {1e6 * t:9.1f} us/step   ratio to tempered_bayes {t / base:5.2f}")
    times = {name: median_seconds(fn) for name, fn in bank.items()}
    base = times["observer bank + tempered_bayes"]
    for name, t in times.items():
        print(f"  {name:32s} {1e6 * t:9.1f} us/step   ratio to bank + tempered_bayes {t / base:5.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
