"""Fixed margins for a column of panels, worked out from the figure's own texts: each axes is
placed once, before the figure is drawn, with room for its tick labels, axis labels and
title, the figure's title on top and a figure legend on the right.

This is what matplotlib's constrained layout finds for such a figure, without its cost:
constrained layout draws the whole figure once more (rendering off) and takes every artist's
tight box twice, which was half of a run figure's drawing time. Here only the texts at the
panels' edges are measured (their layouts are cached for the draw that follows).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import matplotlib

#: Space kept at the figure's edges and between a panel's decorations and its neighbour [in].
PAD = 0.06
#: Space between the panels and a figure legend on the right [in].
LEGEND_GAP = 0.1


def _inches(fig, extent) -> tuple[float, float]:
    return extent.width / fig.dpi, extent.height / fig.dpi


def _text_size(fig, renderer, text) -> tuple[float, float]:
    """(width, height) of a Text artist in inches; (0, 0) if it shows nothing."""
    if text is None or not text.get_visible() or not text.get_text():
        return 0.0, 0.0
    return _inches(fig, text.get_window_extent(renderer))


def _tick_label_size(fig, renderer, axis, which: str) -> tuple[float, float]:
    """The widest and tallest tick label ``axis`` draws (label1 or label2), in inches, and
    the ticks' length and pad; (0, 0) where it draws none."""
    ticks = axis._update_ticks()   # the ticks the draw will use: made once, reused there
    width = height = 0.0
    for tick in ticks:
        label = tick.label1 if which == "1" else tick.label2
        w, h = _text_size(fig, renderer, label)
        width, height = max(width, w), max(height, h)
    if not width:
        return 0.0, 0.0
    tick = ticks[0]
    outside = (tick.get_tick_padding() + tick.get_pad()) / 72   # tick length out + pad, points
    return width + outside, height + outside


def _panel_margins(fig, renderer, ax) -> dict[str, float]:
    """What ``ax`` draws outside its frame on each side, in inches."""
    ytick_w, _ = _tick_label_size(fig, renderer, ax.yaxis, "1")
    _, xtick_h = _tick_label_size(fig, renderer, ax.xaxis, "1")
    ylabel_w, _ = _text_size(fig, renderer, ax.yaxis.label)
    _, xlabel_h = _text_size(fig, renderer, ax.xaxis.label)
    title_h = max(_text_size(fig, renderer, t)[1] for t in (ax.title, ax._left_title, ax._right_title))
    left = ytick_w + (ylabel_w + ax.yaxis.labelpad / 72 if ylabel_w else 0.0)
    bottom = xtick_h + (xlabel_h + ax.xaxis.labelpad / 72 if xlabel_h else 0.0)
    top = title_h + matplotlib.rcParams["axes.titlepad"] / 72 if title_h else 0.0
    # a tick formatter's offset or power of ten ("1e4"): the y axis's over the panel, the x axis's under it
    top = max(top, _text_size(fig, renderer, ax.yaxis.get_offset_text())[1] + PAD / 2)
    x_offset = _text_size(fig, renderer, ax.xaxis.get_offset_text())[1]
    if x_offset:
        bottom = max(bottom, xtick_h + x_offset + PAD / 2)
    return {"left": left, "bottom": bottom, "top": top}


def column_layout(fig, axes: Sequence, heights: Sequence[float] | None = None,
                  above: Sequence[float] | None = None, legend=None) -> None:
    """Place ``axes`` (top to bottom, sharing the figure's width) with fixed margins: heights
    in proportion to ``heights``, each panel's title and tick labels clear of its neighbours,
    ``above`` extra inches over some panels (texts drawn above their frame), the figure's
    suptitle on top and ``legend`` (a figure legend; it is placed here) on the right. Call
    once every artist is made; the figure must have no layout engine."""
    grid_layout(fig, [[ax] for ax in axes], heights, above, legend)


def grid_layout(fig, rows: Sequence[Sequence], heights: Sequence[float] | None = None,
                above: Sequence[float] | None = None, legend=None, legend_side: str = "right") -> None:
    """:func:`column_layout` for a grid of panels: ``rows`` of axes (equal widths; an
    invisible axes takes its place but no room), ``heights`` and ``above`` per row, a figure
    ``legend`` on the right or (``legend_side`` "bottom") under the panels."""
    renderer = fig.canvas.get_renderer()
    width, height = fig.get_size_inches()
    rows = [list(row) for row in rows]
    n_cols = max(len(row) for row in rows)
    heights = list(heights) if heights is not None else [1.0] * len(rows)
    above = list(above) if above is not None else [0.0] * len(rows)
    none = {"left": 0.0, "bottom": 0.0, "top": 0.0}
    margins = [[_panel_margins(fig, renderer, ax) if ax.get_visible() else none for ax in row] for row in rows]
    top = PAD
    suptitle = getattr(fig, "_suptitle", None)
    title_w, title_h = _text_size(fig, renderer, suptitle)
    if title_w > width - 2 * PAD:   # wider than the figure: wrapped, not cut at both edges
        text = suptitle.get_text()
        chars = max(20, int(max(map(len, text.split("\n"))) * (width - 2 * PAD) / title_w))
        suptitle.set_text("\n".join(textwrap.fill(line, chars) for line in text.split("\n")))
        title_h = _text_size(fig, renderer, suptitle)[1]
    if title_h:
        suptitle.set_y(1 - PAD / height)
        suptitle.set_verticalalignment("top")
        top += title_h + PAD
    right, bottom = width - PAD, PAD
    if legend is not None:
        legend_w, legend_h = _inches(fig, legend.get_window_extent(renderer))
        if legend_side == "bottom":
            legend.set_loc("lower center")
            legend.set_bbox_to_anchor((0.5, PAD / height), transform=fig.transFigure)
            bottom += legend_h + PAD
        else:
            legend.set_loc("center right")   # its right edge at the anchor
            legend.set_bbox_to_anchor((1 - PAD / width, 0.5), transform=fig.transFigure)
            right -= legend_w + LEGEND_GAP
    lefts = [max((m[j]["left"] for m in margins if j < len(m)), default=0.0) for j in range(n_cols)]
    left = PAD + lefts[0]
    col_gaps = [0.0] + [PAD + w for w in lefts[1:]]
    col_w = (right - left - sum(col_gaps)) / n_cols
    tops = [max(m["top"] for m in row) for row in margins]
    bottoms = [max(m["bottom"] for m in row) for row in margins]
    gaps = [tops[0] + above[0]] + [b + PAD + t + extra for b, t, extra in zip(bottoms, tops[1:], above[1:])]
    bottom += bottoms[-1] + PAD
    free = height - top - bottom - sum(gaps)
    unit = max(free, 0.1 * height) / sum(heights)
    y = height - top
    for row, gap, h in zip(rows, gaps, heights):
        y -= gap + h * unit
        x = left
        for j, ax in enumerate(row):
            x += col_gaps[j]
            ax.set_position([x / width, y / height, col_w / width, h * unit / height])
            x += col_w
