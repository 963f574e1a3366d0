"""Every theory figure rendered at the paper's widths from real tables: sizes, no overlapping
text, the colour bar over the data's range only, distinct series, failures shown."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

import dcgame.plotting_theory as pt
from dcgame.commands.margin import (
    applicability_tables,
    heatmap_notes,
    margin_tables,
    output_feedback_tables,
    theorem1_tables,
)
from dcgame.model import paper_model

pytest.importorskip("matplotlib")


@pytest.fixture
def captured(monkeypatch):
    """Replace _save by a recorder: the figure is drawn and kept, nothing is written."""
    figures = []

    def save(fig, path_stem):
        fig.canvas.draw()
        fig._texts_at_save = _texts(fig)  # the figure is closed after saving
        figures.append(fig)
        return [path_stem.with_suffix(".png")]

    monkeypatch.setattr(pt, "_save", save)
    return figures


def _texts(fig):
    """The texts matplotlib draws: titles, labels, panel notes, legends and the tick labels
    inside each axis' view (ticks outside the view exist as objects but are not drawn)."""
    renderer = fig.canvas.get_renderer()
    candidates = list(fig.texts)
    if getattr(fig, "_suptitle", None) is not None:
        candidates.append(fig._suptitle)
    for legend in fig.legends:
        candidates += legend.get_texts()
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        candidates += [ax.title, ax._left_title, ax._right_title, *ax.texts]
        if ax.get_legend() is not None:
            candidates += ax.get_legend().get_texts()
        for axis in (ax.xaxis, ax.yaxis):
            candidates += [axis.label, axis.offsetText]
            for tick in axis._update_ticks():
                candidates += [tick.label1, tick.label2]
    out, seen = [], set()
    for t in candidates:
        if id(t) in seen:
            continue
        seen.add(id(t))
        if t.get_visible() and t.get_text().strip():
            out.append((t.get_text(), t.get_window_extent(renderer)))
    return out


def assert_no_text_overlap(fig):
    texts = fig._texts_at_save
    assert texts
    for (a, ba), (b, bb) in itertools.combinations(texts, 2):
        inter_w = min(ba.x1, bb.x1) - max(ba.x0, bb.x0)
        inter_h = min(ba.y1, bb.y1) - max(ba.y0, bb.y0)
        assert not (inter_w > 1.0 and inter_h > 1.0), f"text overlaps: {a!r} and {b!r}"


def assert_width(fig, width):
    assert fig.get_size_inches()[0] == pytest.approx(width)


@pytest.fixture(scope="module")
def paper():
    return paper_model()


def test_margin_heatmap(captured, paper, tmp_path):
    r_s = np.array([0.25, 1.0, 16.0])
    grid, _ = margin_tables(paper, np.linspace(0, 1, 21), r_s)
    notes = heatmap_notes(applicability_tables(paper, r_s, pi_points=21))
    assert notes[(1, 1)][0] == "Lemma 1 $m_i>0$: π₀ ≤ 0.000232–0.000342"  # not "[0, 0]"
    pt.margin_heatmap(grid, tmp_path / "m", ("nominal", "compromised"), notes=notes)
    (fig,) = captured
    assert_width(fig, pt.TEXT_IN)
    assert_no_text_overlap(fig)
    texts = " ".join(t for t, _ in fig._texts_at_save)
    assert "[0, 0]" not in texts and "side the note names" in texts
    cbar = fig.axes[-1]
    lo, hi = grid["spectral_radius"].min(), grid["spectral_radius"].max()
    assert cbar.get_ylim() == pytest.approx((lo, hi))  # the bar shows the data's range only
    ticks = [t for t in cbar.get_yticks() if lo <= t <= hi]
    assert np.allclose(np.diff(ticks), np.diff(ticks)[0])  # evenly spaced: one slope


def test_margin_heatmap_of_a_plant_whose_loops_are_all_stable_has_no_unused_half(captured, tmp_path):
    grid = pd.DataFrame(
        [
            {"mode": m, "edge": 1, "pi0": p, "r_s": r, "margin": -1.0, "true_margin": 0.1,
             "spectral_radius": 0.8 + 0.1 * p + 0.01 * m}
            for m in (0, 1) for p in np.linspace(0, 1, 5) for r in (0.1, 1.0)
        ]
    )  # fmt: skip
    pt.margin_heatmap(grid, tmp_path / "m", ("a", "b"), plant="motor")
    (fig,) = captured
    cbar = fig.axes[-1]
    assert cbar.get_ylim() == pytest.approx((0.8, 0.91))
    assert_no_text_overlap(fig)


