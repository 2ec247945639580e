"""The severity figure of a run (severity_<scenario>.png, severity_run_<run>.png): ŝ with
its band against the truth, and the RUL forecast, each segment labelled with its fault."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pumpdiag_cli.config import Config
from pumpdiag_cli.prognosis.rul import limit_severity, true_end_of_life
from pumpdiag_cli.pump.faults import combined_theta
from pumpdiag_cli.report import tables
from pumpdiag_cli.report.prognosis_table import KNOWN


def _true_rul(true_severity: np.ndarray, limit: float, onset: int) -> np.ndarray:
    """Steps from each step to the true end of life, from onset on; NaN elsewhere."""
    eol = true_end_of_life(true_severity, limit, onset)
    k = np.arange(len(true_severity))
    return np.where((eol >= 0) & (k <= eol) & (k >= onset), eol - k, np.nan).astype(float)


def label_segments(ax, faults: Sequence[str], fault: np.ndarray) -> None:
    """Mark where each segment of reported fault ``fault`` (steps,) (index into ``faults``,
    −1 = none) starts and name its fault."""
    starts = np.flatnonzero((fault >= 0) & np.r_[True, fault[1:] != fault[:-1]])
    for k0 in starts:
        ax.axvline(k0, color="0.5", lw=0.6, ls=":")
        ax.annotate(f" {faults[fault[k0]]}", (k0, 0.98), xycoords=("data", "axes fraction"), va="top",
                    ha="left", fontsize=7, color="0.3")


def severity_figure(config: Config, stage, index: int, true_severity: np.ndarray | None, fault: str | None,
                    title: str, onset: int):
    """ŝ with its band against the truth, and the RUL forecast against the true RUL with the
    α–λ cone, for run ``index``, method: the first SVM-MM (else the first method)."""
    import matplotlib.pyplot as plt

    labels = stage.labels
    main = next((i for i, (m, _) in enumerate(labels) if m == "SVM-MM"), 0)
    rep, fc = stage.rep, stage.fc
    k = np.arange(rep.fault.shape[-1])
    from pumpdiag_cli.report.layout import column_layout

    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.2), sharex=True)
    ax = axes[0]
    for mi, (m, a) in enumerate(labels):
        if mi == main or m == KNOWN:
            continue
        ax.plot(k, rep.est["s"][index, mi], lw=0.8, color=f"C{mi + 2}", label=f"ŝ {tables.method_label(m, a)}")
    name = tables.method_label(*labels[main])
    ax.fill_between(k, rep.est["s_lo"][index, main], rep.est["s_hi"][index, main], color="C0", alpha=0.25,
                    label=f"{config.prognosis.interval:.0%} interval")
    ax.plot(k, rep.est["s"][index, main], color="C0", lw=1.2, label=f"ŝ {name}")
    label_segments(ax, stage.faults, rep.fault[index, main])
    if true_severity is not None:
        ax.plot(k, true_severity, color="k", lw=1.0, ls="--", label="true severity")
    ax.set_ylabel("severity s")
    ax.legend(fontsize=7, ncol=3, loc="upper left")
    ax.set_title(title, fontsize=9, loc="left")
    ax = axes[1]
    med, lo, hi = (np.where(np.isfinite(a), a, np.nan) for a in (fc.median[index, main], fc.lo[index, main],
                                                                  fc.hi[index, main]))
    if true_severity is not None and fault is not None:
        limit = rep.limit[index, main][np.isfinite(rep.limit[index, main])]
        lim = float(limit[0]) if len(limit) else limit_severity(config, np.zeros(4), combined_theta(config, (fault,)))
        rul = _true_rul(true_severity, lim, onset)
        alpha = config.prognosis.alpha
        ax.fill_between(k, (1 - alpha) * rul, (1 + alpha) * rul, color="0.8", label=f"α cone (±{alpha:g})")
        ax.plot(k, rul, color="k", ls="--", lw=1.0, label="true RUL")
        eol = true_end_of_life(true_severity, lim, onset)
        if eol > onset:
            ax.axvline(onset + config.prognosis.lam * (eol - onset), color="C3", ls=":", lw=1.0, label="t_λ")
    ax.fill_between(k, lo, hi, color="C0", alpha=0.25, label=f"{config.prognosis.interval:.0%} interval")
    ax.plot(k, med, color="C0", lw=1.2, label=f"RUL {name}")
    shown = [1.0, *med[np.isfinite(med)]]
    if true_severity is not None and fault is not None and np.isfinite(rul).any():
        shown.append(np.nanmax(rul))
    ax.set_ylim(0, min(max(shown) * 1.15, 4 * config.schedule.ramp_steps))
    ax.set_ylabel("RUL [steps]")
    ax.set_xlabel("step")
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    column_layout(fig, axes)
    return fig
