"""The figures of a measurement file's runs: one overview of every run's held state and alarms
(:func:`overview_figure`), and a run's own figure, its probabilities above its raw channels with
the alarm episodes shaded (:func:`run_figure`). Each returns a matplotlib Figure, saves nothing."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.colors
import matplotlib.patches
import matplotlib.pyplot as plt
import numpy as np

from pumpdiag_cli.report.layout import column_layout
from pumpdiag_cli.report.plots import PALETTE, draw_probabilities, figure_legend, state_style
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS

#: The overview shows at most this many rows; a file with more runs gets one row per group of
#: consecutive runs (each step coloured by the state most of the group's runs held).
OVERVIEW_ROWS = 300
#: Run ids written on the overview's y axis up to this many rows (beyond: about 12 ticks).
LABELLED_ROWS = 40
#: The colour of "unknown" (held −1) and of steps past a shorter run's end.
UNKNOWN_COLOUR, PAST_END = "0.35", "white"
#: Room above the top channel panel for the fault keys written over its spans [in].
KEY_ROOM = 0.14


def _state_label(state: str, names: dict[str, str]) -> str:
    return f"{state} {names[state]}" if names.get(state) else state


def overview_rows(held: np.ndarray, rows: int = OVERVIEW_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """(the rows shown (rows', steps) of held state codes, each row's first run). ``held``
    (runs, steps) holds −1 unknown, 0 … m−1 a state, −2 past the run's end. Up to ``rows``
    runs one row each; beyond, consecutive runs in ``rows`` groups, a step's code the one
    most of the group held (ties: the lower code), a run's end not counted."""
    held = np.asarray(held)
    runs = len(held)
    if runs <= rows:
        return held, np.arange(runs)
    starts = np.linspace(0, runs, rows, endpoint=False).astype(int)
    codes = np.arange(held.min(), held.max() + 1)
    onehot = (held[..., None] == codes).astype(np.int32)                  # (runs, steps, codes)
    counts = np.add.reduceat(onehot, starts, axis=0)                     # (rows, steps, codes)
    counts[..., codes == -2] = 0   # a cell only past every run's end stays −2 (below)
    shown = codes[np.argmax(counts, axis=-1)]
    return np.where(counts.sum(axis=-1) > 0, shown, -2), starts


def overview_figure(held: np.ndarray, states: Sequence[str], run_ids: Sequence[str], title: str, *,
                    names: dict[str, str] | None = None, first_alarm: np.ndarray | None = None,
                    onset: np.ndarray | None = None, xlabel: str = "step"):
    """Every run's held state over steps as one image: runs on the y axis (top: the first),
    steps on x, a colour per state (the probability figures' colours; "unknown" dark grey,
    past a shorter run's end white). ``first_alarm`` (runs,) marks each run's first alarm
    (−1 never), ``onset`` (runs,) the true fault's onset where the file gives it (−1 none).
    Past :data:`OVERVIEW_ROWS` runs, a row stands for a group of consecutive runs."""
    names = names or {}
    held = np.asarray(held)
    shown, starts = overview_rows(held)
    rows, steps = shown.shape
    colours = [PAST_END, UNKNOWN_COLOUR] + [state_style(j)["color"] for j in range(len(states))]
    cmap = matplotlib.colors.ListedColormap(colours)
    norm = matplotlib.colors.BoundaryNorm(np.arange(-2.5, len(states) - 0.5 + 1e-9), cmap.N)
    height = float(np.clip(1.6 + 0.16 * rows, 3.0, 9.0))
    fig, ax = plt.subplots(figsize=(9, height))
    ax.imshow(shown, aspect="auto", interpolation="nearest", cmap=cmap, norm=norm,
              extent=(-0.5, steps - 0.5, rows - 0.5, -0.5))
    group = np.searchsorted(starts, np.arange(len(held)), side="right") - 1   # the row of each run
    handles = [matplotlib.patches.Patch(color=colours[code + 2], label=_state_label(states[code], names)
                                        if code >= 0 else "unknown")
               for code in sorted(set(np.unique(held).tolist()) - {-2})]
    for values, marker, label in ((first_alarm, "|", "first alarm"), (onset, "v", "true onset")):
        if values is None:
            continue
        values = np.asarray(values)
        hit = values >= 0
        if hit.any():
            handles.append(ax.scatter(values[hit], group[hit], marker=marker, s=40 if marker == "|" else 14,
                                      color="k", linewidths=1.2, label=label, zorder=3))
    if rows <= LABELLED_ROWS:
        ax.set_yticks(np.arange(rows), [str(run_ids[i]) for i in starts], fontsize=7)
    else:
        ticks = np.unique(np.linspace(0, rows - 1, 12).astype(int))
        ax.set_yticks(ticks, [str(run_ids[starts[t]]) for t in ticks], fontsize=7)
    ax.set_ylabel("run" if rows == len(held) else f"run (each row {len(held) / rows:.1f} runs on average)")
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=10, loc="left")
    column_layout(fig, [ax], legend=fig.legend(handles=handles, loc="outside right center", fontsize=7,
                                               frameon=False))
    return fig


