"""The figures of a measurement file's runs (``diagnose --measurements``): which are drawn
(``--figures``), and their builders, which :func:`figurefiles.draw_figures` runs in forked
processes while the command goes on with its tables and the severity filters.

- ``none``: no figure; ``overview``: figure_overview only (every run's held state and alarms);
- ``runs`` (the default): the overview, and figure_run_<run> and severity_run_<run> for the
  first run and the worst one (:func:`worst_run`);
- ``all``: the overview and every run's figures (about a second of CPU per figure)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log
from pumpdiag_cli.commands.run_tables import Batch, fault_names, verdict_method
from pumpdiag_cli.commands.scenarios import FIGURE_TITLES, panels, percentile_words, step_or_none
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import verdict
from pumpdiag_cli.diagnosis.probability import assess
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments.pipeline import methods
from pumpdiag_cli.io import figurefiles, runfolder
from pumpdiag_cli.report import tables

#: ``--figures``' choices, and the default.
FIGURE_CHOICES = ("none", "overview", "runs", "all")
DEFAULT_FIGURES = "runs"
#: What "worst" means, for ``--help`` and the log.
WORST = ("the worst run: the most false-alarm steps (alarms before the true onset) if any run has some, "
         "else the latest isolation of its true fault (never isolated counts as latest), else (no truth "
         "in the file) the most alarm episodes; by the verdict line's method")


def figure_mode(figures: bool | str) -> str:
    """``--figures`` as one of :data:`FIGURE_CHOICES` (True: the default, False: none)."""
    if figures is True:
        return DEFAULT_FIGURES
    if figures is False:
        return "none"
    if figures not in FIGURE_CHOICES:
        raise InputError(f"--figures {figures!r}: choose {', '.join(FIGURE_CHOICES)}")
    return str(figures)


def verdict_rows(config: Config, summaries: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """The verdict method's row of every run (batch by batch, in run order)."""
    method, alpha = verdict_method(config)
    rows = [s[(s["method"] == method) & (s["alpha_p"] == alpha)] for s in summaries]
    return pd.concat(rows, ignore_index=True)


def worst_run(rows: pd.DataFrame) -> int:
    """The index (among ``rows``, :func:`verdict_rows`) of the worst run, as :data:`WORST` says."""
    if "false_alarm_steps" in rows and (rows["false_alarm_steps"].fillna(0) > 0).any():
        return int(np.argmax(rows["false_alarm_steps"].fillna(0).to_numpy()))
    if "eps_i" in rows and "fault" in rows and rows["fault"].astype(bool).any():
        faulty = rows["fault"].astype(bool).to_numpy()
        delay = np.where(faulty, rows["eps_i"].to_numpy(dtype=float), -np.inf)
        return int(np.argmax(np.where(np.isnan(delay), np.inf, delay)))
    episodes = rows["episodes"].to_numpy()
    iso = np.nan_to_num(rows["isolated_step"].to_numpy(dtype=float), nan=-1.0)
    return int(np.lexsort((-np.arange(len(rows)), iso, episodes))[-1])


def chosen_runs(mode: str, rows: pd.DataFrame) -> list[int]:
    """The runs (indices among every run of the file) whose own figures ``mode`` draws."""
    if mode in ("none", "overview") or not len(rows):
        return []
    if mode == "all":
        return list(range(len(rows)))
    return sorted({0, worst_run(rows)})


def _verdict_p(config: Config, d) -> np.ndarray:
    """The verdict method's probabilities (runs, steps, m) of a batch's diagnosis."""
    method, alpha = verdict_method(config)
    return next(pp for m, a, pp in methods(d) if m == method and a == alpha)


def _held(config: Config, p: np.ndarray) -> np.ndarray:
    """The states the verdict holds (runs, steps) on its method's probabilities ``p``."""
    alarm = config.diagnosis.alarm
    return verdict.held_states(assess(p, config.diagnosis.threshold), alarm.confirm_steps, alarm.window,
                               alarm.clear_steps)


def overview_builder(config: Config, batches: Sequence[Batch], title: str):
    """figure_overview's builder: a module-level function and its arguments (picklable, for
    a figure process started before the numbers; its held states are worked out there)."""
    parts = [(_verdict_p(config, b.d), np.where(b.fault.astype(bool), b.onset, -1)) for b in batches]
    ids = [str(r) for b in batches for r in b.run]
    return functools.partial(_draw_overview, config, parts, batches[0].d.states, ids, title)


def _draw_overview(config: Config, parts: list[tuple[np.ndarray, np.ndarray]], states: tuple[str, ...],
                   ids: list[str], title: str):
    from pumpdiag_cli.report.run_plots import overview_figure

    helds = [_held(config, p) for p, _ in parts]
    steps = max(h.shape[1] for h in helds)
    held = np.concatenate([np.pad(h, ((0, 0), (0, steps - h.shape[1])), constant_values=-2) for h in helds])
    alarm = held > 0
    first = np.where(alarm.any(axis=1), np.argmax(alarm, axis=1), -1)
    onset = np.concatenate([o for _, o in parts])
    return overview_figure(held, states, ids, title, names=fault_names(config),
                           first_alarm=first, onset=onset if (onset >= 0).any() else None)


