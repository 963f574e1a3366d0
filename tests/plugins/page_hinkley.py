"""A Page–Hinkley detector rule, as a dcgame plug-in (docs/extending.md)."""

import dataclasses
from typing import ClassVar

import numpy as np

from dcgame.components.detectors import gaussian_loglik_lanes
from dcgame.components.kinds import DetectorRule, Setup
from dcgame.detector import GaussianLikelihood
from dcgame.errors import DcgameError

# A module constant the compiled form reads: frozen into the kernel as a number.
PH_FLOOR = 1e-12


def page_hinkley_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def page_hinkley_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Compiled: Page–Hinkley statistics of every mode against the decided one, lane by lane."""
    whitener, log_norm, delta, threshold = const
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    M = loglik.shape[0]
    for q in range(loglik.shape[1]):
        d = is_[0, q]
        best = d
        score = threshold
        for j in range(M):
            if j != d:
                fs[j, q] += loglik[j, q] - loglik[d, q] - delta
                fs[M + j, q] = min(fs[M + j, q], fs[j, q])
                if fs[j, q] - fs[M + j, q] > score:
                    best = j
                    score = fs[j, q] - fs[M + j, q]
        if best != d:
            is_[0, q] = best
            for j in range(2 * M):
                fs[j, q] = 0.0
        for i in range(M):
            belief[i, q] = (1.0 if i == best else PH_FLOOR) / (1.0 + (M - 1) * PH_FLOOR)


@dataclasses.dataclass(frozen=True)
class PageHinkley(DetectorRule):
    """Page–Hinkley test on the log-likelihood ratios against the decided mode d.

    For each mode j ≠ d: m_j += log 𝓛(j) − log 𝓛(d) − δ and its running minimum; d switches to
    the j with the largest m_j − min m_j once that exceeds λ. π_k is the floored one-hot of d.
    """

    name: ClassVar[str] = "page_hinkley"
    compiled_step = page_hinkley_step
    compiled_workspace = page_hinkley_workspace
    compiled_functions = (gaussian_loglik_lanes,)

    delta: float = 0.05
    threshold: float = 8.0

    def validate(self, model):
        if not self.delta >= 0:
            raise DcgameError(f"page_hinkley.delta: expected a number >= 0, got {self.delta!r}")
        if not self.threshold > 0:
            raise DcgameError(f"page_hinkley.threshold: expected a positive number, got {self.threshold!r}")

    def initial_belief(self, initial_modes, n_modes):
        return _onehot(np.asarray(initial_modes), n_modes)

    def setup(self, model, run):
        likelihood = GaussianLikelihood(model.likelihood_cov)
        N, M = run.n_trajectories, model.n_modes
        const = (likelihood.whitener, likelihood.log_norm, float(self.delta), float(self.threshold))
        return Setup(const=const, fstate=np.zeros((N, 2 * M)), istate=np.asarray(run.initial_modes)[:, None],
                     data={"likelihood": likelihood})  # fmt: skip

    def reference_step(self, k, setup, state, innovation, modes, belief):
        loglik = setup.data["likelihood"](innovation)
        M = loglik.shape[1]
        stat, low, d = state["fstate"][:, :M], state["fstate"][:, M:], state["istate"][:, 0]
        rows = np.arange(len(d))
        others = np.arange(M) != d[:, None]
        stat += np.where(others, loglik - loglik[rows, d][:, None] - self.delta, 0.0)
        np.minimum(low, stat, out=low)
        gap = np.where(others, stat - low, -np.inf)
        best = np.argmax(gap, axis=1)
        alarm = gap[rows, best] > self.threshold
        d[alarm] = best[alarm]
        state["fstate"][alarm] = 0.0
        return _onehot(d, M), loglik, state


def _onehot(decision, n_modes):
    """The floored one-hot belief (N, M) of the decided modes (N,)."""
    belief = np.where(np.arange(n_modes) == decision[:, None], 1.0, PH_FLOOR)
    return belief / (1.0 + (n_modes - 1) * PH_FLOOR)
