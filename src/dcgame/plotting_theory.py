"""Figures of the theory tools (margin map, Theorem 1 bound, dwell intervals, co-design). Figures only.

matplotlib is imported lazily inside each function (Agg backend), so importing dcgame never
needs a display. Each function takes tidy tables, draws, and saves PNG and PDF beside each other.
Sizes follow the paper: one column is 3.5 in wide, the full text width 7.0 in; every figure
states its plant, mode, belief and horizon in its title or panel titles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["margin_heatmap", "output_feedback_figure", "theorem1_figure", "dwell_figure", "codesign_figure"]

COLUMN_IN = 3.5
TEXT_IN = 7.0


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rc() -> dict:
    return {
        "font.size": 7.0,
        "axes.titlesize": 7.0,
        "axes.labelsize": 7.0,
        "xtick.labelsize": 6.5,
        "ytick.labelsize": 6.5,
        "legend.fontsize": 6.0,
        "lines.linewidth": 1.1,
        "hatch.color": "black",
        "hatch.linewidth": 0.6,
    }


def _rs_axis(ax, values, max_ticks: int = 9) -> None:
    """log2 r_s axis labelled with the r_s values themselves (not powers of two)."""
    values = np.unique(np.asarray(values, dtype=float))
    ax.set_xscale("log", base=2)
    if len(values) > max_ticks:
        values = values[:: int(np.ceil(len(values) / max_ticks))]
    ax.set_xticks(values, [f"{v:g}" for v in values])
    ax.minorticks_off()


def _save(fig, path_stem: Path) -> list[Path]:
    from .io import atomic_write_with

    paths = [path_stem.with_suffix(".png"), path_stem.with_suffix(".pdf")]
    for p in paths:
        fmt = p.suffix[1:]
        atomic_write_with(p, lambda tmp, fmt=fmt: fig.savefig(tmp, format=fmt, dpi=200, bbox_inches="tight"))
    return paths


def _radius_scale(values: np.ndarray):
    """One linear colour scale centred at 1 (white: the Schur boundary), RdBu_r, for spectral radii.

    The colour bar is cropped to the range of the data (:func:`_radius_colorbar`), so a plant whose
    loops are all stable shows no unused red half, and the slope is the same on both sides of 1.
    """
    from matplotlib.colors import Normalize

    values = np.asarray(values, dtype=float)
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    half = max(1.0 - lo, hi - 1.0, 1e-3)
    return Normalize(vmin=1.0 - half, vmax=1.0 + half), lo, hi


def _radius_colorbar(fig, mesh, axes, lo: float, hi: float, label: str):
    """Colour bar over [lo, hi] only, with evenly spaced ticks (and 1 marked if inside)."""
    from matplotlib.ticker import MaxNLocator

    if not hi > lo:
        lo, hi = lo - 0.005, hi + 0.005
    cbar = fig.colorbar(mesh, ax=axes, shrink=0.9, label=label)
    cbar.ax.set_ylim(lo, hi)
    ticks = MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
    ticks = ticks[(ticks >= lo) & (ticks <= hi)]
    cbar.set_ticks(ticks)
    if lo < 1.0 < hi:
        cbar.ax.axhline(1.0, color="k", lw=0.8)
    return cbar


def _edge_panels(grid: pd.DataFrame) -> tuple[list[int], list[tuple[int, int]]]:
    if "edge" not in grid:
        grid = grid.assign(edge=1)
    edges = sorted(int(e) for e in grid["edge"].unique())
    modes = sorted(int(m) for m in grid["mode"].unique())
    return edges, [(e, m) for e in edges for m in modes if m in (0, e)]


def margin_heatmap(
    grid: pd.DataFrame,
    path_stem: Path,
    mode_names: tuple[str, ...],
    plant: str = "paper plant",
    *,
    notes: dict[tuple[int, int], list[str]] | None = None,
) -> list[Path]:
    """Per (edge, mode): the spectral radius of A_cl^i over (π_0, r_s), with P(π)'s margin and Lemma 1.

    Colour: spectral radius of A_cl^i on one linear scale centred at 1 (blue Schur stable, red
    unstable; the bar shows the data's range only). Black line: the Schur boundary. White dashed
    line: the true margin −λ_max(A_clᵀPA_cl − P) = 0. Hatched with a gold edge: Lemma 1's m_i > 0.
    ``notes`` (per (edge, mode)) are the panel's words for where each margin is positive,
    computed from the refined regions (:func:`dcgame.commands.margin.heatmap_notes`); without
    them the note is read off the grid. ``grid`` has columns mode, edge, pi0, r_s, margin,
    true_margin, spectral_radius.
    """
    plt = _pyplot()

    if "edge" not in grid:
        grid = grid.assign(edge=1)
    edges, panels = _edge_panels(grid)
    ncols = min(len(panels), 2)
    nrows = -(-len(panels) // ncols)
    norm, lo, hi = _radius_scale(grid["spectral_radius"].to_numpy())
    width = COLUMN_IN if ncols == 1 else TEXT_IN
    with plt.rc_context(_rc()):
        fig, axes = plt.subplots(
            nrows, ncols, figsize=(width, 2.5 * nrows + 0.4), sharey=True, squeeze=False, layout="constrained"
        )
        mesh = None
        for ax, (edge, mode) in zip(axes.ravel(), panels):
            g = grid[(grid["mode"] == mode) & (grid["edge"] == edge)]
            pis = np.sort(g["pi0"].unique())
            rss = np.sort(g["r_s"].unique())

            def pivot(col: str, g=g, pis=pis, rss=rss) -> np.ndarray:
                return g.pivot_table(index="r_s", columns="pi0", values=col).loc[rss, pis].to_numpy()

            radius, true_m, lemma = pivot("spectral_radius"), pivot("true_margin"), pivot("margin")
            y = np.log2(rss)
            mesh = ax.pcolormesh(pis, y, radius, cmap="RdBu_r", norm=norm, shading="nearest")
            if len(rss) > 1:
                if np.nanmin(radius) < 1 < np.nanmax(radius):
                    ax.contour(pis, y, radius, levels=[1.0], colors="k", linewidths=1.0)
                if np.nanmin(true_m) < 0 < np.nanmax(true_m):
                    ax.contour(pis, y, true_m, levels=[0.0], colors="w", linewidths=1.0, linestyles="--")
                if np.any(lemma > 0):
                    ax.contourf(
                        pis, y, (lemma > 0).astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"]
                    )
                    ax.contour(pis, y, (lemma > 0).astype(float), levels=[0.5], colors="gold", linewidths=1.2)
            if notes is not None and (edge, mode) in notes:
                lines = list(notes[(edge, mode)])
            else:
                lines = []
                cols = np.flatnonzero(np.any(lemma > 0, axis=0))
                lines.append(
                    f"Lemma 1 $m_i>0$ on grid columns π₀ = {pis[cols[0]]:.3g}..{pis[cols[-1]]:.3g}"
                    if cols.size
                    else "Lemma 1: $m_i\\leq 0$ on the grid"
                )
            ax.text(
                0.5,
                0.03,
                "\n".join(lines),
                transform=ax.transAxes,
                ha="center",
                va="bottom",
                fontsize=5.5,
                bbox={"fc": "white", "ec": "none", "alpha": 0.85},
            )
            other = "" if len(edges) == 1 else f", edge 0–{edge}"
            ax.set_title(f"mode {mode} ({mode_names[mode]}) active{other}")
            ax.set_xlabel(r"belief $\pi_0$" + ("" if len(edges) == 1 else f" (rest on mode {edge})"))
            shown = rss if len(rss) <= 9 else rss[:: int(np.ceil(len(rss) / 9))]
            ax.set_yticks(np.log2(shown), [f"{v:g}" for v in shown])
        for ax in axes.ravel()[len(panels) :]:
            ax.set_visible(False)
        for row in axes:
            row[0].set_ylabel(r"$r_s$")
        _radius_colorbar(fig, mesh, axes, lo, hi, r"spectral radius of $A^i_{cl}$")
        fig.suptitle(
            f"{plant}: black, Schur boundary; white dashed, true margin = 0\n"
            "(P(π) certifies a decrease on the side the note names); hatched/gold, Lemma 1 $m_i>0$",
            fontsize=6.5,
        )
        paths = _save(fig, path_stem)
    plt.close(fig)
    return paths


def output_feedback_figure(
    table: pd.DataFrame, path_stem: Path, mode_names: tuple[str, ...], plant: str = "paper plant"
) -> list[Path]:
    """(a) per (edge, true mode): the spectral radius of the augmented loop over (π_0, r_s), the
    output-feedback boundary (black) beside Lemma 1's state-feedback one (white dashed);
    (b) the stationary evidence per step with the belief matched, per mode, vs r_s (log scale).

    ``table`` is :func:`dcgame.commands.margin.output_feedback_tables`' output.
    """
    plt = _pyplot()
    edge_rows = table[table["kind"] == "edge"].rename(columns={"true_mode": "mode"})
    edge_rows = edge_rows.drop_duplicates(["edge", "mode", "pi0", "r_s"])
    edges, panels = _edge_panels(edge_rows)
    n_panels = len(panels) + 1
    ncols = 2
    nrows = -(-n_panels // ncols)
    norm, lo, hi = _radius_scale(edge_rows["spectral_radius"].to_numpy())
    with plt.rc_context(_rc()):
        fig, axes = plt.subplots(
            nrows, ncols, figsize=(TEXT_IN, 2.4 * nrows + 0.4), squeeze=False, layout="constrained"
        )
        flat = axes.ravel()
        mesh = None
        for ax, (edge, mode) in zip(flat, panels):
            g = edge_rows[(edge_rows["mode"] == mode) & (edge_rows["edge"] == edge)]
            pis, rss = np.sort(g["pi0"].unique()), np.sort(g["r_s"].unique())
            sr = g.pivot_table(index="r_s", columns="pi0", values="spectral_radius").loc[rss, pis].to_numpy()
            sf = g.pivot_table(index="r_s", columns="pi0", values="state_feedback_radius").loc[rss, pis]
            y = np.log2(rss)
            mesh = ax.pcolormesh(pis, y, sr, cmap="RdBu_r", norm=norm, shading="nearest")
            if len(rss) > 1:
                if np.nanmin(sr) < 1 < np.nanmax(sr):
                    ax.contour(pis, y, sr, levels=[1.0], colors="k", linewidths=1.0)
                if np.nanmin(sf.to_numpy()) < 1 < np.nanmax(sf.to_numpy()):
                    ax.contour(
                        pis, y, sf.to_numpy(), levels=[1.0], colors="w", linewidths=1.0, linestyles="--"
                    )
            stable = sr < 1
            share = f"loop stable on {100 * stable.mean():.0f} % of the grid"
            ax.text(0.5, 0.03, share, transform=ax.transAxes, ha="center", va="bottom", fontsize=5.5,
                    bbox={"fc": "white", "ec": "none", "alpha": 0.85})  # fmt: skip
            other = "" if len(edges) == 1 else f", edge 0–{edge}"
            ax.set_title(f"(a) mode {mode} ({mode_names[mode]}) active{other}")
            ax.set_xlabel(r"belief $\pi_0$" + ("" if len(edges) == 1 else f" (rest on mode {edge})"))
            ax.set_ylabel(r"$r_s$")
            shown = rss if len(rss) <= 9 else rss[:: int(np.ceil(len(rss) / 9))]
            ax.set_yticks(np.log2(shown), [f"{v:g}" for v in shown])
        ax = flat[len(panels)]
        hot = table[(table["kind"] == "believed mode") & (table["true_mode"] == table["believed"])]
        for k, (mode, g) in enumerate(hot.groupby("true_mode", sort=True)):
            d = g.groupby("r_s")["drift"].min()
            ax.plot(
                d.index, d.to_numpy(), "-o", ms=3, color=f"C{k}", label=f"mode {mode} ({mode_names[mode]})"
            )
        _rs_axis(ax, hot["r_s"])
        if np.all(hot["drift"].to_numpy() > 0):
            ax.set_yscale("log")
        ax.set_xlabel(r"$r_s$")
        ax.set_ylabel("E ℓ per step (log L(true) − log L(other))")
        ax.set_title("(b) stationary evidence, belief matched")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", frameon=False)
        for extra in flat[n_panels:]:
            extra.set_visible(False)
        _radius_colorbar(
            fig, mesh, [a for a in flat[: len(panels)]], lo, hi, "spectral radius, augmented loop"
        )
        fig.suptitle(
            f"{plant}: output-feedback loop (plant, observer bank, belief LQR); black, its stability "
            "boundary;\ngreen dashed, the state-feedback boundary sr(A_cl) = 1 that Lemma 1 speaks about",
            fontsize=6.5,
        )
        paths = _save(fig, path_stem)
    plt.close(fig)
    return paths


def theorem1_figure(
    summary: pd.DataFrame,
    path_stem: Path,
    *,
    plant: str = "paper plant",
    pi0: float = 0.0,
    true_mode: int = 0,
    steps: int = 50,
) -> list[Path]:
    """Realised Σ|ℓ| and the two bounds (printed theorem, chain on the trajectory) vs r_s.

    Identical realised curves (ē = 0 for both margins: the same trajectory) are drawn once; the
    legend sits below the axes. ``summary`` has columns r_s, variant, sum_abs_ell, sum_bound,
    sum_bound_trajectory, status.
    """
    plt = _pyplot()
    with plt.rc_context(_rc()):
        fig, ax = plt.subplots(figsize=(COLUMN_IN, 3.2), layout="constrained")
        drawn: list[np.ndarray] = []
        markers = ("o", "s", "^", "D")
        for k, (variant, g) in enumerate(summary.groupby("variant", sort=False)):
            color, marker = f"C{k}", markers[k % len(markers)]
            exact = variant.endswith("e_bar=0")  # exact estimates: the printed ω is the bound
            realised = g["sum_abs_ell"].to_numpy()
            if np.all(np.isnan(realised)):
                pass  # no trajectory for this variant (its status says why)
            elif not any(len(d) == len(realised) and np.allclose(d, realised) for d in drawn):
                same = [
                    v
                    for v, h in summary.groupby("variant", sort=False)
                    if len(h) == len(g) and np.allclose(h["sum_abs_ell"].to_numpy(), realised)
                ]
                label = "realised $\\sum|\\ell|$, " + (" = ".join(same) if len(same) > 1 else variant)
                if not exact:
                    label += " (synthetic: errors drawn in the ball)"
                ax.plot(g["r_s"], realised, "-", marker=marker, ms=3, color=color, label=label)
                drawn.append(realised)
            ok = (g["status"] == "ok").to_numpy()
            if ok.any():
                ax.plot(
                    g["r_s"][ok],
                    g["sum_bound"][ok],
                    "--",
                    marker=marker,
                    ms=3,
                    mfc="none",
                    color=color,
                    label=f"bound, {variant}" + ("" if exact else " (chain: e_bar > 0)"),
                )
                if "sum_bound_printed" in g and not exact:
                    ax.plot(
                        g["r_s"][ok],
                        g["sum_bound_printed"][ok],
                        "-.",
                        lw=0.8,
                        color=color,
                        label=f"printed ω (no bound when e_bar > 0), {variant}",
                    )
                if "sum_bound_trajectory" in g and exact:
                    ax.plot(
                        g["r_s"][ok],
                        g["sum_bound_trajectory"][ok],
                        ":",
                        marker=marker,
                        ms=3,
                        mfc="none",
                        color=color,
                        label=f"chain on the trajectory, {variant}",
                    )
            else:
                ax.plot([], [], " ", label=f"{variant}: no bound ({g['status'].iloc[0]})")
        _rs_axis(ax, summary["r_s"])
        ax.set_yscale("log")
        ax.set_xlabel(r"$r_s$")
        ax.set_ylabel(r"sum over the rollout")
        ax.set_title(f"{plant}: mode {true_mode} active, belief $\\pi_0$ = {pi0:g}, {steps} steps")
        ax.grid(alpha=0.3)
        n_entries = len(ax.get_legend_handles_labels()[0])
        fig.set_size_inches(COLUMN_IN, 2.4 + 0.14 * n_entries)  # room for the legend below the axes
        fig.legend(loc="outside lower center", ncol=1, frameon=False)
        paths = _save(fig, path_stem)
    plt.close(fig)
    return paths


def dwell_figure(summary: pd.DataFrame, path_stem: Path, *, plant: str = "paper plant") -> list[Path]:
    """(a) median Σβ|ℓ| over the dwell vs the state bound and the evidence needed; (b) median delay
    vs the bound-implied minimum delay; per scenario and mode pair, realised (A2) errors.

    Colour is the switch (mode pair), the marker the scenario, so 20 series stay apart on a
    palette of ten. Failed detections are not dropped: the median delay is over the detected
    switches, and every (series, r_s) with failures gets its count "k/n failed" above (b), with
    an × at the top of the panel where every switch failed.
    ``summary`` is :func:`dcgame.theory.dwell.dwell_summary` grouped by e_bar, scenario, r_s,
    mode_from, mode_to.
    """
    plt = _pyplot()
    real = summary[summary["e_bar"] == "realised"] if "e_bar" in summary else summary
    groups = list(real.groupby(["scenario", "mode_from", "mode_to"], sort=True))
    scenarios = sorted(real["scenario"].unique())
    pairs = sorted({(int(a), int(b)) for _, a, b in (key for key, _ in groups)})
    markers = ("o", "s", "^", "D", "v", "P", "X", "*")
    one_scenario = len(scenarios) == 1
    with plt.rc_context(_rc()):
        from matplotlib.lines import Line2D

        fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(COLUMN_IN, 4.8), sharex=True, layout="constrained")
        handles = []
        failed_notes = []
        for (scenario, a, b), g in groups:
            c = f"C{pairs.index((int(a), int(b))) % 10}"
            mk = markers[scenarios.index(scenario) % len(markers)]
            ax_a.plot(g["r_s"], g["abs_evidence"], "-", marker=mk, ms=3, color=c)
            ax_a.plot(g["r_s"], g["bound_state"], "--", marker=mk, ms=3, mfc="none", color=c)
            # Where the belief already sits on the new mode nothing is needed (≤ 0): not drawn on a log axis.
            ax_a.plot(g["r_s"], g["needed"].where(g["needed"] > 0), ":", color=c)
            ax_b.plot(g["r_s"], g["delay"], "-", marker=mk, ms=3, color=c)
            ax_b.plot(g["r_s"], g["delay_bound_state"], "--", marker=mk, ms=3, mfc="none", color=c)
            if "failed" in g:
                for r, f, n, d in zip(g["r_s"], g["failed"], g["n_switches"], g["delay"]):
                    if f > 0:
                        failed_notes.append((r, int(f), int(n), c, np.isnan(d)))
        for a, b in pairs:
            c = f"C{pairs.index((a, b)) % 10}"
            handles.append(Line2D([], [], color=c, lw=4, label=f"switch {a}→{b}"))
        if not one_scenario:
            for k, scenario in enumerate(scenarios):
                handles.append(Line2D([], [], color="0.3", ls="none", marker=markers[k % len(markers)], ms=4,
                                      label=scenario))  # fmt: skip
        handles += [
            Line2D([], [], color="k", ls="-", label="realised (a) Σβ|ℓ|, (b) median delay of detected"),
            Line2D([], [], color="k", ls="--", mfc="none", label="bound / bound-implied min."),
            Line2D([], [], color="k", ls=":", label="(a) log-odds needed to detect"),
        ]
        for ax in (ax_a, ax_b):
            _rs_axis(ax, real["r_s"])
            ax.grid(alpha=0.3)
        ax_a.set_yscale("log")
        ax_a.set_ylabel("log-odds over the dwell")
        ax_b.set_ylabel("detection delay [steps]")
        ax_b.set_xlabel(r"$r_s$")
        if failed_notes:
            top = ax_b.get_ylim()[1]
            for r, _f, _n, c, all_failed in failed_notes:
                if all_failed:
                    ax_b.plot(r, top, "x", ms=5, color=c, clip_on=False)
            per_r = {}
            for r, f, n, _c, _ in failed_notes:
                per_r.setdefault(r, []).append(f"{f}/{n}")
            text = "failed: " + "; ".join(f"r_s={r:g}: {', '.join(v)}" for r, v in sorted(per_r.items()))
            handles.append(
                Line2D([], [], color="0.3", ls="none", marker="x", ms=5, label="all failed (top of (b))")
            )
            ax_b.set_title(
                "(b) detection delay and the minimum the bound allows\n" + _wrap(text, 80), fontsize=6
            )
        else:
            ax_b.set_title("(b) detection delay and the minimum the bound allows (no failed detection)")
        what = real["scenario"].iloc[0] if one_scenario else "switching scenarios"
        ax_a.set_title(
            f"(a) {plant}, {what}: evidence after each switch\n(medians over seeds, realised (A2) errors)"
        )
        fig.legend(handles=handles, loc="outside lower center", ncol=2, frameon=False)
        paths = _save(fig, path_stem)
    plt.close(fig)
    return paths


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def codesign_figure(
    cells: pd.DataFrame,
    designs: pd.DataFrame,
    path_stem: Path,
    *,
    plant: str = "paper plant",
    title: str = "",
) -> list[Path]:
    """(a) mean realised cost vs r_s per detector under switching with paired intervals, and the
    designs; (b) the objective the modular controller minimises, J_C under the fixed nominal mode,
    with its argmin (the modular r_s); (c) median aggregated detection delay per detector.

    The seeds are paired (common random numbers), so the bars in (a) are the 95 % t intervals of
    the per-seed difference to the co-designed cell (``J_diff_ci_*``), drawn around the cell's
    mean, and in (b) those of the difference to the cheapest J_C (``J_C_diff_ci_*``). Designs
    that fall on the same (β, r_s) share one marker and one combined label.
    """
    plt = _pyplot()
    switching = cells[cells["schedule"] != "fixed"]
    paired = "J_diff_ci_low" in cells
    with plt.rc_context(_rc()):
        fig, (ax_c, ax_f, ax_d) = plt.subplots(
            1, 3, figsize=(TEXT_IN, 2.9), layout="constrained", gridspec_kw={"width_ratios": [2.2, 1, 1.6]}
        )
        groups = list(switching.groupby("detector", sort=False))
        for k, (detector, g) in enumerate(groups):
            style = "-" if detector.startswith("beta=") else ":"
            c = f"C{k % 10}"
            # Dodge the detectors sideways (log2 axis) so that their intervals do not hide each other.
            x = g["r_s"].to_numpy() * 2.0 ** (0.08 * (k - (len(groups) - 1) / 2))
            if paired:
                yerr = [g["J_diff_mean"] - g["J_diff_ci_low"], g["J_diff_ci_high"] - g["J_diff_mean"]]
            else:
                yerr = [g["J_mean"] - g["J_ci_low"], g["J_ci_high"] - g["J_mean"]]
            ax_c.errorbar(
                x,
                g["J_mean"],
                yerr=yerr,
                fmt=style,
                marker="o",
                ms=2.5,
                capsize=1.2,
                elinewidth=0.5,
                alpha=0.9,
                color=c,
                label=detector,
            )
            ax_d.plot(g["r_s"], g["delay_median"], style, marker="o", ms=2.5, color=c)
        fixed = cells[cells["schedule"] == "fixed"]
        if len(fixed):
            if "J_C_diff_ci_low" in fixed:
                yerr = [
                    fixed["J_C_diff_mean"] - fixed["J_C_diff_ci_low"],
                    fixed["J_C_diff_ci_high"] - fixed["J_C_diff_mean"],
                ]
            else:
                yerr = None
            ax_f.errorbar(
                fixed["r_s"], fixed["J_C_mean"], yerr=yerr, fmt="k--", marker="o", ms=2.5, capsize=1.5,
                elinewidth=0.6,
            )  # fmt: skip
            best = fixed.loc[fixed["J_C_mean"].idxmin()]
            ax_f.plot(best["r_s"], best["J_C_mean"], "v", ms=8, mfc="none", mec="k", mew=1.0)
        markers = {
            "modular": "v",
            "codesigned": "*",
            "stackelberg_controller_leads": "P",
            "stackelberg_detector_leads": "X",
        }
        shown = designs[designs["design"].map(lambda d: d in markers or d.startswith("nash"))]
        for (r, j), g in shown.groupby(["r_s", "J_mean"], sort=False):
            names = list(g["design"])
            marker = markers.get(names[0], "D")
            label = " = ".join(n.replace("stackelberg_", "Stack. ").replace("_", " ") for n in names)
            ax_c.plot(r, j, marker, ms=9, mfc="none", mec="k", mew=1.0, label=label)
        for ax, ticks in ((ax_c, 9), (ax_f, 4), (ax_d, 9)):
            _rs_axis(ax, cells["r_s"], ticks)
            ax.set_xlabel(r"$r_s$")
            ax.grid(alpha=0.3)
        ax_c.set_ylabel(
            r"mean $J_{\rm total}$" + (" (paired 95% interval)" if paired else " (95% t interval)")
        )
        ax_f.set_ylabel(r"mean $J_C$ (modular objective)")
        ax_d.set_ylabel(r"median $T^{\rm agg}_{\rm det}$")
        ax_c.set_title(f"(a) {plant}: switching{(' ' + title) if title else ''}")
        ax_f.set_title("(b) fixed mode: $J_C$, modular r_s ▽")
        ax_d.set_title("(c) detection delay, switching")
        fig.legend(*ax_c.get_legend_handles_labels(), loc="outside lower center", ncol=5, frameon=False)
        paths = _save(fig, path_stem)
    plt.close(fig)
    return paths
