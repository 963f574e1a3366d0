"""Compiled lane forms of the decision rules (CUSUM, Shiryaev–Roberts, window GLR, oracle).

Plain functions pasted by :mod:`dcgame.engine.compose` into the generated kernel (``LANES``, ``np``
and the lane helpers exist there). Each hook computes log 𝓛_k(i) exactly as the tempered Bayes
rule does (:func:`dcgame.components.detectors.gaussian_loglik_lanes`), then advances the same
recursion as its numpy reference in :mod:`dcgame.changedetection.statistics`, operation for
operation (so the two agree to rounding and decide identically), and writes the floored one-hot
belief of the decision (:func:`~dcgame.changedetection.statistics.decision_belief`).

Per-trajectory state (the driver gathers it into lanes):

- CUSUM, Shiryaev–Roberts: ``fs`` (M, L) the statistic; ``is_`` (2, L) decision d, alarm count.
- window GLR: ``fs`` (2M + W·M, L) = statistic, cumulative sums C, ring of the last W sums (slot
  w, mode i at row 2M + w·M + i); ``is_`` (3, L) = decision, ring position, alarm count.
- windowed χ²: ``fs`` (M + W·M, L) = statistic, ring of ‖e‖² (slot w, mode i at row M + w·M + i);
  ``is_`` (4, L) = decision, ring position, window count, alarm count.
- bias GLR: ``fs`` (M + W·M·p, L) = statistic, ring of e (slot w, mode i, output a at row
  M + (w·M + i)·p + a); ``is_`` as the χ² test's; workspace: the running sum (p,).
- oracle: none.
"""

# ruff: noqa: F821 - LANES and the lane helpers are bound in the generated kernel module

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "changedetection_onehot_lanes",
    "changedetection_alarm_lane",
    "changedetection_logaddexp0",
    "cusum_step_lanes",
    "shiryaev_step_lanes",
    "window_glr_step_lanes",
    "oracle_step_lanes",
    "chi2_window_step_lanes",
    "bias_glr_step_lanes",
    "changedetection_consistent_lane",
    "changedetection_whiten_lane",
    "bias_glr_workspace",
    "bias_glr_lane_stat",
    "changedetection_workspace",
]

# Row of the decision and of the alarm count in ``is_`` (CUSUM, Shiryaev–Roberts).
DECISION, ALARMS = 0, 1


def changedetection_onehot_lanes(belief, q, d, floor):
    """belief[:, q] = the one-hot belief at d floored at ε, renormalised as decision_belief does."""
    M = belief.shape[0]
    total = 0.0
    for i in range(M):
        total += 1.0 if i == d else floor
    for i in range(M):
        belief[i, q] = (1.0 if i == d else floor) / total


def changedetection_alarm_lane(fs, q, d, M):
    """(best alternative, its statistic) of lane q over the rows 0..M−1 of fs, the decided mode
    excluded; ties go to the lowest mode index (numpy's argmax)."""
    best = 0 if d != 0 else 1
    value = -np.inf
    first = True
    for i in range(M):
        if i == d:
            continue
        v = fs[i, q]
        if first or v > value:
            best = i
            value = v
            first = False
    return best, value


def changedetection_logaddexp0(s):
    """log(1 + e^s) = numpy's logaddexp(0, s), by the same branches (−inf gives 0)."""
    if s == 0.0:
        return math.log(2.0)
    tmp = 0.0 - s
    if tmp > 0.0:
        return math.log1p(math.exp(-tmp))
    if tmp <= 0.0:
        return s + math.log1p(math.exp(tmp))
    return tmp


def changedetection_workspace(const):
    """No scratch: the rules work lane by lane on their state rows."""
    return (np.empty(1),)


