"""Checks of a drawn matplotlib figure's text for the figure tests: no two visible labels overlap,
none leaves the canvas.

:func:`text_boxes` draws the figure (``fig.canvas.draw()``, Agg) and collects the window extent of
every visible, non-empty ``Text`` artist that is drawn: tick labels of the ticks inside the view
(:meth:`matplotlib.axis.Axis._update_ticks`), axis labels, titles, annotations, legend texts and
figure texts. Two tick labels with the same string at the same place (drawn twice, e.g. by
twin axes) count once; any other two texts at one place are an overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    text: str
    x0: float
    y0: float
    x1: float
    y1: float

    def overlaps(self, other: Box, tol: float = 0.5) -> bool:
        return (min(self.x1, other.x1) - max(self.x0, other.x0) > tol
                and min(self.y1, other.y1) - max(self.y0, other.y0) > tol)  # fmt: skip


def _drawn_tick_labels(axis) -> set[int]:
    labels = set()
    for tick in axis._update_ticks():
        for label in (tick.label1, tick.label2):
            if label.get_visible():
                labels.add(id(label))
    return labels


def text_boxes(fig, dpi: float = 200) -> list[Box]:
    """Window extents (pixels) of every drawn, visible, non-empty text of ``fig`` drawn at
    ``dpi`` (default that of :func:`dcgame.plotting.save_figure`: text widths do not scale
    exactly with the resolution)."""
    from matplotlib.text import Text

    fig.set_dpi(dpi)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    drawn_ticks: set[int] = set()
    tick_labels: set[int] = set()
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for axis in ax._axis_map.values():
            drawn_ticks |= _drawn_tick_labels(axis)
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                tick_labels |= {id(tick.label1), id(tick.label2)}
    boxes, seen = [], set()
    for artist in fig.findobj(Text):
        if id(artist) in tick_labels and id(artist) not in drawn_ticks:
            continue
        if artist.axes is not None and not artist.axes.get_visible():
            continue
        if not artist.get_visible() or artist.get_alpha() == 0 or not artist.get_text().strip():
            continue
        ext = artist.get_window_extent(renderer)
        if not (np.all(np.isfinite([ext.x0, ext.x1, ext.y0, ext.y1])) and ext.width > 0 and ext.height > 0):
            continue
        if id(artist) in tick_labels:  # a tick label drawn twice at one place (twin axes) counts once
            key = (artist.get_text(), round(ext.x0), round(ext.y0), round(ext.x1), round(ext.y1))
            if key in seen:
                continue
            seen.add(key)
        boxes.append(Box(artist.get_text(), ext.x0, ext.y0, ext.x1, ext.y1))
    return boxes


def overlapping_texts(fig, tol: float = 1.0, dpi: float = 200) -> list[tuple[str, str]]:
    """The pairs of drawn texts of ``fig`` whose extents overlap by more than ``tol`` pixels."""
    boxes = text_boxes(fig, dpi)
    pairs = []
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            if a.overlaps(b, tol):
                pairs.append((a.text, b.text))
    return pairs


def texts_off_canvas(fig, tol: float = 1.0, dpi: float = 200) -> list[str]:
    """The drawn texts of ``fig`` that reach beyond the figure's edges."""
    boxes = text_boxes(fig, dpi)
    width, height = fig.canvas.get_width_height()
    return [b.text for b in boxes
            if b.x0 < -tol or b.y0 < -tol or b.x1 > width + tol or b.y1 > height + tol]  # fmt: skip


def panel_texts(ax) -> list[str]:
    """The texts written inside an axes (``ax.text`` and annotations)."""
    return [t.get_text() for t in ax.texts if t.get_visible()]
