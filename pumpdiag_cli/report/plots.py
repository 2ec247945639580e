"""Figures from results; each function returns a matplotlib Figure and saves nothing. Each is
laid out when it is made, with fixed margins worked out from its texts
(:mod:`pumpdiag_cli.report.layout`): no layout engine runs when it is saved, no
``tight_layout`` pass."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pumpdiag_cli.report.layout import column_layout, grid_layout  # noqa: E402
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS  # noqa: E402

#: Okabe & Ito's colour-blind-safe palette (no red–green pair): blue, orange, sky blue,
#: bluish green, reddish purple, vermillion, yellow; S0 gets blue.
PALETTE = ("#0072B2", "#E69F00", "#56B4E9", "#009E73", "#CC79A7", "#D55E00", "#F0E442")
#: How far the log-odds axis reaches: p in [1e-3, 1 − 1e-3]; values beyond are drawn at the edge.
P_EDGE = 1e-3


def state_style(j: int) -> dict:
    """Colour and line style of the j-th state; past the palette, dashed."""
    return {"color": PALETTE[j % len(PALETTE)], "ls": "-" if j < len(PALETTE) else "--"}


def _at(x: np.ndarray, step: float) -> float:
    """The x position of a step (a time axis may not be uniform); steps past the end clip."""
    return float(x[int(min(max(step, 0), len(x) - 1))])


def _shade_ramps(ax, ramp_spans: Sequence[tuple[int, int]], x: np.ndarray | None = None) -> None:
    for i, (start, stop) in enumerate(ramp_spans):
        lo, hi = (start, stop) if x is None else (_at(x, start), _at(x, stop))
        ax.axvspan(lo, hi, color="0.88", zorder=0, label="fault ramp" if i == 0 else None)


def measurement_figure(steps: np.ndarray, y: np.ndarray, title: str, ramp_spans: Sequence[tuple[int, int]]):
    """The five measured channels of one run over steps."""
    fig, axes = plt.subplots(len(CHANNELS), 1, figsize=(7.5, 8), sharex=True)
    for c, (ax, name) in enumerate(zip(axes, CHANNELS)):
        _shade_ramps(ax, ramp_spans)
        ax.plot(steps, y[:, c], lw=0.7, color=PALETTE[0])
        ax.set_ylabel(f"{name}\n[{INTERNAL_UNITS[name]}]")
    axes[-1].set_xlabel("step")
    fig.suptitle(title)
    column_layout(fig, axes)
    return fig


#: Line styles of the marks on each panel (black or grey, never a state's colour).
MARKS = {"detection": {"color": "k", "ls": ":", "lw": 1.3},
         "isolation": {"color": "k", "ls": "-.", "lw": 1.1},
         "detection 2": {"color": "0.25", "ls": ":", "lw": 1.3},
         "isolation 2": {"color": "0.25", "ls": "-.", "lw": 1.1},
         "switch": {"color": "0.45", "ls": "--", "lw": 1.3}}


MARK_LABELS = {"detection": "detection (S0 below threshold)", "isolation": "isolation (a fault above it)",
               "detection 2": "second fault detected (F below threshold)",
               "isolation 2": "second fault isolated (F+G above it)"}


def probability_figure(panels: Sequence[tuple[str, np.ndarray]], states: Sequence[str], threshold: float,
                       title: str, ramp_spans: Sequence[tuple[int, int]],
                       switches: Sequence[int | None] | None = None, *,
                       names: dict[str, str] | None = None, x: np.ndarray | None = None, xlabel: str = "step",
                       marks: Sequence[dict[str, int | None]] | None = None, missing: np.ndarray | None = None):
    """Figure 5 (and 7–8): probability of each state over steps, one panel per method.

    ``panels`` are (label, p (steps, m)). The y axis is log-odds, so the detection (S0 falling
    from its floor-capped 0.96 below a 0.95 threshold) is as visible as an isolation. Keyword
    options: ``names`` (state → fault name, in the legend), ``x`` (the time of each step,
    else steps), ``marks`` (per panel: {"detection": step, "isolation": step}, None = never),
    ``switches`` (each panel's model-set update step), ``missing`` (steps with missing
    channels, ticked under each panel).
    """
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 1.9 * len(panels) + 0.6), sharex=True, sharey=True)
    axes = np.atleast_1d(axes)
    draw_probabilities(axes, panels, states, threshold, ramp_spans, switches, names=names, x=x, marks=marks,
                       missing=missing)
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(title, fontsize=10)
    column_layout(fig, axes, legend=figure_legend(fig, axes))
    return fig


def draw_probabilities(axes, panels: Sequence[tuple[str, np.ndarray]], states: Sequence[str], threshold: float,
                       ramp_spans: Sequence[tuple[int, int]], switches: Sequence[int | None] | None = None, *,
                       names: dict[str, str] | None = None, x: np.ndarray | None = None,
                       marks: Sequence[dict[str, int | None]] | None = None, missing: np.ndarray | None = None) -> None:
    """:func:`probability_figure`'s panels, drawn into ``axes`` (one per panel)."""
    names = names or {}
    steps = len(panels[0][1])
    xs = np.arange(steps) if x is None else np.asarray(x, dtype=float)
    # about 6 steps on the (shared) x axis: each tick is made once per panel, the drawing's largest part
    axes[0].xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
    for i, (ax, (label, p)) in enumerate(zip(axes, panels)):
        _shade_ramps(ax, ramp_spans, None if x is None else xs)
        for j, state in enumerate(states):
            name = names.get(state)
            ax.plot(xs, np.clip(p[:, j], P_EDGE, 1 - P_EDGE), lw=1.0, label=f"{state} {name}" if name else state,
                    **state_style(j))
        ax.axhline(threshold, color="0.35", ls="--", lw=0.8, label=f"threshold {threshold:g}")
        if switches is not None and switches[i] is not None:
            ax.axvline(_at(xs, switches[i]), label="model-set switch (first fault isolated)", **MARKS["switch"])
        for kind, step in (marks[i] if marks is not None else {}).items():
            if step is not None and step >= 0:
                ax.axvline(_at(xs, step), label=MARK_LABELS[kind], **MARKS[kind])
        if missing is not None and missing.any():
            ax.vlines(xs[missing], 0, 0.06, transform=ax.get_xaxis_transform(), color="0.3", lw=0.8,
                      label="missing data")
        ax.set_yscale("logit")
        ax.set_ylim(P_EDGE, 1 - P_EDGE)
        ax.set_yticks([0.01, 0.1, 0.5, threshold, 0.99])
        ax.set_yticklabels(["0.01", "0.1", "0.5", f"{threshold:g}", "0.99"], fontsize=7)
        # no minor ticks: unlabelled on a logit axis they crowd its ends, and were a third of a figure's drawing
        ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_ylabel("p (log-odds)", fontsize=8)
        ax.set_title(label, fontsize=9, loc="left")


