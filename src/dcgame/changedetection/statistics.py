"""Sequential change-detection statistics over mode log-likelihoods, batched and one step at a time.

Every rule here watches the log-likelihoods log 𝓛_k(i) of the mode-conditioned innovations (the
same numbers the tempered Bayes detector uses, docs/protocol.md) and keeps a *decided mode* d_k. For
each alternative mode i ≠ d it accumulates the log-likelihood ratio

    ℓ_k(i) = log 𝓛_k(i) − log 𝓛_k(d)

into a statistic; when the largest statistic reaches the threshold h the rule raises an alarm,
decides that alternative, and restarts every statistic (so the next alarm is judged against the
new decided mode with fresh evidence only). For M > 2 there is one statistic per alternative.

The rules (each a ``*_init`` giving the state and a ``*_step`` advancing a batch by one step):

- CUSUM (Page 1954): S_k(i) = max(0, S_{k−1}(i) + ℓ_k(i)), alarm when max_i S_k(i) ≥ h.
- Shiryaev–Roberts / Bayesian Shiryaev (Shiryaev 1963, Roberts 1966), in log space:
  R_k(i) = (1 + R_{k−1}(i))·exp(ℓ_k(i))/(1 − ρ), alarm when log R_k(i) ≥ h. With ρ = 0 this is
  the Shiryaev–Roberts statistic; with a geometric change prior of rate ρ ∈ (0, 1) it is
  Shiryaev's posterior odds of a change divided by ρ (p_k/(1−p_k) = ρ·R_k), the Bayes-optimal
  rule for that prior. One function covers both because the recursions differ only by 1/(1 − ρ).
- Window-limited GLR (Willsky & Jones 1976; Lai 1998): with known post-change modes the
  generalised likelihood ratio maximises over the change time only, G_k(i) = max over
  k − W < j ≤ k of Σ_{t=j..k} ℓ_t(i); ``statistic="sum"`` gives the plain sliding-window
  likelihood ratio Σ over the last W steps. Steps before the last alarm are never reused.

Two rules watch the *normalised innovations* e^(i)_k = L_i⁻¹ r^(i)_k instead (Σ_i = L_i L_iᵀ, the
likelihood covariance; N(0, I) when Σ_i is the filter's innovation covariance and mode i is
true). Each keeps one statistic per mode's filter, alarms when the decided mode's statistic
reaches h, and then decides the alternative whose own statistic is smallest (the filter most
consistent with its model; ties to the lowest index), restarting its window:

- windowed χ² test: χ²_k(i) = Σ over the last W steps of ‖e^(i)_t‖², χ²(pW) under mode i; an
  alarm needs a full window (W steps since the start or the last alarm).
- GLR for an additive bias of unknown magnitude in the normalised innovations, over a sliding
  window (Willsky & Jones 1976): e_t = ν + N(0, I) from an unknown onset j, so
  2 log GLR_k(i) = max over k − c < j ≤ k of ‖Σ_{t=j..k} e^(i)_t‖² / (k − j + 1), with
  c = min(W, steps since the last alarm); for each j that term is χ²(p) under mode i.

State is carried in small named tuples of arrays, batch axis first, so a compiled detector
component can hold the same arrays between steps. :func:`run_rule` applies a step function over
a whole trace (N, T, M).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from ..errors import DcgameError

__all__ = [
    "CusumState",
    "ShiryaevState",
    "WindowState",
    "InnovationWindowState",
    "RuleTrace",
    "cusum_init",
    "cusum_step",
    "shiryaev_init",
    "shiryaev_step",
    "window_glr_init",
    "window_glr_step",
    "chi2_window_init",
    "chi2_window_step",
    "bias_glr_init",
    "bias_glr_step",
    "normalised_innovations",
    "decision_belief",
    "run_rule",
    "log_likelihood_ratios",
]


class CusumState(NamedTuple):
    """CUSUM state of a batch.

    Attributes
    ----------
    decision : array (N,) of int
        d_k, the decided mode.
    stat : array (N, M)
        S_k(i); the entry of the decided mode is 0 and never alarms.
    """

    decision: np.ndarray
    stat: np.ndarray


class ShiryaevState(NamedTuple):
    """Shiryaev–Roberts state: ``decision`` (N,) and ``stat`` (N, M) = log R_k(i), −inf at d_k."""

    decision: np.ndarray
    stat: np.ndarray


class WindowState(NamedTuple):
    """Window-limited GLR state.

    Attributes
    ----------
    decision : array (N,) of int
    stat : array (N, M)
        G_k(i) after the last step; −inf at the decided mode.
    cum : array (N, M)
        C_{k}(i) = Σ ℓ_t(i) over the steps since the last alarm (0 right after it).
    ring : array (N, W, M)
        The W most recent cumulative sums C_{k−W}..C_{k−1} before this step (+inf where a slot
        lies before the last alarm; the value at the alarm itself is 0), in ring order.
    position : int
        Ring slot of the oldest entry, overwritten next; the same for the whole batch.
    """

    decision: np.ndarray
    stat: np.ndarray
    cum: np.ndarray
    ring: np.ndarray
    position: int


class InnovationWindowState(NamedTuple):
    """State of the windowed χ² test and of the bias GLR (rules on normalised innovations).

    Attributes
    ----------
    decision : array (N,) of int
    stat : array (N, M)
        χ²_k(i) or 2 log GLR_k(i) of every mode's filter (0 right after an alarm).
    ring : array (N, W, M) (χ²: ‖e^(i)_t‖²) or (N, W, M, p) (GLR: e^(i)_t)
        The last W entries, 0 in slots not filled since the last alarm, in ring order.
    count : array (N,) of int
        Steps in the window, min(W, steps since the start or the last alarm).
    position : int
        Ring slot written next; the same for the whole batch.
    """

    decision: np.ndarray
    stat: np.ndarray
    ring: np.ndarray
    count: np.ndarray
    position: int


class RuleTrace(NamedTuple):
    """A rule run over a trace: ``decision`` (N, T) d_k, ``stat`` (N, T, M), ``alarm`` (N, T) bool."""

    decision: np.ndarray
    stat: np.ndarray
    alarm: np.ndarray


def _initial(initial_modes: Any, n_modes: int) -> np.ndarray:
    modes = np.asarray(initial_modes, dtype=np.int64).reshape(-1)
    if n_modes < 2:
        raise DcgameError(f"n_modes: a change detector needs at least two modes, got {n_modes}")
    if modes.size and (modes.min() < 0 or modes.max() >= n_modes):
        raise DcgameError(f"initial_modes: expected mode indices in 0..{n_modes - 1}")
    return modes.copy()


def _positive(name: str, value: Any) -> np.ndarray:
    h = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise DcgameError(f"{name}: expected a positive number, got {value}")
    return h


def log_likelihood_ratios(loglik: np.ndarray, decision: np.ndarray) -> np.ndarray:
    """ℓ(i) = log 𝓛(i) − log 𝓛(d) for log-likelihoods (N, M) and decided modes (N,) → (N, M)."""
    rows = np.arange(loglik.shape[0])
    return loglik - loglik[rows, decision][:, None]


def _alarm(
    decision: np.ndarray, stat: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Alarm where the largest alternative statistic reaches h; the new decision is its mode.

    Returns (alarm (N,), new decision (N,), the argmax (N,)). Ties go to the lowest mode index.
    """
    rows = np.arange(stat.shape[0])
    masked = stat.copy()
    masked[rows, decision] = -np.inf
    best = np.argmax(masked, axis=1)
    alarm = masked[rows, best] >= h
    return alarm, np.where(alarm, best, decision), best