def run_builder(config: Config, b: Batch, i: int, rows: pd.DataFrame, mm: pd.DataFrame | None, y: np.ndarray,
                time_unit: str | None, units: dict[str, str] | None = None):
    """figure_run_<run>'s builder: run ``i`` of batch ``b`` (``rows`` its summary rows, one per
    method; ``mm`` MM's rows of every run with truth, for the run's place among them), as a
    module-level function and the run's own numbers (picklable, as :func:`overview_builder`)."""
    truth = bool(b.fault[i]) and "detection_delay_steps" in rows
    det = rows["detection_delay_steps"] + b.onset[i] if truth else rows["first_alarm_step"]
    iso = rows["isolation_delay_steps"] + b.onset[i] if truth else rows["isolated_step"]
    marks = [{"detection": step_or_none(dv), "isolation": step_or_none(iv)} for dv, iv in zip(det, iso)]
    spans = [(int(b.onset[i]), int(b.onset[i] + b.ramp_steps[i]))] if b.fault[i] else []
    x, xlabel = None, "step"
    if b.time is not None and b.time_labels is not None:   # ISO-8601: seconds from the start
        x, xlabel = b.time[i] - b.time[i, 0], f"seconds since {b.time_labels[i, 0]}"
    elif b.time is not None:
        x, xlabel = b.time[i], f"time [{time_unit}]" if time_unit else "time"
    what = f"true fault {b.fault[i]}" if b.fault[i] else "no truth given"
    if b.fault[i] and mm is not None:   # the run's place among the file's runs of that fault
        same = mm[mm["fault"] == b.fault[i]]
        values = same["eps_d"].to_numpy(dtype=float)
        if len(values) > 1:
            index = int(np.flatnonzero(same["run"].to_numpy() == b.run[i])[0])
            what += f"; among its {len(values)} runs, MM ε_d {percentile_words(values, index)}"
    method = tables.method_label(*verdict_method(config))
    title = (f"{FIGURE_TITLES['figure_run']} {b.run[i]} ({what})\nprobabilities of each state; its channels, "
             f"{method}'s alarms shaded")
    figure = {"names": fault_names(config), "ramp_spans": spans, "marks": marks, "x": x, "xlabel": xlabel,
              "missing": None if b.missing is None else b.missing[i], "units": units}
    return functools.partial(_draw_run, config, panels(b.d, i), b.d.states, _verdict_p(config, b.d)[i:i + 1],
                             title, y, figure)


def _draw_run(config: Config, shown: list, states: tuple[str, ...], p: np.ndarray, title: str, y: np.ndarray,
              figure: dict):
    from pumpdiag_cli.report.run_plots import run_figure

    eps = verdict.episodes(_held(config, p), p)
    episodes = [(int(s), int(e), int(k)) for s, e, k in zip(eps.start, eps.end, eps.state)]
    return run_figure(shown, states, config.diagnosis.threshold, title, y, episodes, **figure)


def file_figures(config: Config, batches: Sequence[Batch], summaries: Sequence[pd.DataFrame],
                 ys: dict[str, np.ndarray], out: Path, log: Log, time_unit: str | None, mode: str,
                 name: str = "the file") -> list[str]:
    """Start drawing a file's figures as ``mode`` says (in forked processes where it can,
    see :func:`figurefiles.draw_figures`); the ids of the runs whose own figures are drawn
    (their severity figures follow the same choice). ``ys`` holds each run's channels
    (steps, 5) by run id."""
    if mode == "none":
        return []
    rows = verdict_rows(config, summaries)
    chosen = chosen_runs(mode, rows)
    ids = [str(r) for b in batches for r in b.run]
    method = tables.method_label(*verdict_method(config))
    figures = [(overview_builder(config, batches, f"{len(ids)} runs of {name}: the state {method} holds, "
                                                   "and its alarms"), "figure_overview")]
    everything = pd.concat(summaries, ignore_index=True)
    mm = everything[everything["method"] == "MM"] if "fault" in everything else None
    offsets = np.cumsum([0] + [len(b.run) for b in batches])
    for k in chosen:
        bi = int(np.searchsorted(offsets, k, side="right") - 1)
        b, i, summary = batches[bi], k - offsets[bi], summaries[bi]
        n_methods = len(summary) // len(b.run)
        y = ys[str(b.run[i])]
        figures.append((run_builder(config, b, i, summary.iloc[i * n_methods:(i + 1) * n_methods], mm, y, time_unit),
                        runfolder.safe_child(out, f"figure_run_{b.run[i]}").name))
    figurefiles.draw_figures(out, figures)
    picked = [ids[k] for k in chosen]
    if mode == "runs" and len(ids) > len(picked):
        log(f"figures: the overview, and the runs {', '.join(picked)} (the first and {WORST.split(':')[0][4:]}); "
            "--figures all draws every run's")
    return picked
