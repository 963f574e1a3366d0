"""Probing schedules: open-loop dither from its own common-random-number stream, and probing
triggered by the belief (its entropy) or by the windowed evidence |ℓ| of Theorem 1.

The dither stream
-----------------
ξ_k ~ N(0, I_m) i.i.d. For noise seed s the generator is

    numpy.random.default_rng(numpy.random.SeedSequence(s, spawn_key=(DITHER_KEY,)))

and ξ_0, ξ_1, … are its consecutive ``standard_normal(m)`` rows. The process and measurement
noise of docs/protocol.md come from ``default_rng(s)`` (spawn key ``()``); a different spawn key gives a
different SeedSequence state by construction, so the dither draws nothing from the (w, v)
stream, leaves it untouched, and is statistically independent of it. ξ depends only on s (not
on the scenario, r_s, β or schedule), so every scenario of a seed sees the same dither — paired
comparisons stay paired. Blocks of rows concatenate to the full draw, so the stream can be
delivered block by block (:class:`DitherStream`).

Triggers
--------
σ_k = σ_max · g_k with g_k ∈ [0, 1]:

- ``entropy``: g(π) = H(π)/log M = −Σ_i π_i log π_i / log M (0 log 0 = 0). g = 1 for the
  uniform belief (the detector cannot tell), g → 0 as π approaches a vertex.
- ``evidence``: g = exp(−|ℓ^W_k|/ℓ₀), where ℓ^W_k is the evidence of the last W steps,
  S_k(i) = Σ_{t=k−W+1}^{k} log𝓛_t(i), and |ℓ^W_k| the gap between the largest and the
  second-largest S_k(i). For M = 2 this is |Σ_t ℓ_t| with ℓ_t = log 𝓛_t(0)/𝓛_t(1), the
  windowed sum of Theorem 1's per-step quantity. g = 1 with no evidence (blind), g → 0 as the
  evidence grows. Before W steps have passed the window holds the steps seen so far.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from ..components.kinds import Excitation, RunInfo, Setup
from ._checks import choice, nonnegative, positive, positive_int

__all__ = [
    "DITHER_KEY",
    "dither_generator",
    "dither_noise",
    "dither_for_seeds",
    "DitherStream",
    "excite",
    "entropy_trigger",
    "evidence_trigger",
    "EvidenceWindow",
    "evidence_window_init",
    "evidence_window_step",
    "Dither",
    "BeliefProbing",
]

# The spawn key of the dither stream: ASCII "dith". Any other remedy stream takes another key.
DITHER_KEY = 0x64697468


def dither_generator(seed: int) -> np.random.Generator:
    """The dither's generator for noise seed ``seed`` (module docstring)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(DITHER_KEY,)))


def dither_noise(seed: int, horizon: int, n_inputs: int) -> np.ndarray:
    """ξ_0..ξ_{T−1} of one seed, shape (T, m)."""
    return dither_generator(seed).standard_normal((horizon, n_inputs))


def dither_for_seeds(seeds: Sequence[int] | np.ndarray, horizon: int, n_inputs: int) -> np.ndarray:
    """Stacked dither (S, T, m), one row per seed."""
    return np.stack([dither_noise(int(s), horizon, n_inputs) for s in seeds])


class DitherStream:
    """The same ξ as :func:`dither_for_seeds`, delivered in consecutive blocks (memory O(block)).

    Parameters
    ----------
    seeds : sequence of int
    n_inputs : int
        m.
    """

    def __init__(self, seeds: Sequence[int] | np.ndarray, n_inputs: int) -> None:
        self.seeds = tuple(int(s) for s in seeds)
        self.n_inputs = int(n_inputs)
        self._gens = [dither_generator(s) for s in self.seeds]
        self._next = 0

    def block(self, start: int, stop: int) -> np.ndarray:
        """ξ for steps start..stop−1, shape (S, stop − start, m); blocks must come in order."""
        if start != self._next or stop < start:
            raise ValueError(
                f"DitherStream: expected a block starting at {self._next}, got [{start}, {stop})"
            )
        self._next = stop
        return np.stack([g.standard_normal((stop - start, self.n_inputs)) for g in self._gens])


def excite(u0: np.ndarray, sigma: np.ndarray | float, xi: np.ndarray) -> np.ndarray:
    """u_k = u₀ + σ_k ξ_k, and exactly u₀ (bit for bit, −0.0 kept) where σ_k = 0.

    Parameters
    ----------
    u0 : array (N, m)
    sigma : array (N,) or float, ≥ 0
    xi : array (N, m)
    """
    sigma = np.asarray(sigma, dtype=float)
    sigma_col = sigma[..., None] if sigma.ndim else sigma
    return np.where(sigma_col == 0, u0, u0 + sigma_col * xi)


