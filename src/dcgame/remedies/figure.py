"""The remedies study's figure: the cost–delay Pareto front per r_s, and the probing energy paid.

Drawn from ``remedies_summary`` only (no statistic computed here except which points are
non-dominated). A remedy that leaves most switches undetected is marked, never drawn as a fast
one; a panel without any delay says why inside it (:data:`dcgame.plotting.UNDETECTED_LEVEL`).
matplotlib is imported inside the functions (Agg backend).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ..plotting import (
    FONT_PT,
    UNDETECTED_LEVEL,
    _log_r_s_axis,
    _no_detection,
    _outcome_counts,
    _pyplot,
    _rc,
    undetected_share,
)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = ["pareto_front", "figure_remedies"]

_COLOURS = ("#000000", "#1f77b4", "#aec7e8", "#ff7f0e", "#ffbb78", "#2ca02c", "#98df8a", "#d62728",
            "#ff9896", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")  # fmt: skip
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")


def pareto_front(delay: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points (lower delay and lower cost are better), by delay.

    A point is dominated when another is no worse in both and better in one; NaN points never
    belong to the front.
    """
    delay, cost = np.asarray(delay, dtype=float), np.asarray(cost, dtype=float)
    ok = np.flatnonzero(np.isfinite(delay) & np.isfinite(cost))
    front = []
    for i in ok:
        worse = (
            (delay[ok] <= delay[i]) & (cost[ok] <= cost[i]) & ((delay[ok] < delay[i]) | (cost[ok] < cost[i]))
        )
        if not worse.any():
            front.append(i)
    return np.array(sorted(front, key=lambda i: (delay[i], cost[i])), dtype=np.int64)


_SHORT = {
    "sigma": "σ",
    "sigma_max": "σ_max",
    "delta_max": "δ_max",
    "weight": "λ",
    "window": "W",
    "scale": "ℓ₀",
}
_HIDDEN = ("transition", "use", "trigger", "method")  # named by the remedy's label already


def _label(remedy: str, params: str) -> str:
    """A legend label: the remedy's name and its numeric parameters in the paper's symbols."""
    shown = []
    for item in str(params).split(", ") if params else []:
        key, _, value = item.partition("=")
        if key not in _HIDDEN:
            shown.append(f"{_SHORT.get(key, key)}={value}")
    return f"{remedy} ({', '.join(shown)})" if shown else str(remedy)


def _default_schedule(summary: pd.DataFrame) -> str:
    """The first schedule with a switch and a finite delay, else with a switch, else the first."""
    schedules = list(dict.fromkeys(summary["schedule"]))
    switches = summary.groupby("schedule", sort=False)["switches"].sum() if "switches" in summary else None
    finite = summary.groupby("schedule", sort=False)["delay_median"].apply(
        lambda v: bool(np.isfinite(v.to_numpy(dtype=float)).any()))
    with_switch = [s for s in schedules if switches is None or switches.get(s, 0) > 0]
    for candidates in ([s for s in with_switch if finite.get(s, False)], with_switch, schedules):
        if candidates:
            return candidates[0]
    raise ValueError("remedies summary: no rows")