def run_figure(panels: Sequence[tuple[str, np.ndarray]], states: Sequence[str], threshold: float, title: str,
               y: np.ndarray, episodes: Sequence[tuple[int, int, int]], *, names: dict[str, str] | None = None,
               ramp_spans: Sequence[tuple[int, int]] = (), marks: Sequence[dict] | None = None,
               x: np.ndarray | None = None, xlabel: str = "step", missing: np.ndarray | None = None,
               units: dict[str, str] | None = None):
    """One run: each method's probabilities (as :func:`plots.probability_figure`), then one
    small panel per raw channel of ``y`` (steps, 5) with the alarm ``episodes`` — (first
    step, last step, held state; −1 unknown) of the verdict method — shaded in the state's
    colour and named by fault in the legend and on the top channel panel."""
    names = names or {}
    units = units or INTERNAL_UNITS
    n = len(panels)
    fig, axes = plt.subplots(n + len(CHANNELS), 1, figsize=(8, 1.6 * n + 0.75 * len(CHANNELS) + 0.8), sharex=True)
    draw_probabilities(axes[:n], panels, states, threshold, ramp_spans, names=names, x=x, marks=marks,
                       missing=missing)
    steps = len(y)
    xs = np.arange(steps, dtype=float) if x is None else np.asarray(x, dtype=float)
    edge = np.append(xs, xs[-1] + (xs[-1] - xs[-2] if steps > 1 else 1.0))   # a span covers its last step
    for c, (ax, channel) in enumerate(zip(axes[n:], CHANNELS)):
        ax.plot(xs, y[:, c], lw=0.6, color="0.15")
        ax.set_ylabel(f"{channel}\n[{units.get(channel, '')}]", fontsize=7)
        ax.tick_params(labelsize=7)
        for start, stop, state in episodes:
            key = states[state] if state >= 0 else "unknown"
            colour = state_style(state)["color"] if state >= 0 else UNKNOWN_COLOUR
            ax.axvspan(edge[start], edge[min(stop + 1, steps)], color=colour, alpha=0.25, lw=0, zorder=0,
                       label=f"alarm: {_state_label(key, names)}")
    top = axes[n]
    keyed = len(episodes) <= 30
    if keyed:   # the fault's key on each span (beyond, the legend only)
        for start, stop, state in episodes:
            top.text((edge[start] + edge[min(stop + 1, steps)]) / 2, 1.02, states[state] if state >= 0 else "?",
                     transform=top.get_xaxis_transform(), ha="center", va="bottom", fontsize=6,
                     color=PALETTE[state % len(PALETTE)] if state >= 0 else UNKNOWN_COLOUR)
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(title, fontsize=10)
    legend = figure_legend(fig, axes)
    column_layout(fig, axes, heights=[2.0] * n + [1.0] * len(CHANNELS), legend=legend,
                  above=[0.0] * n + [KEY_ROOM if keyed and episodes else 0.0] + [0.0] * (len(CHANNELS) - 1))
    return fig