def entropy_trigger(belief: np.ndarray) -> np.ndarray:
    """g(π) = H(π)/log M ∈ [0, 1] for beliefs (N, M) → (N,); 0 when M = 1."""
    M = belief.shape[-1]
    if M == 1:
        return np.zeros(belief.shape[:-1])
    p = np.clip(belief, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log(p), 0.0)
    return np.clip(np.sum(terms, axis=-1) / np.log(M), 0.0, 1.0)


def evidence_trigger(evidence: np.ndarray, scale: float) -> np.ndarray:
    """g = exp(−|ℓ|/ℓ₀) ∈ (0, 1] for evidence |ℓ| (N,) ≥ 0 and scale ℓ₀ > 0."""
    return np.exp(-np.abs(evidence) / scale)


class EvidenceWindow(NamedTuple):
    """State of the windowed evidence: the last W steps' log-likelihoods and the next slot."""

    buffer: np.ndarray  # (N, W, M), zeros for steps not yet seen
    position: int  # slot of the next step, k mod W


def evidence_window_init(n_trajectories: int, n_modes: int, window: int) -> EvidenceWindow:
    """The empty window (no step seen)."""
    return EvidenceWindow(np.zeros((n_trajectories, window, n_modes)), 0)


def evidence_window_step(state: EvidenceWindow, loglik: np.ndarray) -> tuple[EvidenceWindow, np.ndarray]:
    """Add step k's log-likelihoods (N, M) and return (new state, |ℓ^W_k| (N,)).

    The state is not modified (the buffer is copied). The windowed sums are recomputed from the
    buffer, so no rounding accumulates over long horizons.
    """
    buffer = state.buffer.copy()
    W = buffer.shape[1]
    buffer[:, state.position, :] = loglik
    sums = np.sum(buffer, axis=1)  # S_k(i), (N, M)
    if sums.shape[-1] == 1:
        gap = np.zeros(len(sums))
    else:
        top_two = np.sort(sums, axis=-1)[:, -2:]
        gap = top_two[:, 1] - top_two[:, 0]
    return EvidenceWindow(buffer, (state.position + 1) % W), gap


# Compiled forms (lane layout, see dcgame.components.kinds). Names carry the component's name.


def dither_excite_lanes(u, delta, xi, sigma, q):
    """Lane q: δ = σ ξ_k into ``delta``, and u ← u + δ unless σ = 0 (then u is kept bit for bit,
    as :func:`excite` does)."""
    m = u.shape[0]
    for a in range(m):
        d = sigma * xi[a, q]
        delta[a, q] = d
        if sigma != 0.0:
            u[a, q] = u[a, q] + d


def dither_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def dither_step(k, belief, loglik, x_hat, xi, u, delta, const, fs, is_, ws):
    """Compiled dither: u_k = u₀ + σ ξ_k, δ_k = σ ξ_k, σ = const[0]."""
    sigma = const[0]
    for q in range(u.shape[1]):
        dither_excite_lanes(u, delta, xi, sigma, q)


def belief_probing_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def belief_probing_step(k, belief, loglik, x_hat, xi, u, delta, const, fs, is_, ws):
    """Compiled belief-triggered probing: σ_k = σ_max g_k, g from the entropy of π_k or from the
    windowed evidence (window W of log 𝓛 in fs (W·M, L), next slot in is_[0]); then the dither."""
    sigma_max, evidence, W, scale, log_M = const
    M = belief.shape[0]
    Lq = u.shape[1]
    for q in range(Lq):
        if evidence:
            pos = is_[0, q]
            for i in range(M):
                fs[pos * M + i, q] = loglik[i, q]
            is_[0, q] = (pos + 1) % W
            top = -np.inf
            second = -np.inf
            for i in range(M):
                total = 0.0
                for t in range(W):
                    total += fs[t * M + i, q]
                if total > top:
                    second = top
                    top = total
                elif total > second:
                    second = total
            gap = top - second if M > 1 else 0.0
            g = math.exp(-abs(gap) / scale)
        elif M == 1:
            g = 0.0
        else:
            h = 0.0
            for i in range(M):
                pi = min(max(belief[i, q], 0.0), 1.0)
                if pi > 0.0:
                    h += -pi * math.log(pi)
            g = min(max(h / log_M, 0.0), 1.0)
        dither_excite_lanes(u, delta, xi, sigma_max * g, q)