def figure_remedies(
    summary: pd.DataFrame, *, schedule: str | None = None, bounds: Sequence[str] = ()
) -> Figure:
    """The cost–delay plane per r_s and the probing energy per remedy.

    One panel per r_s: each remedy's median relative state cost (%) against its median aggregated
    detection delay (over the runs whose every switch was detected), with the 95 % bootstrap
    intervals as error bars, and the Pareto front of those medians as a line. A remedy whose
    undetected share of switches (missed + pre-held) is above
    :data:`~dcgame.plotting.UNDETECTED_LEVEL` carries a ✗ over its marker (on the panel's right
    edge when it has no delay); a panel in which no remedy has a delay says so inside it, and so
    does one of a schedule without switches. The last panel: each probing remedy's median
    probing energy Σ‖δ_k‖² against r_s (log scale; remedies that never probe are left out).

    Parameters
    ----------
    summary : DataFrame
        ``remedies_summary``.
    schedule : str, optional
        The schedule drawn (default: the first one with switches and a finite delay, else the
        first with switches).
    bounds : sequence of str
        Remedies that are bounds, not candidates (the MJLS oracle): drawn hollow, left out of the
        Pareto front and of the axis limits; one beyond the right edge is marked there with its
        delay.
    """
    plt = _pyplot()
    summary = summary.assign(params=summary["params"].fillna("").astype(str))  # "" when read back from CSV
    if schedule is None:
        schedule = _default_schedule(summary)
    rows = summary[summary["schedule"] == schedule]
    if rows.empty:
        known = ", ".join(map(str, dict.fromkeys(summary["schedule"])))
        raise ValueError(f"remedies summary: no rows for schedule {schedule!r}; known: {known}")
    r_values = list(dict.fromkeys(rows["r_s"]))
    keys = list(dict.fromkeys(zip(rows["remedy"], rows["params"])))
    style = {k: {"color": _COLOURS[i % len(_COLOURS)], "marker": _MARKERS[i % len(_MARKERS)]}
             for i, k in enumerate(keys)}  # fmt: skip
    n_panels = len(r_values) + 1
    cols = min(4, n_panels)
    grid_rows = math.ceil(n_panels / cols)
    level = f"{100 * UNDETECTED_LEVEL:.0f}%"
    any_undetected = False
    with plt.rc_context(_rc()):
        fig, axes = plt.subplots(grid_rows, cols, figsize=(7.0, 1.9 * grid_rows + 0.9), squeeze=False)
        flat = axes.ravel()
        for i, (ax, r_s) in enumerate(zip(flat, r_values)):
            at = rows[rows["r_s"] == r_s]
            bound = at["remedy"].isin(list(bounds)).to_numpy()
            ax.set_title(f"r_s = {r_s:g}", pad=2)
            ax.grid(alpha=0.3, lw=0.4)
            ax.set_xlabel("aggregated delay [steps]")
            if i % cols == 0:
                ax.set_ylabel("state cost [% of baseline]")
            delay = at["delay_median"].to_numpy(dtype=float)
            if "switches" in at and not (at["switches"].to_numpy(dtype=float) > 0).any():
                _no_detection(ax, what="no switch\n(fixed schedule)")
                ax.set_xticks([])
                ax.set_xlabel("")  # no delay axis
                continue
            if not np.isfinite(delay[~bound]).any():
                detected, missed, preheld = _outcome_counts(at[~bound])
                what = ("no switch detected\nby any remedy" if detected == 0
                        else "no remedy's run detects\nevery switch")  # fmt: skip
                _no_detection(ax, missed, preheld, what=what)
                ax.set_xticks([])
                ax.set_xlabel("")
                continue
            undetected = undetected_share(at) if "detected_share" in at or "missed_share" in at else None
            x_lo = np.nanmin(at["delay_ci_low"].to_numpy(dtype=float)[~bound], initial=np.inf)
            x_hi = np.nanmax(at["delay_ci_high"].to_numpy(dtype=float)[~bound], initial=-np.inf)
            pad = max(1.0, 0.15 * (x_hi - x_lo)) if np.isfinite(x_hi - x_lo) else 1.0
            for j, (is_bound, (_, row)) in enumerate(zip(bound, at.iterrows())):
                x, y = row["delay_median"], row["state_cost_median"]
                st = style[row["remedy"], row["params"]]
                blind = undetected is not None and undetected[j] > UNDETECTED_LEVEL
                if not np.isfinite(y):
                    continue
                if not np.isfinite(x):  # no run with every switch detected: on the right edge
                    if not is_bound:
                        any_undetected = True
                        ax.plot(1.0, y, marker=st["marker"], color=st["color"], ms=3.5, linestyle="none",
                                transform=ax.get_yaxis_transform(), clip_on=False, zorder=4)  # fmt: skip
                        ax.plot(1.0, y, marker="x", color="0.15", ms=5, mew=0.9, linestyle="none",
                                transform=ax.get_yaxis_transform(), clip_on=False, zorder=5)  # fmt: skip
                    continue
                if is_bound and np.isfinite(x_hi) and x > x_hi + pad:
                    ax.plot(x_hi + pad, y, marker=">", mfc="none", color=st["color"], ms=4, linestyle="none")
                    ax.annotate(f"{x:.0f}", (x_hi + pad, y), xytext=(-3, 4), textcoords="offset points",
                                ha="right", fontsize=FONT_PT - 2, color=st["color"])  # fmt: skip
                    continue
                xerr = [[x - row["delay_ci_low"]], [row["delay_ci_high"] - x]]
                yerr = [[y - row["state_cost_ci_low"]], [row["state_cost_ci_high"] - y]]
                hollow = {"mfc": "none"} if is_bound else {}
                ax.errorbar(x, y, xerr=xerr, yerr=yerr, ms=3.5, lw=0.8, capsize=1.5, linestyle="none",
                            **st, **hollow)  # fmt: skip
                if blind:
                    any_undetected = True
                    ax.plot(x, y, marker="x", color="0.15", ms=5, mew=0.9, linestyle="none", zorder=5)
            if np.isfinite(x_hi):
                ax.set_xlim(x_lo - pad, x_hi + 1.5 * pad)
            cand = at[~bound]
            front = pareto_front(cand["delay_median"].to_numpy(), cand["state_cost_median"].to_numpy())
            if front.size:
                ax.step(cand["delay_median"].to_numpy()[front], cand["state_cost_median"].to_numpy()[front],
                        where="post", color="#555555", lw=0.7, ls="--", zorder=0)  # fmt: skip
        probe_ax = flat[len(r_values)]
        probing = False
        for key in keys:
            sel = rows[(rows["remedy"] == key[0]) & (rows["params"] == key[1])]
            energy = sel["probe_energy_median"].to_numpy(dtype=float)
            if not np.any(energy > 0):
                continue
            probing = True
            probe_ax.plot(sel["r_s"], np.where(energy > 0, energy, np.nan), lw=0.9, ms=3, **style[key])
        _log_r_s_axis(probe_ax, np.asarray(r_values, dtype=float), "r_s")
        if probing:
            probe_ax.set_yscale("log")
        else:
            _no_detection(probe_ax, what="no remedy probes")
        probe_ax.set_title("probing energy", pad=2)
        probe_ax.set_ylabel(r"median $\Sigma_k\|\delta_k\|^2$")
        for ax in flat[n_panels:]:
            ax.set_visible(False)
        handles = [plt.Line2D([], [], linestyle="none", ms=4, **style[k]) for k in keys]
        labels = [_label(*k) for k in keys]
        if any_undetected:
            handles.append(plt.Line2D([], [], linestyle="none", marker="x", color="0.15", ms=5))
            labels.append(f"✗ > {level} of switches undetected (right edge: no delay)")
        ncol = min(4, len(labels))
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=FONT_PT - 1.5, frameon=False,
                   bbox_to_anchor=(0.5, 0.0), columnspacing=1.0, handletextpad=0.3)  # fmt: skip
        title = fig.suptitle(
            f"Remedies on {schedule}: state cost vs median aggregated delay\n"
            "(over the runs with every switch detected; 95 % bootstrap intervals)",
            fontsize=FONT_PT - 0.5,
        )
        fig.canvas.draw()  # the legend's and the title's heights, to keep the panels clear of them
        renderer = fig.canvas.get_renderer()
        bottom = fig.legends[0].get_window_extent(renderer).height / fig.bbox.height + 0.01
        top = 1.0 - title.get_window_extent(renderer).height / fig.bbox.height - 0.02
        fig.tight_layout(rect=(0, bottom, 1, top), h_pad=0.6, w_pad=0.4)
    return fig
