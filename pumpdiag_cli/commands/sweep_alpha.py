"""`pumpdiag sweep-alpha`: Monte Carlo over seeds for every fault × α_p."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pumpdiag_cli.commands.common import Log, must_train, quiet, sweep_svm
from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import figurefiles, manifests, runfolder, tablefiles
from pumpdiag_cli.sweeps import backends
from pumpdiag_cli.sweeps import engine as chunks
from pumpdiag_cli.sweeps.plan_settings import AlphaSweepSettings

if TYPE_CHECKING:   # pandas and matplotlib are imported where used: the workers need neither
    import numpy as np
    import pandas as pd

#: What a worker imports as it starts (while the parent trains the SVM).
WORKER_MODULES = ("numba", "pumpdiag_cli.experiments.pipeline", "pumpdiag_cli.diagnosis.svm")


def parse_alphas(text: str | None, config: Config) -> list[float]:
    """``start:stop:step`` (inclusive) or a comma list; default: the config's sweep grid."""
    from pumpdiag_cli.config import alpha_grid

    if text is None:
        s = config.sweep
        return alpha_grid(s.start, s.stop, s.step)
    from pumpdiag_cli.config import grid_problem

    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            problem = grid_problem(start, stop, step)
            if problem:   # checked before the grid is built: 0:1:1e-9 would fill the memory
                raise InputError(f"--alphas {text!r}: {problem}")
            values = alpha_grid(start, stop, step)
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--alphas {text!r}: expected start:stop:step (like 0.90:1.00:0.005) or a list like 0.95,0.98,1") from None
    bad = [v for v in values if not (0.0 <= v <= 1.0)]
    if not values or bad:
        raise InputError(f"--alphas {text!r}: every α_p must lie in [0, 1]" + (f" (got {bad[0]:g})" if bad else ""))
    return sorted(set(values))


def sweep_summary_md(summary: pd.DataFrame) -> str:
    from pumpdiag_cli.report import tables

    rows = []
    for r in summary.itertuples():
        rows.append([r.scenario, f"{r.alpha_p:g}",
                     tables.fmt_interval(r.eps_d_median, r.eps_d_lo, r.eps_d_hi, 0, r.seeds),
                     f"{r.eps_d_never / r.seeds:.0%}",
                     tables.fmt_interval(r.eps_i_median, r.eps_i_lo, r.eps_i_hi, 0, r.seeds),
                     f"{r.eps_i_never / r.seeds:.0%}",
                     f"{r.false_alarm_steps_mean:.2f}", f"{r.wrong_isolation_steps_mean:.1f}"])
    return tables.markdown_table(["fault", "α_p", "ε_d median [90 %]", "never detected", "ε_i median [90 %]",
                                  "never isolated", "false-alarm steps", "wrong-isolation steps"], rows)


def resumed_options(out: Path, config_path: Path | None, overrides: Sequence[str] | None, alphas: str | None,
                    seeds: int | None, faults: Sequence[str] | None) -> tuple[Config, list[float], int, list[str]]:
    """Settings of ``--resume``: everything comes from the folder's plan; any flag given
    must agree with it (the error names the setting)."""
    from pumpdiag_cli.config import validate

    given_alphas = parse_alphas(alphas, validate({}, "the built-in defaults")) if alphas is not None else None
    config, s = chunks.resume_plan(out, "sweep-alpha", {
        "seeds": seeds, "alphas": given_alphas, "scenarios": list(faults) if faults is not None else None},
        config_path, overrides, AlphaSweepSettings, lambda c: [*c.faults, *c.scenarios.unknown])
    return config, list(s["alphas"]), int(s["seeds"]), list(s["scenarios"])


def alpha_worker(shared: tuple[Config, Any, tuple[float, ...]], task: chunks.Task) -> dict[str, Any]:
    """One chunk of an α_p sweep (the engine's worker): ``shared`` is (config, SVM, α_p grid);
    the chunk's columns, as :func:`experiment.sweep_chunk`'s."""
    from pumpdiag_cli.experiments.pipeline import sweep_chunk_columns

    config, svm_model, alphas = shared
    return sweep_chunk_columns(config, svm_model, task.name, list(task.seeds), list(alphas))


def sweep_plan(config: Config, faults: Sequence[str], seeds: int, alphas: Sequence[float]) -> dict[str, Any]:
    """What identifies an α_p sweep: the whole config and every setting that changes a number."""
    return {"kind": "sweep-alpha", "config": config.model_dump(mode="json"),
            "settings": {"scenarios": list(faults), "seeds": int(seeds), "alphas": [float(a) for a in alphas],
                         "chunk_seeds": config.sweep.chunk_seeds}}


#: The columns a summary needs besides the fault and α_p (the seed orders them).
VALUES = ("seed", "eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps")
#: Rows per fault above which the summary runs in a worker process (a fresh, lighter one:
#: the parent holds scikit-learn, matplotlib and the SVM; memory at 100,000 seeds).
SUMMARY_IN_WORKER_ROWS = 1_000_000


