"""The paper's figures (Section IV, Figs. 2 and 3) from the tidy tables; no metrics computed here.

matplotlib is imported inside the functions (Agg backend), so ``import dcgame`` stays light.
Sizes are for a two-column paper: the two-panel figures are 7 in wide (3.5 in per panel) with
8 pt text, readable when scaled to column width.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .io import atomic_write_with

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "figure_part1",
    "figure_part2",
    "figure_detectors",
    "figure_trajectory",
    "save_figure",
    "scenario_style",
    "FIGURE_WIDTH_IN",
]

FIGURE_WIDTH_IN = 7.0
FIGURE_HEIGHT_IN = 2.7
FONT_PT = 8.0
REFERENCE_H = 200

_BETA_COLOURS = ("#1f4e9c", "#2a9d8f", "#e9a03b", "#c0392b")  # β = 1, 4, 6, 8 (ordered by β)
_OTHER_H_COLOURS = ("#7b4f9d", "#8c8c8c", "#b5651d")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X")
_USER_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _rc() -> dict[str, Any]:
    return {
        "font.size": FONT_PT,
        "axes.titlesize": FONT_PT,
        "axes.labelsize": FONT_PT,
        "xtick.labelsize": FONT_PT - 0.5,
        "ytick.labelsize": FONT_PT - 0.5,
        "legend.fontsize": FONT_PT - 1,
        "lines.linewidth": 1.2,
        "lines.markersize": 3.5,
        "axes.linewidth": 0.6,
        "pdf.fonttype": 42,
        "savefig.dpi": 200,
    }


def _parse(name: str) -> tuple[int | None, float | None]:
    """(H, β) from a scenario name such as ``H200_beta4`` or ``fixed_beta1``."""
    match = re.fullmatch(r"(?:H(\d+)|fixed)_beta([0-9.eE+-]+)", name)
    if not match:
        return None, None
    return (int(match.group(1)) if match.group(1) else None), float(match.group(2))


def _label(name: str) -> str:
    H, beta = _parse(name)
    if beta is None:
        return name
    if H is None:
        return f"fixed, β={beta:g}"
    return f"H={H}, β={beta:g}"


def scenario_style(names: list[str]) -> dict[str, dict[str, Any]]:
    """Line style per scenario: fixed mode black; H=200 coloured by β; other H purple/grey, dashed."""
    styles: dict[str, dict[str, Any]] = {}
    betas = sorted({b for n in names for H, b in [_parse(n)] if H == REFERENCE_H and b is not None})
    others = [n for n in names if _parse(n)[0] not in (None, REFERENCE_H)]
    for i, name in enumerate(names):
        H, beta = _parse(name)
        style: dict[str, Any] = {"label": _label(name), "marker": _MARKERS[i % len(_MARKERS)]}
        if H is None and beta is not None:
            style |= {"color": "black", "linestyle": "-", "zorder": 4}
        elif H == REFERENCE_H:
            style |= {"color": _BETA_COLOURS[betas.index(beta) % len(_BETA_COLOURS)], "linestyle": "-"}
        elif name in others:
            style |= {"color": _OTHER_H_COLOURS[others.index(name) % len(_OTHER_H_COLOURS)],
                      "linestyle": (0, (4, 1.5))}  # fmt: skip
        else:  # a user's own scenario names: distinct colours in order
            unnamed = [n for n in names if _parse(n)[1] is None]
            style |= {"color": _USER_COLOURS[unnamed.index(name) % len(_USER_COLOURS)], "linestyle": "-"}
        styles[name] = style
    return styles


def _log_r_s_axis(
    ax: Axes, r_s: np.ndarray, label: str = r"control weight $r_s$  ($R = r_s I$, log scale)"
) -> None:
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    ax.set_xscale("log", base=2)
    ax.xaxis.set_major_locator(FixedLocator(np.sort(np.unique(r_s))))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xlabel(label)
    ax.grid(True, which="major", linewidth=0.4, alpha=0.35)


def _delay_label(name: str) -> str:
    beta = _parse(name)[1]
    return f"β={beta:g}" if _parse(name)[0] == REFERENCE_H else name


def _delay_tag(switching: list[str]) -> str:
    return f"H = {REFERENCE_H}" if any(_parse(n)[0] == REFERENCE_H for n in switching) else "switching"


# Up to this many scenarios the legend fits inside panel (a); more go in one row of columns
# below the panels, so that they never cover the curves or the next panel.
_LEGEND_INSIDE_MAX = 7


def _scenario_legend(fig: Figure, ax: Axes, n_entries: int, **kwargs: Any) -> None:
    if n_entries <= _LEGEND_INSIDE_MAX:
        ax.legend(frameon=False, ncol=2, **kwargs)
        return
    kwargs.pop("loc", None)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", frameon=False, ncol=min(4, n_entries), **kwargs)


def _panel_tag(ax: Axes, tag: str) -> None:
    ax.set_title(tag, loc="left", fontweight="bold", pad=3)


def _reference_switching(names: list[str], table: pd.DataFrame | None = None) -> list[str]:
    """The scenarios of the delay panel: the paper's H = 200 ones, else every switching one.

    Without paper-style names, a scenario counts as switching when ``table`` shows a finite
    delay or a failure for it (a fixed schedule has neither: its aggregated delay is 0).
    """
    paper = [n for n in names if _parse(n)[0] == REFERENCE_H]
    if paper or table is None:
        return paper
    delay = "delay_median" if "delay_median" in table else "aggregate_delay"
    switching = []
    for name in names:
        rows = table[table["scenario"] == name]
        values = rows[delay].to_numpy(dtype=float)
        has_delay = bool(np.any(values > 0) or np.any(np.isnan(values)))
        failed = "delay_failures" in rows and np.any(rows["delay_failures"].to_numpy() > 0)
        if _parse(name) != (None, None) and _parse(name)[0] is None:
            continue  # fixed_beta…: no switches
        if has_delay or failed:
            switching.append(name)
    return switching


def figure_part1(costs: pd.DataFrame, delays: pd.DataFrame) -> Figure:
    """Paper Fig. 2 from ``part1_costs`` and ``part1_delays``.

    (a) relative cost 𝒥(r_s) in % vs r_s (log axis), one line per scenario, the 100% baseline
    dashed; (b) aggregated detection delay vs r_s for H = 200, one line per β. An r_s at which
    some switch was never detected (aggregated delay NaN) is marked with × on the axis floor.
    """
    plt = _pyplot()
    names = list(dict.fromkeys(costs["scenario"]))
    styles = scenario_style(names)
    with plt.rc_context(_rc()):
        fig, (ax_a, ax_b) = plt.subplots(
            1, 2, figsize=(FIGURE_WIDTH_IN, FIGURE_HEIGHT_IN), layout="constrained"
        )
        for name in names:
            rows = costs[costs["scenario"] == name].sort_values("r_s")
            ax_a.plot(rows["r_s"], rows["relative_cost_pct"], **styles[name])
        ax_a.axhline(100.0, color="0.3", linestyle="--", linewidth=0.8, zorder=1)
        _log_r_s_axis(ax_a, costs["r_s"].to_numpy())
        ax_a.set_ylabel(r"relative cost $\mathcal{J}(r_s)$ [%]")
        _panel_tag(ax_a, "(a)")
        _scenario_legend(fig, ax_a, len(names), loc="best", handlelength=2.2, columnspacing=1.0)

        switching = _reference_switching(names, costs)
        failed_any = False
        for name in switching:
            rows = costs[costs["scenario"] == name].sort_values("r_s")
            style = dict(styles[name], label=_delay_label(name))
            ax_b.plot(rows["r_s"], rows["aggregate_delay"], **style)
            fails = rows[rows["aggregate_delay"].isna()]
            if len(fails):
                failed_any = True
                ax_b.plot(fails["r_s"], np.zeros(len(fails)), linestyle="none", marker="x", markersize=6,
                          color=style["color"], clip_on=False, zorder=5)  # fmt: skip
        if failed_any:
            ax_b.plot([], [], linestyle="none", marker="x", color="0.3", label="a switch undetected")
        _log_r_s_axis(ax_b, costs["r_s"].to_numpy())
        ax_b.set_ylim(bottom=0)
        ax_b.set_ylabel(r"aggregated delay $T^{\mathrm{agg}}_{\mathrm{det}}$ [steps]")
        n_switch = _switch_count(delays, switching)
        _panel_tag(
            ax_b, f"(b)  {_delay_tag(switching)}" + (f", sum over {n_switch} switches" if n_switch else "")
        )
        ax_b.legend(loc="best", frameon=False, ncol=2)
    return fig


def _switch_count(delays: pd.DataFrame, names: list[str]) -> int | None:
    if delays is None or not len(delays) or not names:
        return None
    rows = delays[delays["scenario"] == names[0]]
    counts = rows.groupby("r_s").size()
    return int(counts.iloc[0]) if len(counts) and counts.nunique() == 1 else None


def _median_ci(ax: Axes, rows: pd.DataFrame, value: str, color: str) -> None:
    """Bootstrap interval of a median as thin error bars, where the summary has one."""
    low, high = f"{value}_ci_low", f"{value}_ci_high"
    if low not in rows or high not in rows:
        return
    y = rows[value].to_numpy(dtype=float)
    err = np.vstack([y - rows[low].to_numpy(dtype=float), rows[high].to_numpy(dtype=float) - y])
    ok = np.all(np.isfinite(err), axis=0) & np.isfinite(y)
    if ok.any():
        ax.errorbar(rows["r_s"].to_numpy()[ok], y[ok], yerr=err[:, ok], fmt="none", ecolor=color,
                    elinewidth=0.8, capsize=1.8, capthick=0.8, zorder=3)  # fmt: skip


def figure_part2(summary: pd.DataFrame) -> Figure:
    """Paper Fig. 3 from ``part2_summary``: medians with interquartile bands across seeds.

    (a) median relative cost vs r_s (log axis) per scenario with the 25–75% band, the bootstrap
    95% interval of the median as error bars, and the 100% line dashed; (b) median aggregated
    detection delay (over seeds without a failed switch) per β for H = 200 with its band and
    interval; the number of seeds with a failed switch is written beside a point when it is not
    zero (× on the axis floor when every seed failed, so no median). If the summary has a
    ``reversal_share`` column, (c) the share of seeds whose fixed-mode cost ordering reverses,
    with its Wilson 95% interval.
    """
    plt = _pyplot()
    names = list(dict.fromkeys(summary["scenario"]))
    styles = scenario_style(names)
    n_seeds = int(summary["n_seeds"].max()) if len(summary) else 0
    has_share = "reversal_share" in summary and summary["reversal_share"].notna().any()
    n_panels = 3 if has_share else 2
    width = FIGURE_WIDTH_IN
    x_label = (
        r"$r_s$  ($R = r_s I$, log scale)" if has_share else r"control weight $r_s$  ($R = r_s I$, log scale)"
    )
    legend_pt = FONT_PT - (2.0 if has_share else 1.0)
    with plt.rc_context(_rc()):
        fig, axes = plt.subplots(1, n_panels, figsize=(width, FIGURE_HEIGHT_IN), layout="constrained")
        ax_a, ax_b = axes[0], axes[1]
        for name in names:
            rows = summary[summary["scenario"] == name].sort_values("r_s")
            style = styles[name]
            ax_a.fill_between(rows["r_s"], rows["cost_q25"], rows["cost_q75"], color=style["color"],
                              alpha=0.13, linewidth=0)  # fmt: skip
            ax_a.plot(rows["r_s"], rows["cost_median"], **style)
            _median_ci(ax_a, rows, "cost_median", style["color"])
        ax_a.axhline(100.0, color="0.3", linestyle="--", linewidth=0.8, zorder=1)
        _log_r_s_axis(ax_a, summary["r_s"].to_numpy(), x_label)
        ax_a.set_ylabel(r"relative cost $\mathcal{J}(r_s)$ [%]")
        _panel_tag(ax_a, f"(a)  {n_seeds} seeds")
        _scenario_legend(fig, ax_a, len(names), loc="upper left", handlelength=1.8, columnspacing=0.8,
                         fontsize=legend_pt)  # fmt: skip

        r_max = float(summary["r_s"].max()) if len(summary) else 0.0
        failures_shown = False
        switching = _reference_switching(names, summary)
        for name in switching:
            rows = summary[summary["scenario"] == name].sort_values("r_s")
            style = dict(styles[name], label=_delay_label(name))
            ax_b.fill_between(rows["r_s"], rows["delay_q25"], rows["delay_q75"], color=style["color"],
                              alpha=0.13, linewidth=0)  # fmt: skip
            ax_b.plot(rows["r_s"], rows["delay_median"], **style)
            _median_ci(ax_b, rows, "delay_median", style["color"])
            for _, row in rows[rows["delay_failures"] > 0].iterrows():
                failures_shown = True
                no_delay = not np.isfinite(row["delay_median"])  # every seed had a failed switch
                y = 0.0 if no_delay else row["delay_median"]
                if no_delay:
                    ax_b.plot([row["r_s"]], [0.0], linestyle="none", marker="x", markersize=6,
                              color=style["color"], clip_on=False, zorder=5)  # fmt: skip
                at_right = row["r_s"] >= r_max
                ax_b.annotate(
                    f"{int(row['delay_failures'])}✗",
                    (row["r_s"], y),
                    xytext=(-3 if at_right else 3, 3),
                    textcoords="offset points",
                    ha="right" if at_right else "left",
                    fontsize=FONT_PT - 1.5,
                    color=style["color"],
                )
        _log_r_s_axis(ax_b, summary["r_s"].to_numpy(), x_label)
        ax_b.set_ylim(bottom=0)
        ax_b.set_ylabel(r"aggregated delay $T^{\mathrm{agg}}_{\mathrm{det}}$ [steps]")
        if failures_shown:
            ax_b.plot([], [], linestyle="none", marker="x", color="0.3", label="n✗: seeds missing a switch")
        _panel_tag(ax_b, f"(b)  {_delay_tag(switching)}")
        ax_b.legend(loc="best", frameon=False, ncol=1 if failures_shown else 2, fontsize=legend_pt)

        if has_share:
            ax_c = axes[2]
            for name in names:
                rows = summary[(summary["scenario"] == name) & summary["reversal_share"].notna()]
                if not len(rows):
                    continue
                rows = rows.sort_values("r_s")
                style = styles[name]
                share = 100.0 * rows["reversal_share"].to_numpy(dtype=float)
                low = 100.0 * rows["reversal_share_ci_low"].to_numpy(dtype=float)
                high = 100.0 * rows["reversal_share_ci_high"].to_numpy(dtype=float)
                ax_c.errorbar(rows["r_s"], share, yerr=np.vstack([share - low, high - share]),
                              color=style["color"], marker=style["marker"], linestyle=style["linestyle"],
                              elinewidth=0.8, capsize=1.8, label=style["label"])  # fmt: skip
            _log_r_s_axis(ax_c, summary["r_s"].to_numpy(), x_label)
            ax_c.set_ylim(0, 100)
            ax_c.set_ylabel("seeds with reversed ordering [%]")
            _panel_tag(ax_c, "(c)  reversals, 95% CI")
    return fig


def figure_detectors(summary: pd.DataFrame, detectors: pd.DataFrame) -> Figure:
    """The figure of a study with ``[[detectors]]``: one curve per (scenario, detector).

    (a) median relative cost vs r_s with the 25–75% band; (b) the switch-pooled median delay vs
    r_s over the switching scenarios (detected switches; the missed share is marked where > 0);
    (c) the operating curve: switch-pooled median delay against false alarms per 1,000 steps,
    one point per listed detector (pooled over the part) with the delay quartiles and the 95%
    interval of the false-alarm rate as bars, hollow where mostly undetected; the points of one
    threshold grid (``curve``) joined in the order of h, other detectors of the same rule joined
    in the listed order.

    Parameters
    ----------
    summary : DataFrame
        The part's summary (``detector`` column, :data:`~dcgame.experiment.tables.SWITCH_COLUMNS`).
    detectors : DataFrame
        The part's ``detectors`` table (:func:`~dcgame.experiment.tables.detector_table`).
    """
    plt = _pyplot()
    names = list(dict.fromkeys(detectors["detector"]))
    colours = {d: _USER_COLOURS[i % len(_USER_COLOURS)] for i, d in enumerate(names)}
    scenarios = list(dict.fromkeys(summary["scenario"]))
    dashes = {s: ("-", "--", ":", "-.")[i % 4] for i, s in enumerate(scenarios)}
    markers = {d: _MARKERS[i % len(_MARKERS)] for i, d in enumerate(names)}
    x_label = r"$r_s$  ($R = r_s I$, log scale)"
    with plt.rc_context(_rc()):
        fig, (ax_a, ax_b, ax_c) = plt.subplots(1, 3, figsize=(FIGURE_WIDTH_IN, FIGURE_HEIGHT_IN),
                                               layout="constrained")  # fmt: skip
        for (scenario, detector), rows in summary.groupby(["scenario", "detector"], sort=False):
            rows = rows.sort_values("r_s")
            style = {"color": colours[detector], "linestyle": dashes[scenario], "marker": markers[detector]}
            ax_a.fill_between(rows["r_s"], rows["cost_q25"], rows["cost_q75"], color=style["color"],
                              alpha=0.08, linewidth=0)  # fmt: skip
            ax_a.plot(rows["r_s"], rows["cost_median"], **style, label=f"{scenario} · {detector}")
            if rows["switches"].sum() > 0:
                ax_b.plot(rows["r_s"], rows["switch_delay_median"], **style)
                for _, row in rows[rows["missed_share"] > 0].iterrows():
                    y = row["switch_delay_median"] if np.isfinite(row["switch_delay_median"]) else 0.0
                    ax_b.annotate(f"{100 * row['missed_share']:.0f}%✗", (row["r_s"], y), xytext=(3, 3),
                                  textcoords="offset points", fontsize=FONT_PT - 2,
                                  color=style["color"])  # fmt: skip
        ax_a.axhline(100.0, color="0.3", linestyle="--", linewidth=0.8, zorder=1)
        _log_r_s_axis(ax_a, summary["r_s"].to_numpy(), x_label)
        ax_a.set_ylabel(r"relative cost $\mathcal{J}(r_s)$ [%]")
        n_seeds = int(summary["n_seeds"].max()) if len(summary) else 0
        _panel_tag(ax_a, f"(a)  {n_seeds} seeds")
        _log_r_s_axis(ax_b, summary["r_s"].to_numpy(), x_label)
        ax_b.set_ylim(bottom=0)
        ax_b.set_ylabel("median delay per switch [steps]")
        _panel_tag(ax_b, "(b)  switch-pooled, n%✗ missed")
        # One line per threshold grid (``curve``), else per rule; bars: delay quartiles over detected
        # switches and the 95% interval of the false-alarm rate; hollow: mostly undetected.
        curve = detectors["curve"] if "curve" in detectors else pd.Series("", index=detectors.index)
        named = curve.to_numpy(dtype=object)
        line_of = np.where(named != "", named, detectors["rule"].to_numpy(dtype=object))
        for _, rows in detectors.groupby(line_of, sort=False):
            if (rows["curve"] != "").all() if "curve" in rows else False:  # a grid: in the order of h
                rows = rows.sort_values("h")
            ax_c.plot(rows["false_alarms_per_1000"], rows["switch_delay_median"], color="0.6", linewidth=0.7,
                      zorder=1)  # fmt: skip
            for _, row in rows.iterrows():
                x, y = row["false_alarms_per_1000"], row["switch_delay_median"]
                colour = colours[row["detector"]]
                if "false_alarms_low" in row and np.isfinite(row["false_alarms_low"]):
                    xerr = [[x - row["false_alarms_low"]], [row["false_alarms_high"] - x]]
                    yerr = [[y - row["switch_delay_q25"]], [row["switch_delay_q75"] - y]]
                    ax_c.errorbar([x], [y], xerr=xerr, yerr=yerr,
                                  fmt="none", ecolor=colour, elinewidth=0.6, alpha=0.6, zorder=2)  # fmt: skip
                hollow = bool(row.get("mostly_undetected", False))
                ax_c.plot([x], [y], linestyle="none", marker=markers[row["detector"]], color=colour,
                          markerfacecolor="none" if hollow else colour, zorder=3)  # fmt: skip
                grid_point = "curve" in row and row["curve"] and np.isfinite(row.get("h", np.nan))
                label = f"h={row['h']:g}" if grid_point else row["detector"]
                ax_c.annotate(label, (x, y), xytext=(3, 2), textcoords="offset points", fontsize=FONT_PT - 2)
        ax_c.set_xlabel("false alarms per 1,000 steps")
        ax_c.set_ylabel("median delay per switch [steps]")
        ax_c.set_ylim(bottom=0)
        ax_c.set_xlim(left=0)
        ax_c.grid(True, linewidth=0.4, alpha=0.35)
        _panel_tag(ax_c, "(c)  operating points, hollow: mostly undetected")
        handles = [plt.Line2D([], [], color=colours[d], marker=markers[d], label=d) for d in names]
        handles += [plt.Line2D([], [], color="0.3", linestyle=dashes[s], label=s) for s in scenarios]
        fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 8), frameon=False,
                   fontsize=FONT_PT - 1.5)  # fmt: skip
    return fig


def figure_trajectory(frame: pd.DataFrame, mode_names: tuple[str, ...] | list[str]) -> Figure:
    """One trajectory: (a) the belief π_{k,i} of each mode with the true mode θ_k shaded,
    (b) ‖x_k‖ (log scale), (c) ‖K(π_k) − K_true(θ_k)‖_F (log scale).

    Parameters
    ----------
    frame : DataFrame
        The tidy traces of :class:`dcgame.experiment.trajectory.Trajectory` (columns ``k``,
        ``mode``, ``pi_<name>``, ``state_norm``, ``gain_error``).
    mode_names : sequence of str
    """
    plt = _pyplot()
    k = frame["k"].to_numpy()
    with plt.rc_context(_rc()):
        fig, (ax_a, ax_b, ax_c) = plt.subplots(3, 1, figsize=(FIGURE_WIDTH_IN, 1.25 * FIGURE_HEIGHT_IN),
                                               sharex=True, constrained_layout=True)  # fmt: skip
        modes = frame["mode"].to_numpy()
        for i, name in enumerate(mode_names):
            colour = _USER_COLOURS[i % len(_USER_COLOURS)]
            ax_a.plot(k, frame[f"pi_{name}"].to_numpy(), color=colour, label=f"belief {name}")
            ax_a.fill_between(k, 0, 1, where=modes == i, step="post", color=colour, alpha=0.12, linewidth=0)
        ax_a.set_ylim(-0.02, 1.02)
        ax_a.set_ylabel("belief")
        ax_a.legend(loc="upper right", ncols=min(len(mode_names), 4), frameon=False)
        _panel_tag(ax_a, "(a)  belief, true mode shaded")
        ax_b.semilogy(k, np.maximum(frame["state_norm"].to_numpy(), 1e-300), color=_USER_COLOURS[0])
        ax_b.set_ylabel(r"$\|x_k\|$")
        _panel_tag(ax_b, "(b)  state norm")
        ax_c.semilogy(k, np.maximum(frame["gain_error"].to_numpy(), 1e-16), color=_USER_COLOURS[3])
        ax_c.set_ylabel(r"$\|K - K_{true}\|_F$")
        ax_c.set_xlabel("step k")
        _panel_tag(ax_c, "(c)  gain error")
    return fig


def save_figure(fig: Figure, folder: str | Path, stem: str, *, dpi: int = 200) -> list[str]:
    """Save ``fig`` as ``stem.png`` (``dpi``) and ``stem.pdf`` in ``folder``, atomically; close it.

    Returns the file names written.
    """
    plt = _pyplot()
    folder = Path(folder)
    names = []
    try:
        for fmt in ("png", "pdf"):
            name = f"{stem}.{fmt}"
            atomic_write_with(folder / name, lambda tmp, fmt=fmt: fig.savefig(tmp, format=fmt, dpi=dpi))
            names.append(name)
    finally:
        plt.close(fig)
    return names
