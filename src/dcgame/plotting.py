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
    "UNDETECTED_LEVEL",
]

FIGURE_WIDTH_IN = 7.0
FIGURE_HEIGHT_IN = 2.7
FONT_PT = 8.0
REFERENCE_H = 200
#: A point (a detector, a remedy, a (scenario, r_s)) whose *undetected* share of switches —
#: missed plus pre-held, :mod:`dcgame.metrics` — is above this level is drawn hollow and labelled
#: "n% undetected", never as a fast detector; one with no detected switch at all is a ✗ on the
#: panel's top edge. Stated in the figures' legends.
UNDETECTED_LEVEL = 0.5
SAVE_DPI = 200  # the resolution save_figure writes PNGs at
_TOP = 0.96  # where a point without delay goes, in axes height (below the panel's title)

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


# Labels longer than this (characters) do not fit two to a row inside a panel.
_LEGEND_LABEL_INSIDE_MAX = 14


def _scenario_legend(fig: Figure, ax: Axes, n_entries: int, **kwargs: Any) -> None:
    handles, labels = ax.get_legend_handles_labels()
    longest = max((len(label) for label in labels), default=0)
    if n_entries <= _LEGEND_INSIDE_MAX and longest <= _LEGEND_LABEL_INSIDE_MAX:
        ax.legend(frameon=False, ncol=2, **kwargs)
        return
    kwargs.pop("loc", None)
    ncol = min(4 if longest <= 2 * _LEGEND_LABEL_INSIDE_MAX else 3, n_entries)
    fig.legend(handles, labels, loc="outside lower center", frameon=False, ncol=ncol, **kwargs)


def _delay_legend(ax: Axes, **kwargs: Any) -> None:
    """The delay panel's legend: two columns of short labels (β=…), else one."""
    _, labels = ax.get_legend_handles_labels()
    short = max((len(label) for label in labels), default=0) <= 10
    ncol = kwargs.pop("ncol", 2)
    ax.legend(loc="best", frameon=False, ncol=ncol if short else 1, **kwargs)


def _panel_tag(ax: Axes, tag: str) -> None:
    ax.set_title(tag, loc="left", fontweight="bold", pad=3)


def _reference_switching(
    names: list[str], table: pd.DataFrame | None = None, delays: pd.DataFrame | None = None,
    *, paper_first: bool = True,
) -> list[str]:
    """The scenarios of the delay and reversal panels: the paper's H = 200 ones, else every
    scenario with a switch.

    A scenario has a switch when the summary's ``switches`` column says so, or when the delays
    table (one row per switch) has a row for it; a fixed schedule has neither. Its delay cells
    are empty (NaN), as are those of a scenario whose switches were all missed, so a NaN delay
    decides nothing. Without either column, the names decide (``fixed_…`` never switches), then
    a finite positive delay or a failure.
    """
    paper = [n for n in names if _parse(n)[0] == REFERENCE_H]
    if paper and paper_first:
        return paper
    if table is not None and "switches" in table:
        count = table.groupby("scenario", sort=False)["switches"].sum()
        return [n for n in names if count.get(n, 0) > 0]
    if delays is not None and "scenario" in delays:
        present = set(delays["scenario"])
        return [n for n in names if n in present]
    if table is None:
        return []
    delay = "delay_median" if "delay_median" in table else "aggregate_delay"
    switching = []
    for name in names:
        if _parse(name) != (None, None) and _parse(name)[0] is None:
            continue  # fixed_beta…: no switches
        rows = table[table["scenario"] == name]
        values = rows[delay].to_numpy(dtype=float)
        failed = "delay_failures" in rows and np.any(rows["delay_failures"].to_numpy() > 0)
        if np.any(values > 0) or failed:
            switching.append(name)
    return switching