def summarise_sweep(path: Path, faults: Sequence[str], block_rows: int = 200_000) -> pd.DataFrame:
    """Per fault × α_p: medians with 90 % intervals, never counts and means, from sweep.csv.

    The file is read in blocks and summarised one fault at a time (its rows are contiguous:
    the engine joins chunks fault by fault), each α_p's rows gathered apart (the runs of
    equal fault and α_p sliced off, not grouped by pandas: a tenth of the time), then sorted by
    seed and summarised: all α_p together when the fault has at most ``block_rows`` rows,
    else one α_p at a time, so memory is bounded by one fault's numbers (not by the whole
    sweep) and one α_p's sorted copy.
    """
    import numpy as np
    import pandas as pd

    from pumpdiag_cli.report import tables

    parts: list[pd.DataFrame] = []
    groups: dict[float, list[np.ndarray]] = {}
    current: list[str] = []

    def flush() -> None:   # each α_p's rows sorted by seed; all α_p at once if the fault is small
        alphas = sorted(groups)
        sizes = {sum(len(b) for b in groups[alpha]) for alpha in alphas}
        together = len(sizes) == 1 and sizes.pop() * len(alphas) <= block_rows
        for batch in [alphas] if together else [[alpha] for alpha in alphas]:   # else one sorted copy at a time
            rows = [np.concatenate(groups.pop(alpha)) for alpha in batch]
            stacked = np.stack([r[np.argsort(r[:, 0], kind="stable")] for r in rows])
            parts.append(tables.summary_of_groups({"scenario": current[:1] * len(batch), "alpha_p": batch},
                                                  {c: stacked[:, :, i] for i, c in enumerate(VALUES) if c != "seed"}))

    dtypes = {"scenario": str, "alpha_p": float, **{c: float for c in VALUES}}   # integer counts are exact
    for block in pd.read_csv(path, chunksize=block_rows, dtype=dtypes):
        scenarios, alphas = block["scenario"].to_numpy(), block["alpha_p"].to_numpy()
        values = block[list(VALUES)].to_numpy()
        # runs of rows of one fault × α_p (a chunk's rows are α_p-major), in file order
        starts = np.flatnonzero(np.r_[True, (scenarios[1:] != scenarios[:-1]) | (alphas[1:] != alphas[:-1])])
        for lo, hi in zip(starts, [*starts[1:], len(block)]):
            if current and current[0] != scenarios[lo]:
                flush()
            current[:] = [scenarios[lo]]
            groups.setdefault(float(alphas[lo]), []).append(values[lo:hi])
        del block, values
    flush()
    summary = pd.concat(parts, ignore_index=True)
    order = {n: i for i, n in enumerate(faults)}
    return summary.sort_values(["scenario", "alpha_p"], key=lambda c: c.map(order) if c.name == "scenario" else c,
                               kind="stable", ignore_index=True)


class Background:
    """Serial work run in a thread while the workers compute the chunks (saving the model,
    importing what the figures need); :meth:`wait` joins it and raises what it raised."""

    def __init__(self, *jobs: Callable[[], Any]):
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(jobs,), daemon=True, name="pumpdiag-background")
        self.thread.start()

    def _run(self, jobs: tuple[Callable[[], Any], ...]) -> None:
        try:
            for job in jobs:
                job()
        except BaseException as exc:   # handed to the main thread by wait()
            self.error = exc

    def wait(self) -> None:
        self.thread.join()
        if self.error is not None:
            raise self.error


def _import_plots() -> None:
    """What the figures need, the writer of each format they are saved in included
    (imported once here, not in each process that draws one)."""
    figurefiles.import_drawing()
    from pumpdiag_cli.report import plots  # noqa: F401


def _import_tables() -> None:
    import pandas  # noqa: F401

    from pumpdiag_cli.report import tables  # noqa: F401


#: The sweep's figures: ε against α_p, and the detection/false-alarm trade-off.
FIGURES = ("sweep_eps", "sweep_tradeoff")


def output_files(out: Path, figures: bool) -> list[Path]:
    """What :func:`write_outputs` writes."""
    files = [out / "sweep_summary.csv", out / "sweep_summary.md"]
    return files + [path for stem in FIGURES if figures for path in figurefiles.figure_paths(out, stem)]


def write_outputs(out: Path, faults: Sequence[str], seeds: int, figures: bool, parallel: bool = False,
                  summary: pd.DataFrame | None = None) -> pd.DataFrame:
    """What follows the chunks: the summary of ``out/sweep.csv`` (unless given) as
    sweep_summary.csv and .md, and the two figures (with ``parallel``, drawn at once)."""
    if summary is None:
        summary = summarise_sweep(out / "sweep.csv", faults)
    tablefiles.write_csv(out / "sweep_summary.csv", summary)
    runfolder.write_text(out / "sweep_summary.md", "# α_p sweep\n\n" + f"{seeds} seeds per fault; medians with the central 90 % "
                  "interval over the seeds that reached it; α_p = 1 is the plain MM.\n\n" + sweep_summary_md(summary))
    if figures:
        from pumpdiag_cli.report import plots

        eps, tradeoff = FIGURES
        figurefiles.save_figures(out, [(lambda: plots.sweep_figure(summary), eps),
                              (lambda: plots.tradeoff_figure(summary), tradeoff)], parallel=parallel)
    return summary


