"""The severity outputs of a measurement file's runs (``diagnose --measurements``):
:data:`SEVERITY_RUNS` runs at a time, their filters in a background thread ahead of use,
severity.csv streamed block by block in the order one table of all runs would have, and
prognosis.csv / .md where the file gives the truth. The stages, tables, metrics and figures
are :mod:`.severity`'s, as for the simulated scenarios."""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, quiet
from pumpdiag_cli.commands.severity import (
    SeverityResult,
    Stage,
    block_diagnosis,
    filter_single,
    filtered_stage,
    run_truth,
    severity_figure,
    severity_summary,
    stage_metrics,
    stage_parts,
    subset_stage,
    write_prognosis,
)
from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.pipeline import Diagnosis, diagnose, methods, single_model_set
from pumpdiag_cli.filters.timestep import relative_dt
from pumpdiag_cli.io import figurefiles, runfolder, tablefiles
from pumpdiag_cli.report import tables
from pumpdiag_cli.report.held_severity import held_estimates
from pumpdiag_cli.report.prognosis_table import summarise

#: Runs of a measurement file whose severity is estimated, tabled and written at a time:
#: bounds the memory (the filters' outputs, the reports and severity.csv's rows of a block).
SEVERITY_RUNS = 500


class RunFilters:
    """The severity stages of a measurement file's runs, :data:`SEVERITY_RUNS` runs at a
    time. The filters (what each method reports, and the compiled IMM, which releases the
    GIL) run in a background thread ahead of their use: started before ``diagnose`` writes
    probabilities.csv, the first ``ahead`` blocks are filtered beside that, and each later
    one beside the tabling of those before; the reports and forecasts are picked here, as
    each block is used. A block's filters are small (the rows some method reports, ~25 MB
    per 500 runs), so ``ahead`` of them wait at most. Runs of equal length form one batch
    (their :class:`Diagnosis` from ``diagnosed`` if there, else diagnosed here)."""

    def __init__(self, config: Config, models: dict[str, Any], runs: Sequence,
                 diagnosed: Sequence[tuple[Sequence[str], Diagnosis]] = (), ahead: int = 8,
                 block_runs: int | None = None):
        from concurrent.futures import ThreadPoolExecutor

        block_runs = block_runs or SEVERITY_RUNS
        model_set = single_model_set(config)
        self.config = config
        self.batches = []      # (members, y, d)
        self.dts = []          # each batch's Δt in nominal steps (the time column), None = steps
        by_length: dict[int, list[int]] = {}
        for i, run in enumerate(runs):
            by_length.setdefault(len(run.y), []).append(i)
        for members in by_length.values():
            y = np.stack([runs[i].y for i in members])
            names = [runs[i].run for i in members]
            times = [runs[i].time for i in members]
            dt = relative_dt(np.stack(times))[0] if all(t is not None for t in times) else None
            d = next((dd for ids, dd in diagnosed if list(map(str, ids)) == names), None)
            if d is None:
                d = diagnose(config, y, model_set, models[model_set.key], config.diagnosis.alpha_p, dt=dt)
            self.batches.append((members, y, d))
            self.dts.append(dt)
        self.plan = [(b, lo, min(lo + block_runs, len(members)))
                     for b, (members, _, _) in enumerate(self.batches) for lo in range(0, len(members), block_runs)]
        self.ahead = max(1, ahead)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="severity")
        self._futures = {i: self._submit(i) for i in range(min(self.ahead, len(self.plan)))}

    def _submit(self, i: int):
        b, lo, hi = self.plan[i]
        _, y, d = self.batches[b]
        dt = None if self.dts[b] is None else self.dts[b][lo:hi]
        return self._pool.submit(filter_single, self.config, y[lo:hi], block_diagnosis(d, slice(lo, hi)), None, dt)

    def __iter__(self) -> Iterator[tuple[int, np.ndarray, Stage]]:
        """(batch, the block's rows in it, its Stage), in the order of the runs."""
        try:
            for i, (b, lo, hi) in enumerate(self.plan):
                if i + self.ahead < len(self.plan):
                    self._futures[i + self.ahead] = self._submit(i + self.ahead)
                filtered = self._futures.pop(i).result()
                if i == len(self.plan) - 1:   # the last block filtered: the idle thread ends now, so that
                    self.close(wait=True)     # this block's figures may fork while its rows are written
                yield b, np.arange(lo, hi), filtered_stage(self.config, filtered)
        finally:
            self.close()

    def close(self, wait: bool = False) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=True)