def test_output_feedback_figure(captured, paper, tmp_path):
    table = output_feedback_tables(
        paper, np.array([0.25, 1.0, 16.0]), np.linspace(0, 1, 11), transient_steps=5
    )
    pt.output_feedback_figure(table, tmp_path / "o", ("nominal", "compromised"))
    (fig,) = captured
    assert_width(fig, pt.TEXT_IN)
    assert_no_text_overlap(fig)


def test_theorem1_figure_says_what_is_synthetic(captured, paper, tmp_path):
    _, summary = theorem1_tables(
        paper, np.array([0.25, 1.0, 16.0]), pi0=0.0, true_mode=0, steps=5, confidence=0.99
    )
    pt.theorem1_figure(summary, tmp_path / "t", steps=5)
    (fig,) = captured
    assert_width(fig, pt.COLUMN_IN)
    assert_no_text_overlap(fig)
    labels = [t for t, _ in fig._texts_at_save]
    assert any("synthetic: errors drawn in the ball" in t for t in labels)
    assert any("printed ω (no bound when e_bar > 0)" in t for t in labels)


def _dwell_summary():
    rows = []
    for s, scenario in enumerate(["H200_b1", "H200_b4", "H200_b8", "markov_b1", "markov_b4"]):
        for a, b in [(0, 1), (1, 0), (0, 2), (2, 0)]:
            for r in (0.01, 1.0, 100.0):
                failed = 5 if (r == 100.0 and (a, b) == (0, 1)) else (2 if r == 1.0 and s == 0 else 0)
                rows.append({
                    "e_bar": "realised", "scenario": scenario, "mode_from": a, "mode_to": b, "r_s": r,
                    "abs_evidence": 100.0 / (1 + r), "bound_state": 1e4, "needed": 32.2,
                    "delay": np.nan if failed == 5 else 20.0 + s, "delay_bound_state": 1.0,
                    "failed": failed, "n_switches": 5,
                })  # fmt: skip
    return pd.DataFrame(rows)


def test_dwell_figure_keeps_20_series_apart_and_shows_failures(captured, tmp_path):
    pt.dwell_figure(_dwell_summary(), tmp_path / "d", plant="motor")
    (fig,) = captured
    assert_width(fig, pt.COLUMN_IN)
    assert_no_text_overlap(fig)
    ax_b = fig.axes[1]
    styles = {
        (line.get_color(), line.get_marker()) for line in ax_b.get_lines() if line.get_linestyle() == "-"
    }
    assert len(styles) == 20
    title = ax_b.get_title()
    assert "failed" in title and "5/5" in title and "2/5" in title
    tops = [line for line in ax_b.get_lines() if line.get_marker() == "x"]
    assert len(tops) == 5  # one × per series whose every switch failed (0→1 at r_s = 100, 5 scenarios)


def test_codesign_figure_draws_paired_intervals_and_the_modular_objective(captured, tmp_path):
    from dcgame.theory.codesign import CodesignConfig, run_codesign

    config = CodesignConfig(
        betas=(1.0, 4.0),
        r_s=(0.25, 1.0),
        seeds=(1018, 1019, 1020),
        horizon=100,
        H=40,
        policies=(),
        n_boot=100,
    )
    res = run_codesign(config)
    pt.codesign_figure(res.cells, res.designs, tmp_path / "c")
    (fig,) = captured
    assert_width(fig, pt.TEXT_IN)
    assert_no_text_overlap(fig)
    ax_c, ax_f = fig.axes[0], fig.axes[1]
    assert "paired" in ax_c.get_ylabel() and "J_C" in ax_f.get_ylabel()
    fixed = res.cells[res.cells["schedule"] == "fixed"]
    y = [line.get_ydata() for line in ax_f.get_lines() if line.get_linestyle() == "--"][0]
    np.testing.assert_allclose(np.asarray(y, dtype=float), fixed["J_C_mean"].to_numpy(dtype=float))


def test_the_overlap_check_sees_overlapping_text():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(pt.COLUMN_IN, 2))
    ax.text(0.5, 0.5, "first note")
    ax.text(0.52, 0.5, "second note")
    fig.canvas.draw()
    fig._texts_at_save = _texts(fig)
    with pytest.raises(AssertionError, match="text overlaps"):
        assert_no_text_overlap(fig)
    plt.close(fig)