def _no_detection(ax: Axes, missed: int | None = None, preheld: int | None = None,
                  what: str = "no switch detected", r_s: Any = None) -> None:  # fmt: skip
    """Say inside ``ax`` that it has no delay to draw (instead of an empty 0–0.05 axis); with
    ``r_s``, the x axis still spans the study's r_s."""
    if r_s is not None and len(r_s):
        r_s = np.asarray(r_s, dtype=float)
        ax.set_xlim(r_s.min() / 2**0.3, r_s.max() * 2**0.3)
    counts = [f"{n} {name}" for n, name in ((missed, "missed"), (preheld, "pre-held")) if n]
    text = what + (f"\n({', '.join(counts)})" if counts else "")
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=FONT_PT - 0.5,
            color="0.25", gid="no-detection")  # fmt: skip
    ax.set_ylim(0, 1)
    ax.set_yticks([])


def _outcome_counts(rows: pd.DataFrame) -> tuple[int, int, int]:
    """(detected, missed, pre-held) switches of summary rows (``switches`` × the shares)."""
    if "switches" not in rows:
        return 0, 0, 0
    n = rows["switches"].to_numpy(dtype=float)
    counts = []
    for share in ("detected_share", "missed_share", "preheld_share"):
        value = rows[share].to_numpy(dtype=float) if share in rows else np.zeros(n.size)
        counts.append(int(np.rint(np.nansum(np.where(n > 0, n * value, 0.0)))))
    return counts[0], counts[1], counts[2]


def undetected_share(rows: pd.DataFrame) -> np.ndarray:
    """Missed plus pre-held share of switches per row (1 − detected); NaN without a switch."""
    if "detected_share" in rows:
        return 1.0 - rows["detected_share"].to_numpy(dtype=float)
    missed = rows["missed_share"].to_numpy(dtype=float)
    preheld = rows["preheld_share"].to_numpy(dtype=float) if "preheld_share" in rows else 0.0
    return missed + preheld


def _declutter(fig: Figure, annotations: list[Any], step_pt: float | None = None) -> None:
    """Move colliding annotations apart, in the order given.

    Each annotation that overlaps a text drawn before it (a tick label, a title, a legend entry,
    an earlier annotation) or leaves its axes tries, in turn, its own side of the point and the
    other one, then steps up and down by its own height, until it is free and inside its axes;
    one that cannot be freed keeps its place. The layout is computed first and then frozen, and
    the annotations are left out of it, so that moving them moves nothing else.
    """
    if not annotations:
        return
    from matplotlib.text import Text

    for ann in annotations:
        ann.set_in_layout(False)
    shown_dpi = fig.dpi
    fig.set_dpi(SAVE_DPI)  # text widths do not scale exactly with the resolution
    fig.canvas.draw()
    fig.canvas.draw()  # constrained layout settles in two passes
    fig.set_layout_engine("none")
    renderer = fig.canvas.get_renderer()
    skip = {id(a) for a in annotations}
    placed = []
    for ax in fig.axes:
        for axis in ax._axis_map.values():
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                skip |= {id(tick.label1), id(tick.label2)}
            if ax.get_visible():  # the tick labels drawn: those of the ticks in view
                placed += [label.get_window_extent(renderer) for tick in axis._update_ticks()
                           for label in (tick.label1, tick.label2)
                           if label.get_visible() and label.get_text().strip()]  # fmt: skip
    for artist in fig.findobj(Text):
        if id(artist) in skip or not artist.get_visible() or not artist.get_text().strip():
            continue
        if artist.axes is not None and not artist.axes.get_visible():
            continue
        ext = artist.get_window_extent(renderer)
        if ext.width > 0 and np.all(np.isfinite(ext.get_points())):
            placed.append(ext)
    px_per_pt = fig.dpi / 72.0

    def free(ext: Any, ax: Axes | None) -> bool:
        if any(ext.overlaps(other) for other in placed):
            return False
        if ax is None:
            return True
        box = ax.get_window_extent(renderer)
        return box.x0 - 1 <= ext.x0 and ext.x1 <= box.x1 + 1 and box.y0 - 1 <= ext.y0 and ext.y1 <= box.y1 + 1

    flip = {"left": "right", "right": "left", "center": "center"}
    for ann in annotations:
        dx, dy = ann.xyann
        ha = ann.get_ha()
        ext = ann.get_window_extent(renderer)
        step = step_pt if step_pt is not None else ext.height / px_per_pt + 0.5
        for k in (0, 1, -1, 2, -2, 3, -3, 4, -4, 5, -5, 6, -6, 7, 8, 9, 10):
            for side_dx, side_ha in ((dx, ha), (-dx, flip[ha])):
                ann.xyann = (side_dx, dy + k * step)
                ann.set_ha(side_ha)
                ext = ann.get_window_extent(renderer)
                if free(ext, ann.axes):
                    break
            else:
                continue
            break
        else:
            ann.xyann = (dx, dy)
            ann.set_ha(ha)
            ext = ann.get_window_extent(renderer)
        placed.append(ext)
    fig.set_dpi(shown_dpi)


