"""Figures of the theory tools (margin heat map, Theorem 1 bound, co-design). Figures only.

matplotlib is imported lazily inside each function (Agg backend), so importing dcgame never
needs a display. Each function takes tidy tables, draws, and saves PNG and PDF beside each other.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["margin_heatmap", "theorem1_figure", "codesign_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path_stem: Path) -> list[Path]:
    paths = [path_stem.with_suffix(".png"), path_stem.with_suffix(".pdf")]
    for p in paths:
        fig.savefig(p, dpi=200 if p.suffix == ".png" else None, bbox_inches="tight")
    return paths


def margin_heatmap(grid: pd.DataFrame, path_stem: Path, mode_names: tuple[str, ...]) -> list[Path]:
    """Per mode: the true Lyapunov margin over (π_0, r_s), m_i > 0 hatched, Schur boundary drawn.

    ``grid`` has columns mode, pi0, r_s, margin, true_margin, spectral_radius.
    """
    plt = _pyplot()
    modes = sorted(grid["mode"].unique())
    fig, axes = plt.subplots(1, len(modes), figsize=(3.4 * len(modes), 3.0), sharey=True, squeeze=False)
    for ax, mode in zip(axes[0], modes):
        g = grid[grid["mode"] == mode]
        pis = np.sort(g["pi0"].unique())
        rss = np.sort(g["r_s"].unique())
        table = g.pivot_table(index="r_s", columns="pi0", values="true_margin").loc[rss, pis].to_numpy()
        radius = g.pivot_table(index="r_s", columns="pi0", values="spectral_radius").loc[rss, pis].to_numpy()
        lemma = g.pivot_table(index="r_s", columns="pi0", values="margin").loc[rss, pis].to_numpy()
        y = np.log2(rss)
        scale = np.nanmax(np.abs(table))
        mesh = ax.pcolormesh(pis, y, table, cmap="RdBu", vmin=-scale, vmax=scale, shading="nearest")
        if np.nanmin(radius) < 1 < np.nanmax(radius):
            ax.contour(pis, y, radius, levels=[1.0], colors="k", linewidths=1.2)
        if np.any(lemma > 0):
            ax.contourf(pis, y, (lemma > 0).astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
            ax.contour(pis, y, lemma, levels=[0.0], colors="gold", linewidths=1.2)
        ax.set_title(f"mode {mode} ({mode_names[mode]})", fontsize=9)
        ax.set_xlabel(r"belief $\pi_0$")
        ticks = np.arange(np.ceil(y.min()), np.floor(y.max()) + 1)
        ax.set_yticks(ticks, [f"{2.0**t:g}" for t in ticks])
        fig.colorbar(mesh, ax=ax, shrink=0.85, label=r"$-\lambda_{\max}(A^{i\top}_{cl}PA^i_{cl}-P)$")
    axes[0][0].set_ylabel(r"$r_s$")
    fig.suptitle(
        "True Lyapunov margin; black: Schur boundary |eig|=1; hatched/gold: Lemma 1 m_i > 0", fontsize=8
    )
    paths = _save(fig, path_stem)
    plt.close(fig)
    return paths


def theorem1_figure(summary: pd.DataFrame, path_stem: Path) -> list[Path]:
    """Realised evidence Σ|ℓ| and the Theorem 1 bound Σ r̄κ_Σω vs r_s, per rollout variant.

    ``summary`` has columns r_s, variant, sum_abs_ell, sum_bound, status.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.2, 3.0))
    for k, (variant, g) in enumerate(summary.groupby("variant", sort=False)):
        color = f"C{k}"
        ax.plot(g["r_s"], g["sum_abs_ell"], "o-", color=color, label=f"realised |l|, {variant}")
        ok = g["status"] == "ok"
        if ok.any():
            ax.plot(g["r_s"][ok], g["sum_bound"][ok], "s--", color=color, label=f"bound, {variant}")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel(r"$r_s$")
    ax.set_ylabel(r"$\sum_k |\ell_{k+1}|$ and $\sum_k \bar r\kappa_\Sigma\omega$")
    ax.legend(fontsize=6)
    ax.grid(alpha=0.3)
    paths = _save(fig, path_stem)
    plt.close(fig)
    return paths


def codesign_figure(cells: pd.DataFrame, designs: pd.DataFrame, path_stem: Path) -> list[Path]:
    """(a) mean realised cost vs r_s per detector under switching (fixed mode dashed), designs
    marked; (b) median aggregated detection delay vs r_s per detector."""
    plt = _pyplot()
    fig, (ax_c, ax_d) = plt.subplots(1, 2, figsize=(7.2, 3.0))
    switching = cells[cells["schedule"] == "periodic"]
    for k, (detector, g) in enumerate(switching.groupby("detector", sort=False)):
        style = "-" if detector.startswith("beta=") else ":"
        ax_c.plot(g["r_s"], g["J_mean"], style, marker="o", ms=3, color=f"C{k % 10}", label=detector)
        ax_d.plot(g["r_s"], g["delay_median"], style, marker="o", ms=3, color=f"C{k % 10}", label=detector)
    fixed = cells[cells["schedule"] == "fixed"]
    ax_c.plot(fixed["r_s"], fixed["J_mean"], "k--", label="fixed mode, beta=1")
    markers = {
        "modular": "v",
        "codesigned": "*",
        "stackelberg_controller_leads": "P",
        "stackelberg_detector_leads": "X",
    }
    for _, d in designs.iterrows():
        marker = markers.get(d["design"], "D" if d["design"].startswith("nash") else None)
        if marker:
            ax_c.plot(d["r_s"], d["J_mean"], marker, ms=9, mfc="none", mec="k", label=d["design"])
    for ax in (ax_c, ax_d):
        ax.set_xscale("log", base=2)
        ax.set_xlabel(r"$r_s$")
        ax.grid(alpha=0.3)
    ax_c.set_ylabel(r"mean $J_{\rm total}$ over seeds")
    ax_d.set_ylabel(r"median $T^{\rm agg}_{\rm det}$")
    ax_c.legend(fontsize=5, ncol=2)
    paths = _save(fig, path_stem)
    plt.close(fig)
    return paths