def cusum_init(initial_modes: Any, n_modes: int) -> CusumState:
    """CUSUM state before step 0: d = θ_0 (the detector starts believing the initial mode), S = 0.

    Parameters
    ----------
    initial_modes : array (N,) of int
    n_modes : int
        M ≥ 2.
    """
    decision = _initial(initial_modes, n_modes)
    return CusumState(decision, np.zeros((decision.size, n_modes)))


def cusum_step(state: CusumState, loglik: np.ndarray, h: Any) -> tuple[CusumState, np.ndarray]:
    """One step of Page's CUSUM against the decided mode, with reset after an alarm.

    S_k(i) = max(0, S_{k−1}(i) + log 𝓛_k(i) − log 𝓛_k(d_{k−1})) for i ≠ d_{k−1}; alarm when
    max_i S_k(i) ≥ h, then d_k = argmax_i S_k(i) and every S_k = 0.

    Parameters
    ----------
    state : CusumState
    loglik : array (N, M)
        log 𝓛_k(i).
    h : float or array (N,)
        Threshold h > 0 (per trajectory allowed, for operating curves on one batch).

    Returns
    -------
    state : CusumState
    alarm : array (N,) of bool
    """
    h = _positive("h", h)
    llr = log_likelihood_ratios(loglik, state.decision)
    stat = np.maximum(0.0, state.stat + llr)
    stat[np.arange(stat.shape[0]), state.decision] = 0.0
    alarm, decision, _ = _alarm(state.decision, stat, h)
    stat[alarm] = 0.0
    return CusumState(decision, stat), alarm