def figure_part1(costs: pd.DataFrame, delays: pd.DataFrame) -> Figure:
    """Paper Fig. 2 from ``part1_costs`` and ``part1_delays``.

    (a) relative cost 𝒥(r_s) in % vs r_s (log axis), one line per scenario, the 100% baseline
    dashed; (b) aggregated detection delay vs r_s for H = 200 (else every scenario with a
    switch), one line per β. An r_s at which some switch was not detected (aggregated delay NaN)
    is marked with × on the axis floor; a panel without any aggregated delay says so inside it.
    Fixed schedules (no switch) are never drawn in (b).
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

        switching = _reference_switching(names, costs, delays)
        shown = costs[costs["scenario"].isin(switching)]
        _log_r_s_axis(ax_b, costs["r_s"].to_numpy())
        ax_b.set_ylabel(r"aggregated delay $T^{\mathrm{agg}}_{\mathrm{det}}$ [steps]")
        n_switch = _switch_count(delays, switching)
        _panel_tag(
            ax_b, f"(b)  {_delay_tag(switching)}" + (f", sum over {n_switch} switches" if n_switch else "")
        )
        if not switching:
            _no_detection(ax_b, what="no switch\n(fixed schedules only)", r_s=costs["r_s"])
        elif not np.isfinite(shown["aggregate_delay"].to_numpy(dtype=float)).any():
            mine = delays[delays["scenario"].isin(switching)] if delays is not None else None
            counts = _delay_table_counts(mine)
            what = "no switch detected" if counts[0] == 0 else "no run with every switch detected"
            _no_detection(ax_b, counts[1], counts[2], what=what, r_s=costs["r_s"])
        else:
            failed_any = False
            for name in switching:
                rows = costs[costs["scenario"] == name].sort_values("r_s")
                style = dict(styles[name], label=_delay_label(name))
                ax_b.plot(rows["r_s"], rows["aggregate_delay"], gid=name, **style)
                fails = rows[rows["aggregate_delay"].isna()]
                if len(fails):
                    failed_any = True
                    ax_b.plot(fails["r_s"], np.zeros(len(fails)), linestyle="none", marker="x", markersize=6,
                              color=style["color"], clip_on=False, zorder=5)  # fmt: skip
            if failed_any:
                ax_b.plot([], [], linestyle="none", marker="x", color="0.3", label="a switch undetected")
            _delay_ylim(ax_b, shown["aggregate_delay"])
            _delay_legend(ax_b)
    return fig


def _delay_table_counts(delays: pd.DataFrame | None) -> tuple[int, int, int]:
    """(detected, missed, pre-held) rows of a delays table (its ``outcome``, else ``failed``)."""
    if delays is None or not len(delays):
        return 0, 0, 0
    if "outcome" in delays:
        outcome = delays["outcome"].astype(str).to_numpy()
    else:
        outcome = np.where(delays["failed"].to_numpy(dtype=bool), "missed", "detected")
    return (int(np.sum(outcome == "detected")), int(np.sum(outcome == "missed")),
            int(np.sum(outcome == "pre-held")))  # fmt: skip


def _delay_ylim(ax: Axes, *values: Any) -> None:
    """y from 0 to a little above the largest finite delay, at least 1 step (never 0–0.05)."""
    finite = [np.asarray(v, dtype=float) for v in values]
    finite = np.concatenate([v[np.isfinite(v)] for v in finite]) if finite else np.zeros(0)
    top = float(finite.max()) if finite.size else 0.0
    ax.set_ylim(0, max(1.0, 1.12 * top))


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
    detection delay (over seeds whose every switch was detected) per β for H = 200 (else every
    scenario with a switch) with its band and interval; the number of seeds with a switch not
    detected is written beside a point when it is not zero (× on the axis floor when every seed
    failed, so no median), and a panel without any delay says so inside it. If the summary has a
    ``reversal_share`` column, (c) the share of seeds whose fixed-mode cost ordering reverses,
    with its Wilson 95% interval, for the scenarios with a switch, and the noise-only reference
    ``reversal_share_noise`` (grey dotted) where the summary has it.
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
    annotations = []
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
        shown = summary[summary["scenario"].isin(switching)]
        _log_r_s_axis(ax_b, summary["r_s"].to_numpy(), x_label)
        ax_b.set_ylabel(r"median $T^{\mathrm{agg}}_{\mathrm{det}}$ [steps]")
        _panel_tag(ax_b, f"(b)  {_delay_tag(switching)}, aggregated delay")
        if not switching:
            _no_detection(ax_b, what="no switch\n(fixed schedules only)", r_s=summary["r_s"])
        elif not np.isfinite(shown["delay_median"].to_numpy(dtype=float)).any():
            detected, missed, preheld = _outcome_counts(shown)
            what = "no switch detected" if detected == 0 else "no seed with every switch detected"
            _no_detection(ax_b, missed, preheld, what=what, r_s=summary["r_s"])
        else:
            for name in switching:
                rows = summary[summary["scenario"] == name].sort_values("r_s")
                style = dict(styles[name], label=_delay_label(name))
                ax_b.fill_between(rows["r_s"], rows["delay_q25"], rows["delay_q75"], color=style["color"],
                                  alpha=0.13, linewidth=0)  # fmt: skip
                ax_b.plot(rows["r_s"], rows["delay_median"], gid=name, **style)
                _median_ci(ax_b, rows, "delay_median", style["color"])
                for _, row in rows[rows["delay_failures"] > 0].iterrows():
                    failures_shown = True
                    no_delay = not np.isfinite(row["delay_median"])  # every seed had a failed switch
                    y = 0.0 if no_delay else row["delay_median"]
                    if no_delay:
                        ax_b.plot([row["r_s"]], [0.0], linestyle="none", marker="x", markersize=6,
                                  color=style["color"], clip_on=False, zorder=5)  # fmt: skip
                    at_right = row["r_s"] >= r_max
                    annotations.append(ax_b.annotate(
                        f"{int(row['delay_failures'])}✗",
                        (row["r_s"], y),
                        xytext=(-3 if at_right else 3, 3),
                        textcoords="offset points",
                        ha="right" if at_right else "left",
                        fontsize=FONT_PT - 1.5,
                        color=style["color"],
                    ))
            _delay_ylim(ax_b, shown["delay_q75"], shown["delay_median"],
                        shown.get("delay_median_ci_high", []))  # fmt: skip
            if failures_shown:
                ax_b.plot([], [], linestyle="none", marker="x", color="0.3",
                          label="n✗: seeds missing a switch")  # fmt: skip
            _delay_legend(ax_b, ncol=1 if failures_shown else 2, fontsize=legend_pt)

        if has_share:
            ax_c = axes[2]
            reversing = _reference_switching(names, summary, paper_first=False)
            noise = []
            for name in reversing:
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
                              elinewidth=0.8, capsize=1.8, label=style["label"], gid=name)  # fmt: skip
                if "reversal_share_noise" in rows:
                    noise.append(rows[["r_s", "reversal_share_noise"]])
            if noise:  # the fixed scenario's self-reversal: the same for every scenario at an r_s
                level = pd.concat(noise).groupby("r_s")["reversal_share_noise"].max().dropna()
                if len(level):
                    (line,) = ax_c.plot(level.index, 100.0 * level.to_numpy(), color="0.45",
                                        linestyle=":", linewidth=1.0, marker="none", zorder=1,
                                        label="noise only")  # fmt: skip
                    ax_c.legend(handles=[line], loc="upper right", frameon=False, fontsize=legend_pt,
                                handlelength=1.6)  # fmt: skip
            _log_r_s_axis(ax_c, summary["r_s"].to_numpy(), x_label)
            ax_c.set_ylim(0, 100)
            ax_c.set_ylabel("seeds with reversed ordering [%]")
            _panel_tag(ax_c, "(c)  reversals, 95% CI")
            if not reversing:
                _no_detection(ax_c, what="no switching scenario", r_s=summary["r_s"])
                ax_c.set_ylim(0, 100)
        _declutter(fig, annotations)
    return fig


def _point_label(row: pd.Series) -> str:
    """An operating point's label: ``h=…`` for a point of a threshold grid, else the detector."""
    if str(row.get("curve", "") or "") and np.isfinite(row.get("h", np.nan)):
        return f"h={row['h']:g}"
    return str(row["detector"])