@dataclass(frozen=True)
class Dither(Excitation):
    """Open-loop dither: u_k = −K(π_k)x̂_k + σ ξ_k, ξ from the dither stream.

    A step component (excitation): the driver streams ξ_k of each trajectory's noise seed
    (``uses_dither``); numpy reference :func:`excite`, compiled :func:`dither_step`.

    Parameters
    ----------
    sigma : float
        σ ≥ 0 (0 is bit-identical to no remedy).
    """

    kind: ClassVar[str] = "excitation"
    name: ClassVar[str] = "dither"
    uses_dither: ClassVar[bool] = True
    compiled_step = dither_step
    compiled_workspace = dither_workspace
    compiled_functions = (dither_excite_lanes,)

    sigma: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma", nonnegative("dither.sigma", self.sigma))

    def input(self, u0: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """u_k (N, m) from the nominal u₀ (N, m) and this step's ξ_k (N, m)."""
        return excite(u0, self.sigma, xi)

    def setup(self, model, run: RunInfo) -> Setup:
        return Setup(const=(float(self.sigma),))

    def reference_step(self, k, setup, state, belief, loglik, x_hat, xi, u):
        """(u_k, δ_k = σ ξ_k, state)."""
        return self.input(u, xi), self.sigma * xi, state


@dataclass(frozen=True)
class BeliefProbing(Excitation):
    """Belief-triggered probing: u_k = u₀ + σ_max g_k ξ_k, probing when the detector is blind.

    A step component (excitation) drawing ξ_k from the dither stream (``uses_dither``). State
    carried between time blocks (compiled): the evidence window's log-likelihoods (W·M floats)
    and its next slot (one integer) per trajectory; none for the entropy trigger.

    Parameters
    ----------
    sigma_max : float
        σ_max ≥ 0.
    trigger : {"entropy", "evidence"}
        g from the belief's normalised entropy or from the windowed evidence (module docstring).
    window : int
        W ≥ 1, steps in the evidence window (``evidence`` only).
    scale : float
        ℓ₀ > 0, the evidence (nats) at which g has fallen to 1/e (``evidence`` only).
    """

    kind: ClassVar[str] = "excitation"
    name: ClassVar[str] = "belief_probing"
    uses_dither: ClassVar[bool] = True
    compiled_step = belief_probing_step
    compiled_workspace = belief_probing_workspace
    compiled_functions = (dither_excite_lanes,)

    sigma_max: float = 0.1
    trigger: str = "entropy"
    window: int = 20
    scale: float = 5.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_max", nonnegative("belief_probing.sigma_max", self.sigma_max))
        object.__setattr__(
            self, "trigger", choice("belief_probing.trigger", self.trigger, ("entropy", "evidence"))
        )
        object.__setattr__(self, "window", positive_int("belief_probing.window", self.window))
        object.__setattr__(self, "scale", positive("belief_probing.scale", self.scale))

    def initial_state(self, n_trajectories: int, n_modes: int) -> EvidenceWindow | None:
        """The carried state: the evidence window, or ``None`` for the entropy trigger."""
        if self.trigger == "evidence":
            return evidence_window_init(n_trajectories, n_modes, self.window)
        return None

    def sigma(
        self, belief: np.ndarray, loglik: np.ndarray, state: EvidenceWindow | None
    ) -> tuple[np.ndarray, EvidenceWindow | None]:
        """(σ_k (N,), new state) from π_k (N, M) and step k's log𝓛_k (N, M)."""
        if self.trigger == "entropy":
            return self.sigma_max * entropy_trigger(belief), state
        state, gap = evidence_window_step(state, loglik)
        return self.sigma_max * evidence_trigger(gap, self.scale), state

    def setup(self, model, run: RunInfo) -> Setup:
        N, M = run.n_trajectories, model.n_modes
        evidence = self.trigger == "evidence"
        log_M = float(np.log(max(M, 2)))
        const = (float(self.sigma_max), evidence, int(self.window), float(self.scale), log_M)
        fstate = np.zeros((N, self.window * M if evidence else 0))
        return Setup(const=const, fstate=fstate, istate=np.zeros((N, 1), dtype=np.int64),
                     data={"N": N, "M": M})  # fmt: skip

    def reference_state(self, setup: Setup):
        return self.initial_state(setup.data["N"], setup.data["M"])

    def reference_step(self, k, setup, state, belief, loglik, x_hat, xi, u):
        """(u_k, δ_k = σ_k ξ_k, window state)."""
        sigma, state = self.sigma(belief, loglik, state)
        return excite(u, sigma, xi), sigma[:, None] * xi, state

    def reference_finish(self, setup: Setup, state) -> dict:
        return {}