def shiryaev_init(initial_modes: Any, n_modes: int) -> ShiryaevState:
    """Shiryaev–Roberts state before step 0: d = θ_0, R = 0 (log R = −inf)."""
    decision = _initial(initial_modes, n_modes)
    return ShiryaevState(decision, np.full((decision.size, n_modes), -np.inf))


def shiryaev_step(
    state: ShiryaevState, loglik: np.ndarray, h: Any, rho: float = 0.0
) -> tuple[ShiryaevState, np.ndarray]:
    """One step of the Shiryaev–Roberts (ρ = 0) or Bayesian Shiryaev (0 < ρ < 1) procedure.

    log R_k(i) = ℓ_k(i) − log(1 − ρ) + log(1 + R_{k−1}(i)) for i ≠ d_{k−1}; alarm when
    max_i log R_k(i) ≥ h, then d_k = argmax and every R_k = 0.

    Parameters
    ----------
    state : ShiryaevState
    loglik : array (N, M)
    h : float or array (N,)
        log A > 0, the threshold on log R. For Shiryaev's rule "alarm when the posterior
        probability of a change reaches 1 − α", h = log((1 − α)/(α ρ)).
    rho : float
        ρ ∈ [0, 1), the per-step change probability of the geometric prior.

    Returns
    -------
    state : ShiryaevState
    alarm : array (N,) of bool
    """
    h = _positive("h", h)
    if not 0.0 <= rho < 1.0:
        raise DcgameError(f"rho: expected a probability in [0, 1), got {rho}")
    llr = log_likelihood_ratios(loglik, state.decision)
    # log(1 + R) = logaddexp(0, log R); R = 0 enters as log R = −inf.
    stat = llr - np.log1p(-rho) + np.logaddexp(0.0, state.stat)
    stat[np.arange(stat.shape[0]), state.decision] = -np.inf
    alarm, decision, _ = _alarm(state.decision, stat, h)
    stat[alarm] = -np.inf
    return ShiryaevState(decision, stat), alarm


def window_glr_init(initial_modes: Any, n_modes: int, window: int) -> WindowState:
    """Window-limited GLR state before step 0: d = θ_0, no evidence (C_{−1} = 0 the only entry)."""
    if int(window) != window or window < 1:
        raise DcgameError(f"window: expected a positive integer, got {window}")
    decision = _initial(initial_modes, n_modes)
    N, W = decision.size, int(window)
    ring = np.full((N, W, n_modes), np.inf)
    ring[:, W - 1] = 0.0  # C_{−1} = 0, the newest entry; slot 0 (the oldest) is written first
    return WindowState(decision, np.full((N, n_modes), -np.inf), np.zeros((N, n_modes)), ring, 0)


def window_glr_step(
    state: WindowState, loglik: np.ndarray, h: Any, statistic: str = "glr"
) -> tuple[WindowState, np.ndarray]:
    """One step of the window-limited GLR (or the sliding-window LR) against the decided mode.

    With ℓ_t(i) = log 𝓛_t(i) − log 𝓛_t(d_{k−1}) over the c = min(W, steps since the last alarm)
    newest steps t = k−c+1..k:

    - ``statistic="glr"``: G_k(i) = max over k−c < j ≤ k of Σ_{t=j..k} ℓ_t(i);
    - ``statistic="sum"``: G_k(i) = Σ_{t=k−c+1..k} ℓ_t(i).

    Alarm when max_i G_k(i) ≥ h; then d_k = argmax and the window is emptied. Computed from the
    cumulative sums C since the last alarm: Σ_{t=j..k} ℓ_t = C_k − C_{j−1}, so the GLR is
    C_k − min of the last W sums (O(W·M) per step, no re-summation).

    Parameters
    ----------
    state : WindowState
    loglik : array (N, M)
    h : float or array (N,)
    statistic : {"glr", "sum"}

    Returns
    -------
    state : WindowState
    alarm : array (N,) of bool
    """
    h = _positive("h", h)
    if statistic not in ("glr", "sum"):
        raise DcgameError(f"statistic: expected 'glr' or 'sum', got {statistic!r}")
    N, W, M = state.ring.shape
    rows = np.arange(N)
    cum = state.cum + log_likelihood_ratios(loglik, state.decision)
    if statistic == "glr":
        stat = cum - np.min(state.ring, axis=1)
    else:  # the oldest sum C_{k−W}, or 0 (the alarm's) while fewer than W steps are in the window
        oldest = state.ring[:, state.position]
        stat = cum - np.where(np.isfinite(oldest), oldest, 0.0)
    stat[rows, state.decision] = -np.inf
    alarm, decision, _ = _alarm(state.decision, stat, h)
    ring = state.ring.copy()
    ring[:, state.position] = cum
    stat[alarm] = -np.inf
    cum[alarm] = 0.0
    ring[alarm] = np.inf
    ring[alarm, state.position] = 0.0  # the alarm's C = 0 becomes the newest entry
    return WindowState(decision, stat, cum, ring, (state.position + 1) % W), alarm