def figure_detectors(summary: pd.DataFrame, detectors: pd.DataFrame) -> Figure:
    """The figure of a study with ``[[detectors]]``: one curve per (scenario, detector).

    (a) median relative cost vs r_s with the 25–75% band; (b) the switch-pooled median delay
    over *detected* switches vs r_s, for the scenarios with a switch (fixed schedules are never
    drawn); (c) the operating curve: that median delay against false alarms per 1,000 steps, one
    point per listed detector (pooled over the part), detectors of the same rule joined in the
    listed order (e.g. CUSUM thresholds), detectors at the same point named together.

    In (b) and (c) a point whose undetected share (missed + pre-held) is above
    :data:`UNDETECTED_LEVEL` is hollow and labelled "n% undetected"; one without any detected
    switch (no delay) is a ✗ on the panel's top edge; a panel without any detected switch says
    so inside it, with the missed and pre-held counts.

    The points of one threshold grid (a ``[[detectors]]`` entry with ``h`` a list or range: the
    ``curve`` column) are joined in the order of h, other detectors of the same rule in the listed
    order; bars give the delay quartiles over detected switches and the 95 % interval of the
    false-alarm rate where the table has them.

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
    delay_label = "median delay [steps]\nover detected switches"
    level = f"{100 * UNDETECTED_LEVEL:.0f}%"
    annotations = []
    marked = {"hollow": False, "none": False}
    crosses_b: list[Any] = []
    with plt.rc_context(_rc()):
        fig, (ax_a, ax_b, ax_c) = plt.subplots(1, 3, figsize=(FIGURE_WIDTH_IN, FIGURE_HEIGHT_IN),
                                               layout="constrained")  # fmt: skip
        switching = set(_reference_switching(scenarios, summary, paper_first=False))
        for (scenario, detector), rows in summary.groupby(["scenario", "detector"], sort=False):
            rows = rows.sort_values("r_s")
            style = {"color": colours[detector], "linestyle": dashes[scenario], "marker": markers[detector]}
            ax_a.fill_between(rows["r_s"], rows["cost_q25"], rows["cost_q75"], color=style["color"],
                              alpha=0.08, linewidth=0)  # fmt: skip
            ax_a.plot(rows["r_s"], rows["cost_median"], **style, label=f"{scenario} · {detector}")
            if scenario not in switching:
                continue
            delay = rows["switch_delay_median"].to_numpy(dtype=float)
            undetected = undetected_share(rows)
            ax_b.plot(rows["r_s"], delay, color=style["color"], linestyle=style["linestyle"], gid=scenario)
            fast = np.isfinite(delay) & ~(undetected > UNDETECTED_LEVEL)
            slow = np.isfinite(delay) & (undetected > UNDETECTED_LEVEL)
            ax_b.plot(rows["r_s"][fast], delay[fast], linestyle="none", marker=style["marker"],
                      color=style["color"])  # fmt: skip
            if slow.any():
                marked["hollow"] = True
                ax_b.plot(rows["r_s"][slow], delay[slow], linestyle="none", marker=style["marker"],
                          color=style["color"], mfc="white", zorder=4)  # fmt: skip
                for r_s, y, share in zip(rows["r_s"][slow], delay[slow], undetected[slow]):
                    annotations.append(ax_b.annotate(
                        f"{100 * share:.0f}% undetected", (r_s, y), xytext=(3, 3), textcoords="offset points",
                        fontsize=FONT_PT - 2.5, color=style["color"]))  # fmt: skip
            none = ~np.isfinite(delay) & (rows["switches"].to_numpy(dtype=float) > 0)
            if none.any():
                crosses_b += ax_b.plot(rows["r_s"][none], np.full(int(none.sum()), _TOP), linestyle="none",
                                       marker="x", markersize=5, color=style["color"],
                                       transform=ax_b.get_xaxis_transform(), clip_on=False,
                                       zorder=5)  # fmt: skip
        ax_a.axhline(100.0, color="0.3", linestyle="--", linewidth=0.8, zorder=1)
        _log_r_s_axis(ax_a, summary["r_s"].to_numpy(), x_label)
        ax_a.set_ylabel(r"relative cost $\mathcal{J}(r_s)$ [%]")
        n_seeds = int(summary["n_seeds"].max()) if len(summary) else 0
        _panel_tag(ax_a, f"(a)  {n_seeds} seeds")
        _log_r_s_axis(ax_b, summary["r_s"].to_numpy(), x_label)
        ax_b.set_ylabel(delay_label)
        _panel_tag(ax_b, "(b)  delay per switch")
        shown = summary[summary["scenario"].isin(switching)]
        if not switching:
            _no_detection(ax_b, what="no switch\n(fixed schedules only)", r_s=summary["r_s"])
        elif not np.isfinite(shown["switch_delay_median"].to_numpy(dtype=float)).any():
            _, missed, preheld = _outcome_counts(shown)
            what = "no switch detected" + ("\nby any detector" if len(names) > 1 else "")
            _no_detection(ax_b, missed, preheld, what=what, r_s=summary["r_s"])
        else:
            _delay_ylim(ax_b, shown["switch_delay_median"])
            marked["none"] |= bool(crosses_b)
        if not marked["none"]:  # the panel's message says it: no ✗ over it
            for line in crosses_b:
                line.remove()

        x = detectors["false_alarms_per_1000"].to_numpy(dtype=float)
        y = detectors["switch_delay_median"].to_numpy(dtype=float)
        undetected = undetected_share(detectors)
        # one line per threshold grid (``curve``), else per rule; a grid in the order of h
        curve = detectors["curve"] if "curve" in detectors else pd.Series("", index=detectors.index)
        named = curve.fillna("").to_numpy(dtype=object)
        line_of = np.where(named != "", named, detectors["rule"].to_numpy(dtype=object))
        for key, rows in detectors.groupby(line_of, sort=False):
            if "h" in rows and (rows["curve"].fillna("") == key).all():
                rows = rows.sort_values("h")
            ax_c.plot(rows["false_alarms_per_1000"], rows["switch_delay_median"], color="0.6", linewidth=0.7,
                      zorder=1)  # fmt: skip
        bars = {"false_alarms_low", "false_alarms_high", "switch_delay_q25", "switch_delay_q75"}
        if bars <= set(detectors):
            for row in detectors.itertuples(index=False):
                px, py = row.false_alarms_per_1000, row.switch_delay_median
                if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(row.false_alarms_low)):
                    continue
                ax_c.errorbar([px], [py], xerr=[[px - row.false_alarms_low], [row.false_alarms_high - px]],
                              yerr=[[py - row.switch_delay_q25], [row.switch_delay_q75 - py]], fmt="none",
                              ecolor=colours[row.detector], elinewidth=0.6, alpha=0.6, zorder=2)  # fmt: skip
        for i, row in enumerate(detectors.itertuples(index=False)):
            style = {"marker": markers[row.detector], "color": colours[row.detector], "linestyle": "none"}
            if not np.isfinite(y[i]):
                if np.isfinite(x[i]) and row.switches > 0 and np.isfinite(y).any():
                    marked["none"] = True
                    ax_c.plot([x[i]], [_TOP], markersize=5, transform=ax_c.get_xaxis_transform(),
                              clip_on=False, zorder=5, **(style | {"marker": "x"}))  # fmt: skip
                continue
            hollow = {"mfc": "white"} if undetected[i] > UNDETECTED_LEVEL else {}
            marked["hollow"] |= bool(hollow)
            ax_c.plot([x[i]], [y[i]], zorder=3, **style, **hollow)
        # one label per point: detectors at the same point named together
        groups: dict[tuple[float, float], list[int]] = {}
        for i in range(len(detectors)):
            if np.isfinite(x[i]) and np.isfinite(y[i]):
                groups.setdefault((round(x[i], 9), round(y[i], 9)), []).append(i)
        for (px, py), members in groups.items():
            label = ", ".join(_point_label(detectors.iloc[i]) for i in members)
            worst = max(undetected[i] for i in members)
            if worst > UNDETECTED_LEVEL:
                label += f" ({100 * worst:.0f}% undetected)"
            annotations.append(ax_c.annotate(label, (px, py), xytext=(3, 2), textcoords="offset points",
                                             fontsize=FONT_PT - 2.5))  # fmt: skip
        ax_c.set_xlabel("false alarms per 1,000 steps")
        ax_c.set_ylabel(delay_label)
        ax_c.set_xlim(left=0)
        ax_c.grid(True, linewidth=0.4, alpha=0.35)
        _panel_tag(ax_c, "(c)  operating points")
        if not np.isfinite(y).any():
            what = "no switch detected" + ("\nby any detector" if len(names) > 1 else "")
            _no_detection(ax_c, *_detector_counts(detectors), what=what)
        else:
            _delay_ylim(ax_c, y)
            finite_x = x[np.isfinite(x)]
            right = max(1.0, 1.6 * float(finite_x.max())) if finite_x.size else 1.0
            ax_c.set_xlim(-0.04 * right, right)  # a point at 0 false alarms is drawn whole
        handles = [plt.Line2D([], [], color=colours[d], marker=markers[d], label=d) for d in names]
        handles += [plt.Line2D([], [], color="0.3", linestyle=dashes[s], label=s) for s in scenarios]
        if marked["hollow"]:
            handles.append(plt.Line2D([], [], color="0.3", marker="o", mfc="white", linestyle="none",
                                      label=f"> {level} undetected"))  # fmt: skip
        if marked["none"]:
            handles.append(plt.Line2D([], [], color="0.3", marker="x", linestyle="none",
                                      label="none detected (top edge)"))  # fmt: skip
        fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6), frameon=False,
                   fontsize=FONT_PT - 1.5)  # fmt: skip
        _declutter(fig, annotations)
    return fig


def _detector_counts(detectors: pd.DataFrame) -> tuple[int, int]:
    """(missed, pre-held) switches of the detectors table, over every detector."""
    _, missed, preheld = _outcome_counts(detectors)
    return missed, preheld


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
        for ax in (ax_b, ax_c):
            _log_ticks(ax)
    return fig


def _log_ticks(ax: Axes) -> None:
    """Labels of a log y axis that never overprint: the minor ticks unlabelled; three plain
    labels when the axis spans less than half a decade, 1-2-5 major ticks below 1.5 decades,
    else one label per decade or fewer."""
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

    low, high = ax.get_ylim()
    span = np.log10(high / low) if low > 0 and high > low else 0.0
    ax.yaxis.set_minor_formatter(NullFormatter())
    if span < 0.5:
        ax.yaxis.set_major_locator(MaxNLocator(nbins=3))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    elif span < 1.5:
        ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0), numticks=6))
    else:
        ax.yaxis.set_major_locator(LogLocator(base=10, numticks=4))


def save_figure(fig: Figure, folder: str | Path, stem: str, *, dpi: int = SAVE_DPI) -> list[str]:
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