def figure_legend(fig, axes):
    """One legend entry per label across ``axes`` (a mark may be in any), in one column to
    the right of the panels (the layout makes room: entries never wrap, whatever the fault
    names); the Legend."""
    handles, labels = {}, []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    return fig.legend([handles[lab] for lab in labels], labels, loc="outside right center", fontsize=7,
                      frameon=False)


def _fault_colour(i: int) -> str:
    """The i-th fault's colour, as in the probability figures (S0 takes the first)."""
    return PALETTE[(i + 1) % len(PALETTE)]


def sweep_figure(summary: pd.DataFrame):
    """ε_d and ε_i against α_p, median with the 90 % band, one line per fault."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, metric, name in zip(axes, ("eps_d", "eps_i"), ("detection ε_d", "isolation ε_i")):
        for i, (scenario, part) in enumerate(summary.groupby("scenario", sort=False)):
            part = part.sort_values("alpha_p")
            ax.plot(part["alpha_p"], part[f"{metric}_median"], marker=".", color=_fault_colour(i), label=scenario)
            ax.fill_between(part["alpha_p"], part[f"{metric}_lo"], part[f"{metric}_hi"], color=_fault_colour(i),
                            alpha=0.15)
        ax.set_xlabel("α_p (1 = plain MM)")
        ax.set_title(f"{name}: median and 90 % band over seeds", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ε")
    axes[0].legend(fontsize=8)
    grid_layout(fig, [axes])
    return fig


def tradeoff_figure(summary: pd.DataFrame):
    """Detection speed against false alarms over α_p, one line per fault."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for i, (scenario, part) in enumerate(summary.groupby("scenario", sort=False)):
        part = part.sort_values("alpha_p")
        ax.plot(part["false_alarm_steps_mean"], part["eps_d_median"], marker="o", ms=3, color=_fault_colour(i), label=scenario)
        for _, row in part.iloc[[0, -1]].iterrows():
            ax.annotate(f"α={row['alpha_p']:g}", (row["false_alarm_steps_mean"], row["eps_d_median"]), fontsize=7)
    ax.set_xlabel("false-alarm steps before onset (mean over seeds)")
    ax.set_ylabel("median ε_d")
    ax.set_title("Detection speed against false alarms over α_p", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    column_layout(fig, [ax])
    return fig


def close(fig) -> None:
    plt.close(fig)