def normalised_innovations(whitener: np.ndarray, innovation: np.ndarray) -> np.ndarray:
    """e^(i) = L_i⁻¹ r^(i): whiteners (M, p, p) (:class:`~dcgame.detector.GaussianLikelihood`)
    and innovations (N, M, p) → (N, M, p)."""
    return (whitener @ innovation[..., None])[..., 0]


def _squared_norm(e: np.ndarray) -> np.ndarray:
    """Σ_a e_a² over the last axis, summed in index order (as the compiled form sums)."""
    total = np.zeros(e.shape[:-1])
    for a in range(e.shape[-1]):
        total = total + e[..., a] * e[..., a]
    return total


def _window_init(
    initial_modes: Any, n_modes: int, window: int, tail: tuple[int, ...]
) -> InnovationWindowState:
    if isinstance(window, bool) or int(window) != window or window < 1:
        raise DcgameError(f"window: expected a positive integer, got {window}")
    decision = _initial(initial_modes, n_modes)
    N = decision.size
    return InnovationWindowState(
        decision, np.zeros((N, n_modes)), np.zeros((N, int(window), n_modes, *tail)),
        np.zeros(N, dtype=np.int64), 0,
    )  # fmt: skip


def chi2_window_init(initial_modes: Any, n_modes: int, window: int) -> InnovationWindowState:
    """Windowed χ² state before step 0: d = θ_0, an empty window of ``window`` steps."""
    return _window_init(initial_modes, n_modes, window, ())


def bias_glr_init(initial_modes: Any, n_modes: int, window: int, n_outputs: int) -> InnovationWindowState:
    """Bias-GLR state before step 0: d = θ_0, an empty window of ``window`` innovations of size p."""
    return _window_init(initial_modes, n_modes, window, (int(n_outputs),))