def run_sweep(*, config: Config, out: Path, alphas: Sequence[float], seeds: int, faults: Sequence[str],
              jobs: int = 1, backend: str = "joblib", scheduler: str | None = None, resume: bool = False,
              model: Path | None = None, keep_chunks: bool = False, log: Log = quiet,
              manifest: bool = True, figures: bool = True) -> pd.DataFrame | None:
    """ε_d, ε_i, false alarms and wrong isolations for every fault × α_p × seed.

    Seeds run in chunks (``sweep.chunk_seeds``) through :mod:`pumpdiag_cli.sweeps.engine`: each
    finished chunk is kept, verified, under ``chunks/`` until the sweep ends, so ``resume``
    picks up a killed sweep where it stopped; ``sweep.csv`` is the chunks joined in a fixed
    order — the same bytes at any worker count, on either backend, interrupted or not.
    Returns the summary (:func:`write_outputs`), or None when another process made it.

    The workers get the SVM's plain-array form (:func:`svm.posterior_model`) and write
    their own chunk files; the model file is saved in a thread while they compute. With
    ``jobs`` > 1 (where :func:`figurefiles.can_fork`) the summary and the figures are made by a
    process forked first of all: it imports pandas and matplotlib while this one loads
    its compiled loops (a core that would idle), and writes its files once ``sweep.csv``
    is whole, drawing the two figures at once. With one job they are made here (and
    matplotlib imported in the thread). An SVM that must be trained is trained by a
    process forked before anything else (:mod:`.svm_training`, where :func:`figurefiles.can_fork`):
    it imports scikit-learn while this one loads its loops, and writes the model file
    while the chunks and the outputs run; the outputs' process then imports only once
    this one has sent the training set (three processes on two cores would slow the
    training, which every chunk waits for).
    """
    from pumpdiag_cli.experiments.pipeline import single_model_set

    started = manifests.now()
    plan = sweep_plan(config, faults, seeds, alphas)
    ms = single_model_set(config)
    from pumpdiag_cli.experiments.pipeline import warm_up

    trainer = None   # forked first of all, when the SVM must be trained: it imports scikit-learn meanwhile
    if backend == "joblib" and figurefiles.can_fork() and must_train(config, ms, out, model, resume):
        from pumpdiag_cli.commands.svm_training import ForkedTraining

        trainer = ForkedTraining(config, ms, out)
    outputs = None
    if backends.resolve_jobs(jobs) > 1 and figurefiles.can_fork():
        outputs = figurefiles.ForkedJob(lambda: write_outputs(out, faults, seeds, figures, parallel=True),
                               output_files(out, figures), "the sweep's summary and figures", gated=True,
                               prepare=_import_plots if figures else _import_tables,
                               prepare_gated=trainer is not None)   # the trainer and this process first
        if trainer is not None:
            trainer.while_fitting = outputs.prepare
    try:
        with backends.Backend(backend, jobs, scheduler, warm=(*WORKER_MODULES, (warm_up, (config,)))) as pool:   # a Dask scheduler is reached first
            if resume:
                chunks.resume_settings(out, {})   # the folder must hold a readable plan
            svm = sweep_svm(config, ms, out, model, resume, log, trainer)   # checked (a --model file) before anything is written
            if outputs is not None:
                outputs.prepare()   # (if the trainer was not needed after all)
            tasks = chunks.seed_tasks(faults, seeds, config.sweep.chunk_seeds)
            log(f"sweep: {len(faults)} fault(s) × {seeds} seeds × {len(alphas)} α_p values")
            shared = (config, svm.posterior, tuple(alphas))
            chunks.start_plan(out, plan, resume)   # the folder is begun before the thread writes into it
            background = Background(svm.save, _import_plots if figures and outputs is None else lambda: None)
            try:
                path = chunks.run_chunked(alpha_worker, tasks, out=out, plan=plan, backend=pool, shared=shared,
                                          resume=resume, keep_chunks=keep_chunks, result="sweep.csv", log=log,
                                          label="sweep-alpha")
            except BaseException:
                background.thread.join()   # the run's own error is the one to report
                raise
            background.wait()
            summary = None
            if outputs is None and seeds * len(alphas) > SUMMARY_IN_WORKER_ROWS:
                summary = pool.call(summarise_sweep, path, faults)
        if outputs is not None:
            outputs.go()
            svm.finish()   # a trainer's files, written meanwhile
            outputs.wait()
        else:
            summary = write_outputs(out, faults, seeds, figures, summary=summary)
            svm.finish()
    except BaseException:
        if outputs is not None:
            outputs.cancel()
        if trainer is not None:
            trainer.cancel()
        raise
    if manifest:
        manifests.write_manifest(out, config, started, {"seeds": seeds, "alphas": list(alphas), "scenarios": list(faults),
                                                 "jobs": pool.jobs, "backend": backend, "resumed": resume,
                                                 "chunks": len(tasks), "svm": svm.source})
    log(f"wrote {path}")
    return summary
