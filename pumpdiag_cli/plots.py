"""Figures from results; each function returns a matplotlib Figure and saves nothing."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .units import CHANNELS, INTERNAL_UNITS  # noqa: E402


def _shade_ramps(ax, ramp_spans: Sequence[tuple[int, int]]) -> None:
    for i, (start, stop) in enumerate(ramp_spans):
        ax.axvspan(start, stop, color="0.85", zorder=0, label="fault ramp" if i == 0 else None)


def measurement_figure(steps: np.ndarray, y: np.ndarray, title: str, ramp_spans: Sequence[tuple[int, int]]):
    """The five measured channels of one run over steps."""
    fig, axes = plt.subplots(len(CHANNELS), 1, figsize=(7.5, 8), sharex=True)
    for c, (ax, name) in enumerate(zip(axes, CHANNELS)):
        _shade_ramps(ax, ramp_spans)
        ax.plot(steps, y[:, c], lw=0.7, color="C0")
        ax.set_ylabel(f"{name}\n[{INTERNAL_UNITS[name]}]")
    axes[-1].set_xlabel("step")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def probability_figure(panels: Sequence[tuple[str, np.ndarray]], states: Sequence[str], threshold: float,
                       title: str, ramp_spans: Sequence[tuple[int, int]],
                       switches: Sequence[int | None] | None = None):
    """Figure 5 (and 7–8): probability of each state over steps, one panel per method.

    ``panels`` are (label, p (steps, m)); ``switches`` marks each panel's model-set update.
    """
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 2.0 * len(panels) + 0.6), sharex=True, sharey=True)
    axes = np.atleast_1d(axes)
    for i, (ax, (label, p)) in enumerate(zip(axes, panels)):
        _shade_ramps(ax, ramp_spans)
        for j, state in enumerate(states):
            ax.plot(np.arange(len(p)), p[:, j], lw=1.0, color=f"C{j}", label=state)
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label=f"threshold {threshold:g}")
        if switches is not None and switches[i] is not None:
            ax.axvline(switches[i], color="C3", ls=":", lw=1.2, label="model-set switch")
        ax.set_ylabel("p")
        ax.set_title(label, fontsize=9, loc="left")
        ax.set_ylim(-0.02, 1.02)
    handles, labels = {}, []
    for ax in axes:       # one entry per label, across panels (the switch may be in any)
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    axes[-1].set_xlabel("step")
    fig.suptitle(title, fontsize=10)
    fig.legend([handles[lab] for lab in labels], labels, loc="lower center", ncol=min(len(labels), 6),
               fontsize=7, frameon=False)
    rows = -(-len(labels) // 6)
    fig.tight_layout(rect=(0, 0.025 * rows + 0.01, 1, 1))
    return fig


def sweep_figure(summary: pd.DataFrame):
    """ε_d and ε_i against α_p, median with the 90 % band, one line per fault."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, metric, name in zip(axes, ("eps_d", "eps_i"), ("detection ε_d", "isolation ε_i")):
        for i, (scenario, part) in enumerate(summary.groupby("scenario", sort=False)):
            part = part.sort_values("alpha_p")
            ax.plot(part["alpha_p"], part[f"{metric}_median"], marker=".", color=f"C{i}", label=scenario)
            ax.fill_between(part["alpha_p"], part[f"{metric}_lo"], part[f"{metric}_hi"], color=f"C{i}", alpha=0.15)
        ax.set_xlabel("α_p (1 = plain MM)")
        ax.set_title(f"{name}: median and 90 % band over seeds", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ε")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def tradeoff_figure(summary: pd.DataFrame):
    """Detection speed against false alarms over α_p, one line per fault."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for i, (scenario, part) in enumerate(summary.groupby("scenario", sort=False)):
        part = part.sort_values("alpha_p")
        ax.plot(part["false_alarm_steps_mean"], part["eps_d_median"], marker="o", ms=3, color=f"C{i}", label=scenario)
        for _, row in part.iloc[[0, -1]].iterrows():
            ax.annotate(f"α={row['alpha_p']:g}", (row["false_alarm_steps_mean"], row["eps_d_median"]), fontsize=7)
    ax.set_xlabel("false-alarm steps before onset (mean over seeds)")
    ax.set_ylabel("median ε_d")
    ax.set_title("Detection speed against false alarms over α_p", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def close(fig) -> None:
    plt.close(fig)