class SeverityBlocks:
    """Each block of a measurement file's runs, as :class:`RunFilters` delivers it: iterating
    yields (batch, [(method index, severity rows)]) in batch order, and meanwhile gathers the
    metrics of each group of runs that share fault, onset and severity path (usually all runs
    of one fault; each block contributes its rows to its groups) and each run's final
    estimates. With ``out``, the severity figures of the runs ``figure_runs`` names (by
    ``Run.run``; None: the first :data:`MAX_RUN_FIGURES`) are made ready as their blocks
    pass, in :attr:`figures` as (builder, stem) pairs, and started (:meth:`draw`, forked by
    :func:`figurefiles.draw_figures`) as soon as the filters' thread is done: with the last
    block, before its rows are written."""

    def __init__(self, config: Config, runs: Sequence, filters: RunFilters, out: Path | None = None,
                 figure_runs: Collection[str] | None = None):
        self.config, self.runs, self.filters, self.out = config, runs, filters, out
        self.figure_runs = None if figure_runs is None else {str(r) for r in figure_runs}
        self.figures: list[tuple[Callable[[], Any], str]] = []
        self.groups: dict[tuple, list] = {}   # (batch, fault, onset, path) → [scenario, fault, onset, path, parts]
        self.per_run: dict[str, dict[str, Any]] = {}
        self.held: dict = {}      # held_estimates of every run × method × fault
        faults = single_model_set(config).states[1:]
        self.has_truth = any(run_truth(r, faults)[0] is not None for r in runs)   # the truth columns, in every block
        self.drawn = 0

    def __iter__(self) -> Iterator[tuple[int, list[tuple[int, pd.DataFrame]]]]:
        config, runs, filters = self.config, self.runs, self.filters
        for b, rows, stage in filters:
            members, y, d = filters.batches[b]
            block = [members[r] for r in rows]
            length = y.shape[1]
            names = [runs[i].run for i in block]
            times = np.stack([runs[i].time if runs[i].time is not None else np.arange(length, dtype=float)
                              for i in block])
            dts = np.median(np.diff(times, axis=1), axis=1) if length > 1 else np.ones(len(block))
            truths = [run_truth(runs[i], stage.faults) for i in block]
            sev = np.stack([runs[i].ramp if f is not None else np.full(length, np.nan)
                            for i, (f, _) in zip(block, truths)])
            seeds = [runs[i].seed for i in block]
            parts = stage_parts(stage, names, seeds, times, dts, sev if self.has_truth else None,
                                [f for f, _ in truths], np.array([o for _, o in truths]))
            for _, part in parts:   # each run's last row (a method's rows come run by run, step by step)
                self.held.update(held_estimates(config, part))
                run, seed = part["run"].to_numpy(), part["seed"].to_numpy()
                last = np.flatnonzero(np.append((run[1:] != run[:-1]) | (seed[1:] != seed[:-1]), True))
                for key, value in severity_summary(part.iloc[last]).items():
                    self.per_run.setdefault(key, {}).update(value)
            mine: dict[tuple, list[int]] = {}
            for row, (fault, onset) in enumerate(truths):
                if fault is not None:
                    mine.setdefault((b, fault, onset, sev[row].tobytes()), []).append(row)
            for key, part_rows in mine.items():
                part_rows = np.asarray(part_rows)
                group = self.groups.setdefault(key, [key[1], key[1], key[2], sev[part_rows[0]], []])   # named by fault
                probs = {tables.method_label(m, a): p[rows[part_rows], :, d.states.index(key[1])]
                         for m, a, p in methods(d)}
                group[4].append((stage_metrics(config, subset_stage(stage, part_rows), probs, key[1], group[3], key[2],
                                               group[0], [seeds[r] for r in part_rows]), len(part_rows)))
            if self.out is not None:
                self._figures(stage, block, truths, sev)
            yield b, parts

    def _figures(self, stage: Stage, block: list[int], truths: list, sev: np.ndarray) -> None:
        from pumpdiag_cli.commands.scenarios import MAX_RUN_FIGURES

        for row, i in enumerate(block):
            run = self.runs[i].run
            if self.figure_runs is None and self.drawn >= MAX_RUN_FIGURES:
                break
            if self.figure_runs is not None and str(run) not in self.figure_runs:
                continue
            fault, onset = truths[row]
            one = subset_stage(stage, np.array([row]))   # the run's own rows: small, kept until drawn
            self.figures.append((functools.partial(severity_figure, self.config, one, 0, sev[row] if fault else None,
                                                   fault, f"Severity and RUL, run {run}", onset),   # picklable
                                 runfolder.safe_child(self.out, f"severity_run_{run}").name))
            self.drawn += 1
        if figurefiles.can_fork():   # the filters' thread has ended (the last block): drawn beside the writing
            self.draw()

    def draw(self) -> None:
        """Start drawing the severity figures made ready so far (:func:`figurefiles.draw_figures`)."""
        figurefiles.draw_figures(self.out, self.figures)
        self.figures = []

    def metrics(self) -> list[pd.DataFrame]:
        """The per-run prognostic metrics of each group (once every block has passed)."""
        return [_method_major(g[4]) for g in self.groups.values()]


