"""The remedies study's figure: the cost–delay Pareto front per r_s, and the probing energy paid.

Drawn from ``remedies_summary`` only (no statistic computed here except which points are
non-dominated). matplotlib is imported inside the functions (Agg backend).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ..plotting import FONT_PT, _pyplot, _rc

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


def figure_remedies(
    summary: pd.DataFrame, *, schedule: str | None = None, bounds: Sequence[str] = ()
) -> Figure:
    """The cost–delay plane per r_s and the probing energy per remedy.

    One panel per r_s: each remedy's median relative state cost (%) against its median aggregated
    detection delay, with the 95 % bootstrap intervals as error bars, and the Pareto front of
    those medians as a line. The last panel: each probing remedy's median probing energy Σ‖δ_k‖²
    against r_s (log scale; remedies that never probe are left out).

    Parameters
    ----------
    summary : DataFrame
        ``remedies_summary``.
    schedule : str, optional
        The schedule drawn (default: the first one with a finite delay, i.e. with switches).
    bounds : sequence of str
        Remedies that are bounds, not candidates (the MJLS oracle): drawn hollow, left out of the
        Pareto front and of the axis limits; one beyond the right edge is marked there with its
        delay.
    """
    plt = _pyplot()
    summary = summary.assign(params=summary["params"].fillna("").astype(str))  # "" when read back from CSV
    if schedule is None:
        with_delay = summary[np.isfinite(summary["delay_median"].to_numpy(dtype=float))]
        schedule = (with_delay if not with_delay.empty else summary)["schedule"].iloc[0]
    rows = summary[summary["schedule"] == schedule]
    r_values = list(dict.fromkeys(rows["r_s"]))
    keys = list(dict.fromkeys(zip(rows["remedy"], rows["params"])))
    style = {k: {"color": _COLOURS[i % len(_COLOURS)], "marker": _MARKERS[i % len(_MARKERS)]}
             for i, k in enumerate(keys)}  # fmt: skip
    n_panels = len(r_values) + 1
    cols = min(4, n_panels)
    grid_rows = math.ceil(n_panels / cols)
    with plt.rc_context(_rc()):
        fig, axes = plt.subplots(grid_rows, cols, figsize=(7.0, 1.9 * grid_rows + 0.9), squeeze=False)
        flat = axes.ravel()
        for ax, r_s in zip(flat, r_values):
            at = rows[rows["r_s"] == r_s]
            bound = at["remedy"].isin(list(bounds)).to_numpy()
            x_lo = np.nanmin(at["delay_ci_low"].to_numpy(dtype=float)[~bound], initial=np.inf)
            x_hi = np.nanmax(at["delay_ci_high"].to_numpy(dtype=float)[~bound], initial=-np.inf)
            pad = max(1.0, 0.15 * (x_hi - x_lo)) if np.isfinite(x_hi - x_lo) else 1.0
            for is_bound, (_, row) in zip(bound, at.iterrows()):
                x, y = row["delay_median"], row["state_cost_median"]
                if not (np.isfinite(x) and np.isfinite(y)):
                    continue
                st = style[row["remedy"], row["params"]]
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
            if np.isfinite(x_hi):
                ax.set_xlim(x_lo - pad, x_hi + 1.5 * pad)
            at = at[~bound]
            front = pareto_front(at["delay_median"].to_numpy(), at["state_cost_median"].to_numpy())
            if front.size:
                ax.step(at["delay_median"].to_numpy()[front], at["state_cost_median"].to_numpy()[front],
                        where="post", color="#555555", lw=0.7, ls="--", zorder=0)  # fmt: skip
            ax.set_title(f"r_s = {r_s:g}", pad=2)
            ax.grid(alpha=0.3, lw=0.4)
        for ax in axes[:, 0]:
            ax.set_ylabel("state cost (% of baseline)")
        for ax in axes[-1, :]:
            ax.set_xlabel("median delay (steps)")
        probe_ax = flat[len(r_values)]
        probing = False
        for key in keys:
            sel = rows[(rows["remedy"] == key[0]) & (rows["params"] == key[1])]
            energy = sel["probe_energy_median"].to_numpy(dtype=float)
            if not np.any(energy > 0):
                continue
            probing = True
            probe_ax.plot(sel["r_s"], np.where(energy > 0, energy, np.nan), lw=0.9, ms=3, **style[key])
        probe_ax.set_xscale("log", base=2)
        if probing:
            probe_ax.set_yscale("log")
        probe_ax.set_title("probing energy Σ‖δ‖²", pad=2)
        probe_ax.set_xlabel("r_s")
        probe_ax.grid(alpha=0.3, lw=0.4)
        for ax in flat[n_panels:]:
            ax.set_visible(False)
        handles = [plt.Line2D([], [], linestyle="none", ms=4, **style[k]) for k in keys]
        labels = [_label(*k) for k in keys]
        ncol = min(4, len(keys))
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=FONT_PT - 1.5, frameon=False,
                   bbox_to_anchor=(0.5, 0.0), columnspacing=1.0, handletextpad=0.3)  # fmt: skip
        fig.suptitle(f"Remedies on {schedule}: cost vs detection delay (95 % bootstrap intervals)",
                     fontsize=FONT_PT)  # fmt: skip
        legend_rows = math.ceil(len(keys) / ncol)
        fig.tight_layout(rect=(0, 0.028 * legend_rows + 0.015, 1, 0.97), h_pad=0.6, w_pad=0.4)
    return fig