def _consistent_alarm(
    state: InnovationWindowState, stat: np.ndarray, h: np.ndarray, ready: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Alarm where ``ready`` and the decided mode's statistic reaches h; the new decision is the
    alternative with the smallest statistic (ties to the lowest index)."""
    rows = np.arange(stat.shape[0])
    alarm = ready & (stat[rows, state.decision] >= h)
    masked = stat.copy()
    masked[rows, state.decision] = np.inf
    return alarm, np.where(alarm, np.argmin(masked, axis=1), state.decision)


def chi2_window_step(
    state: InnovationWindowState, white: np.ndarray, h: Any
) -> tuple[InnovationWindowState, np.ndarray]:
    """One step of the windowed χ² test on normalised innovations (see the module docstring).

    χ²_k(i) = Σ_{w} ring[w, i] over the W slots (empty slots hold 0); alarm when the window is
    full and χ²_k(d) ≥ h; then d_k = argmin_{i≠d} χ²_k(i) and the window is emptied.

    Parameters
    ----------
    state : InnovationWindowState
    white : array (N, M, p)
        e^(i)_k (:func:`normalised_innovations`).
    h : float or array (N,)
        The threshold: for false alarms at rate α per full window under the decided mode,
        h = the (1 − α) quantile of χ²(pW).

    Returns
    -------
    state : InnovationWindowState
    alarm : array (N,) of bool
    """
    h = _positive("h", h)
    N, W, M = state.ring.shape
    ring = state.ring.copy()
    ring[:, state.position] = _squared_norm(white)
    count = np.minimum(state.count + 1, W)
    stat = np.zeros((N, M))
    for w in range(W):
        stat = stat + ring[:, w]
    alarm, decision = _consistent_alarm(state, stat, h, count == W)
    stat[alarm] = 0.0
    ring[alarm] = 0.0
    count = np.where(alarm, 0, count)
    return InnovationWindowState(decision, stat, ring, count, (state.position + 1) % W), alarm


def bias_glr_step(
    state: InnovationWindowState, white: np.ndarray, h: Any
) -> tuple[InnovationWindowState, np.ndarray]:
    """One step of the window-limited GLR for a bias of unknown magnitude (Willsky & Jones 1976).

    2 log GLR_k(i) = max over the c = min(W, steps since the last alarm) onsets j of
    ‖Σ_{t=j..k} e^(i)_t‖² / (k − j + 1), the sums built from the newest entry back; alarm when
    GLR_k(d) ≥ h (from the first step of a window); then d_k = argmin_{i≠d} and the window is
    emptied. The maximising ν̂ = Σ_{t=j..k} e_t / (k − j + 1) is the bias estimate.

    Parameters
    ----------
    state : InnovationWindowState
    white : array (N, M, p)
    h : float or array (N,)
        Threshold on 2 log GLR (each onset's term is χ²(p) under the decided mode).

    Returns
    -------
    state : InnovationWindowState
    alarm : array (N,) of bool
    """
    h = _positive("h", h)
    N, W, M, p = state.ring.shape
    ring = state.ring.copy()
    ring[:, state.position] = white
    count = np.minimum(state.count + 1, W)
    stat = np.full((N, M), -np.inf)
    total = np.zeros((N, M, p))
    for back in range(W):
        total = total + ring[:, (state.position - back) % W]
        value = _squared_norm(total) / (back + 1)
        stat = np.where((back < count)[:, None] & (value > stat), value, stat)
    alarm, decision = _consistent_alarm(state, stat, h, count >= 1)
    stat[alarm] = 0.0
    ring[alarm] = 0.0
    count = np.where(alarm, 0, count)
    return InnovationWindowState(decision, stat, ring, count, (state.position + 1) % W), alarm


def decision_belief(decision: np.ndarray, n_modes: int, floor: float) -> np.ndarray:
    """The belief a decision rule hands the belief-LQR: one-hot at d, floored at ε.

    The floor is applied exactly as the tempered Bayes detector applies it (docs/protocol.md): clip at
    ε, renormalise, so a decided mode gives the controller the same belief as a saturated Bayes
    posterior, 1/(1 + (M−1)ε) on d and ε/(1 + (M−1)ε) elsewhere.

    Parameters
    ----------
    decision : array (...,) of int
    n_modes : int
    floor : float
        ε ∈ [0, 1/M).

    Returns
    -------
    array (..., M)
    """
    if not 0.0 <= floor < 1.0 / n_modes:
        raise DcgameError(f"floor: expected a value in [0, 1/M) = [0, {1.0 / n_modes:.4g}), got {floor}")
    decision = np.asarray(decision, dtype=np.int64)
    belief = np.full((*decision.shape, n_modes), float(floor))
    np.put_along_axis(belief, decision[..., None], 1.0, axis=-1)
    return belief / belief.sum(axis=-1, keepdims=True)


def run_rule(
    step: Callable[..., tuple[Any, np.ndarray]], state: Any, loglik: np.ndarray, **params: Any
) -> RuleTrace:
    """Apply ``step(state, loglik[:, k], **params)`` for k = 0..T−1.

    Parameters
    ----------
    step : callable
        One of :func:`cusum_step`, :func:`shiryaev_step`, :func:`window_glr_step`.
    state : named tuple
        From the matching ``*_init``.
    loglik : array (N, T, M)

    Returns
    -------
    RuleTrace
    """
    loglik = np.asarray(loglik, dtype=float)
    if loglik.ndim != 3 or loglik.shape[0] != state.decision.shape[0]:
        raise DcgameError(f"loglik: expected shape (N={state.decision.shape[0]}, T, M), got {loglik.shape}")
    N, T, M = loglik.shape
    decision = np.empty((N, T), dtype=np.int64)
    stat = np.empty((N, T, M))
    alarm = np.empty((N, T), dtype=bool)
    for k in range(T):
        state, alarm[:, k] = step(state, loglik[:, k], **params)
        decision[:, k] = state.decision
        stat[:, k] = state.stat
    return RuleTrace(decision, stat, alarm)