def run_outputs(config: Config, models: dict[str, Any], runs: Sequence, out: Path, log: Log,
                figures: bool = True, diagnosed: Sequence[tuple[Sequence[str], Diagnosis]] = (),
                fmt: str = "csv", filters: RunFilters | None = None,
                figure_runs: Collection[str] | None = None) -> SeverityResult:
    """Measurement files: each run's severity reports (severity.csv, written block by block
    as :class:`RunFilters` delivers them), and metrics where the file gives ``true_state``
    and ``ramp`` (prognosis.csv / .md). ``diagnosed`` holds (run ids, Diagnosis) pairs that
    ``diagnose`` already computed; a batch of the same runs is not filtered again."""
    filters = filters if filters is not None else RunFilters(config, models, runs, diagnosed)
    blocks = SeverityBlocks(config, runs, filters, out if figures else None, figure_runs)
    # severity.csv is method-major, as one stage_frame of a batch's runs gives it
    tablefiles.write_table_blocks(out, "severity", _method_major_rows(iter(blocks), len(filters.plan), out), fmt)
    if blocks.figures:   # those not started with their block (the filters' thread has ended by now)
        blocks.draw()
    return write_prognosis(config, out, blocks.metrics(), blocks.per_run, blocks.held, unit="runs")


def severity_frames(config: Config, models: dict[str, Any], runs: Sequence,
                    diagnosed: Sequence[tuple[Sequence[str], Diagnosis]] = ()
                    ) -> tuple[pd.DataFrame, pd.DataFrame | None, dict[str, dict[str, Any]]]:
    """What :func:`run_outputs` writes, in memory and without figures: severity.csv's rows
    (method-major within each batch, as there), prognosis.csv's summary (None without true
    severities) and each run's final estimates."""
    filters = RunFilters(config, models, runs, diagnosed)
    blocks = SeverityBlocks(config, runs, filters)
    parts = [(b, mi, k, part) for k, (b, block) in enumerate(blocks) for mi, part in block]
    ordered = [part for *_, part in sorted(parts, key=lambda t: t[:3])]
    frame = pd.concat(ordered, ignore_index=True) if ordered else pd.DataFrame()
    metrics = blocks.metrics()
    return frame, summarise(pd.concat(metrics, ignore_index=True), "runs") if metrics else None, blocks.per_run


def _method_major_rows(blocks: Iterator[tuple[int, list[tuple[int, pd.DataFrame]]]], n_blocks: int,
                       folder: Path) -> Iterator[pd.DataFrame]:
    """A batch's rows method by method when they come block by block (``blocks`` yields
    (batch, [(method index, rows)]) in batch order). With one block they pass through;
    otherwise each method's rows wait in an unnamed temporary file in ``folder`` (pickled
    frames: dtypes kept; gone when closed, or if the process dies) until the batch's last
    block, and are read back in method order."""
    import contextlib
    import pickle
    import tempfile

    if n_blocks == 1:
        for _, parts in blocks:
            yield from (part for _, part in parts)
        return
    files: dict[int, Any] = {}
    opened = contextlib.ExitStack()

    def flush() -> Iterator[pd.DataFrame]:
        for mi in sorted(files):
            fh = files.pop(mi)
            with fh:
                fh.seek(0)
                while True:
                    try:
                        yield pickle.load(fh)
                    except EOFError:
                        break

    with opened:   # every file closed, also when the writer stops early
        batch = None
        for b, parts in blocks:
            if b != batch:
                yield from flush()
                batch = b
            for mi, part in parts:
                if mi not in files:
                    files[mi] = opened.enter_context(tempfile.TemporaryFile(dir=folder))  # noqa: SIM115
                pickle.dump(part, files[mi], protocol=pickle.HIGHEST_PROTOCOL)
        yield from flush()


def _method_major(parts: list[tuple[pd.DataFrame, int]]) -> pd.DataFrame:
    """A group's metrics from its blocks, as one :func:`stage_metrics` of all its runs gives
    them: method by method, each with every run in order."""
    frame = pd.concat([f for f, _ in parts], ignore_index=True)
    method = np.concatenate([np.repeat(np.arange(len(f) // n), n) for f, n in parts])
    return frame.iloc[np.argsort(method, kind="stable")].reset_index(drop=True)


def start_filters(config: Config, models: dict[str, Any], runs: Sequence,
                  diagnosed: Sequence[tuple[Sequence[str], Diagnosis]] = ()) -> RunFilters | None:
    """Start the severity filters of measured ``runs`` in the background (for
    :func:`run_severity` to collect); None when the severity outputs are off."""
    if not config.prognosis.write:
        return None
    return RunFilters(config, models, runs, diagnosed)


def file_severity(config: Config, models: dict[str, Any], out: Path, log: Log = quiet, *, runs: Sequence,
                  figures: bool = True, fmt: str = "csv", diagnosed: Sequence[tuple[Sequence[str], Diagnosis]] = (),
                  filters: RunFilters | None = None, figure_runs: Collection[str] | None = None
                  ) -> SeverityResult | None:
    """What ``diagnose --measurements`` calls once at its end: the severity outputs of the
    measured ``runs`` (their ``filters`` if :func:`start_filters` started them). Returns the
    prognosis table and the per-run final estimates; None when turned off."""
    if not config.prognosis.write:
        return None
    log(f"estimating severity and RUL on {len(runs)} measured run(s)")
    return run_outputs(config, models, runs, out, log, figures, diagnosed, fmt, filters, figure_runs)