def cusum_step_lanes(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Page's CUSUM against the decided mode with reset (statistics.cusum_step), one lane at a time."""
    whitener, log_norm, h, floor = const
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    M = loglik.shape[0]
    Lq = loglik.shape[1]
    for q in range(Lq):
        d = is_[0, q]
        ld = loglik[d, q]
        for i in range(M):
            if i == d:
                fs[i, q] = 0.0
            else:
                v = fs[i, q] + (loglik[i, q] - ld)
                fs[i, q] = 0.0 if v < 0.0 else v
        best, value = changedetection_alarm_lane(fs, q, d, M)
        if value >= h:
            d = best
            is_[0, q] = d
            is_[1, q] += 1
            for i in range(M):
                fs[i, q] = 0.0
        changedetection_onehot_lanes(belief, q, d, floor)


def shiryaev_step_lanes(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Shiryaev–Roberts / Bayesian Shiryaev in log space (statistics.shiryaev_step), per lane;
    ``log_keep`` = log(1 − ρ)."""
    whitener, log_norm, h, floor, log_keep = const
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    M = loglik.shape[0]
    Lq = loglik.shape[1]
    for q in range(Lq):
        d = is_[0, q]
        ld = loglik[d, q]
        for i in range(M):
            if i == d:
                fs[i, q] = -np.inf
            else:
                fs[i, q] = ((loglik[i, q] - ld) - log_keep) + changedetection_logaddexp0(fs[i, q])
        best, value = changedetection_alarm_lane(fs, q, d, M)
        if value >= h:
            d = best
            is_[0, q] = d
            is_[1, q] += 1
            for i in range(M):
                fs[i, q] = -np.inf
        changedetection_onehot_lanes(belief, q, d, floor)


def window_glr_step_lanes(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Window-limited GLR (or sliding-window LR, ``use_sum``) from cumulative sums and a ring of
    the last W of them (statistics.window_glr_step), per lane."""
    whitener, log_norm, h, floor, W, use_sum = const
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    M = loglik.shape[0]
    Lq = loglik.shape[1]
    for q in range(Lq):
        d = is_[0, q]
        pos = is_[1, q]
        ld = loglik[d, q]
        for i in range(M):
            c = fs[M + i, q] + (loglik[i, q] - ld)
            if use_sum:
                oldest = fs[2 * M + pos * M + i, q]
                s = c - (oldest if math.isfinite(oldest) else 0.0)
            else:
                low = np.inf
                for w in range(W):
                    low = min(low, fs[2 * M + w * M + i, q])
                s = c - low
            fs[i, q] = -np.inf if i == d else s
            fs[M + i, q] = c
            fs[2 * M + pos * M + i, q] = c
        best, value = changedetection_alarm_lane(fs, q, d, M)
        if value >= h:
            d = best
            is_[0, q] = d
            is_[2, q] += 1
            for i in range(M):
                fs[i, q] = -np.inf
                fs[M + i, q] = 0.0
                for w in range(W):
                    fs[2 * M + w * M + i, q] = np.inf
                fs[2 * M + pos * M + i, q] = 0.0
        is_[1, q] = (pos + 1) % W
        changedetection_onehot_lanes(belief, q, d, floor)


def oracle_step_lanes(k, r, mode, belief, loglik, const, fs, is_, ws):
    """The true mode θ_k as a floored one-hot belief (log 𝓛_k still computed, for the traces)."""
    whitener, log_norm, floor = const
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    for q in range(loglik.shape[1]):
        changedetection_onehot_lanes(belief, q, mode[q], floor)


def changedetection_consistent_lane(fs, q, d, M):
    """The alternative with the smallest statistic in rows 0..M−1 of lane q (ties: lowest index),
    as numpy's argmin over the statistics with d masked by +inf."""
    best = 0 if d != 0 else 1
    value = np.inf
    first = True
    for i in range(M):
        if i == d:
            continue
        v = fs[i, q]
        if first or v < value:
            best = i
            value = v
            first = False
    return best


def changedetection_whiten_lane(r, whitener, i, a, q):
    """e^(i)_a of lane q: row a of L_i⁻¹ times r^(i)."""
    sv = 0.0
    for j in range(whitener.shape[2]):
        sv += whitener[i, a, j] * r[i, j, q]
    return sv


def bias_glr_workspace(const):
    """The running sum Σ e_t over the window, one entry per output (p,)."""
    return (np.empty(const[0].shape[1]),)


def chi2_window_step_lanes(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Windowed χ² test on normalised innovations (statistics.chi2_window_step), per lane."""
    whitener, log_norm, h, floor, W = const
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    M = loglik.shape[0]
    p = whitener.shape[1]
    Lq = loglik.shape[1]
    for q in range(Lq):
        d = is_[0, q]
        pos = is_[1, q]
        c = is_[2, q] + 1
        if c > W:
            c = W
        for i in range(M):
            sq = 0.0
            for a in range(p):
                e = changedetection_whiten_lane(r, whitener, i, a, q)
                sq = sq + e * e
            fs[M + pos * M + i, q] = sq
            total = 0.0
            for w in range(W):
                total = total + fs[M + w * M + i, q]
            fs[i, q] = total
        if c == W and fs[d, q] >= h:
            d = changedetection_consistent_lane(fs, q, d, M)
            is_[0, q] = d
            is_[3, q] += 1
            c = 0
            for row in range(M + W * M):
                fs[row, q] = 0.0
        is_[1, q] = (pos + 1) % W
        is_[2, q] = c
        changedetection_onehot_lanes(belief, q, d, floor)


def bias_glr_lane_stat(fs, total, q, i, pos, c, W, M, p):
    """2 log GLR of mode i's filter in lane q: the largest ‖Σ_{t=j..k} e_t‖²/(k − j + 1) over
    the c newest entries, summed from the newest back (slot = (pos − back) mod W)."""
    for a in range(p):
        total[a] = 0.0
    best = -np.inf
    slot = pos
    for back in range(c):
        row = M + (slot * M + i) * p
        sq = 0.0
        for a in range(p):
            total[a] = total[a] + fs[row + a, q]
            sq = sq + total[a] * total[a]
        value = sq / (back + 1)
        if value > best:
            best = value
        slot = slot - 1 if slot > 0 else W - 1
    return best


def bias_glr_step_lanes(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Window-limited GLR for a bias of unknown magnitude (statistics.bias_glr_step), per lane.

    Only the decided mode's statistic decides an alarm, so it alone is computed every step; the
    alternatives' (which choose the new mode) are computed at an alarm, from the same window. Rows
    0..M−1 of ``fs`` other than d_k are therefore not kept up to date between alarms (the numpy
    reference keeps them all); decisions and alarms are the same."""
    whitener, log_norm, h, floor, W = const
    (total,) = ws
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    M = loglik.shape[0]
    p = whitener.shape[1]
    Lq = loglik.shape[1]
    for q in range(Lq):
        d = is_[0, q]
        pos = is_[1, q]
        c = is_[2, q] + 1
        if c > W:
            c = W
        for i in range(M):
            for a in range(p):
                fs[M + (pos * M + i) * p + a, q] = changedetection_whiten_lane(r, whitener, i, a, q)
        fs[d, q] = bias_glr_lane_stat(fs, total, q, d, pos, c, W, M, p)
        if fs[d, q] >= h:
            for i in range(M):
                if i != d:
                    fs[i, q] = bias_glr_lane_stat(fs, total, q, i, pos, c, W, M, p)
            d = changedetection_consistent_lane(fs, q, d, M)
            is_[0, q] = d
            is_[3, q] += 1
            c = 0
            for row in range(M + W * M * p):
                fs[row, q] = 0.0
        is_[1, q] = (pos + 1) % W
        is_[2, q] = c
        changedetection_onehot_lanes(belief, q, d, floor)
