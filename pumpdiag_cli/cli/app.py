"""The ``pumpdiag`` command line: each command parses its options and calls one function of
:mod:`pumpdiag_cli.commands`, run by :mod:`pumpdiag_cli.cli.session`. Errors become a message on
stderr and an exit code: 0 ok, 1 runtime failure, 2 bad input or usage, 143 SIGTERM
(handled like Ctrl-C). Tracebacks are shown only with PUMPDIAG_DEBUG=1 (or true/yes/on; 0
and empty keep them off).

Conventions every command follows:

- progress goes to stderr through the command's ``log`` callback (``-q`` silences it, ``-v``
  adds timings and details); everything logged is also kept in the run folder's ``run.log``;
- stdout carries results only: the lines a command passes to its ``echo`` callback, then the
  run folder as the last line; with ``--json`` one JSON document instead (the run's
  ``summary.json`` if it wrote one, else ``{"out": …, "command": …}``);
- inputs are checked before the heavy imports (numpy, pandas, scikit-learn, matplotlib):
  choices at parse time, then the config, ``--fault`` and input files, so a refusal is quick.
  This module therefore imports nothing heavy at module level.
"""

from __future__ import annotations

import enum
import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from pumpdiag_cli.cli import figure_options as fig
from pumpdiag_cli.cli.checks import (
    _check_file,
    _check_pairs,
    _check_scenario,
    _check_size,
    _config,
    _jobs,
    _parse_units,
    _resumed_folder,
    _sweep_faults,
)
from pumpdiag_cli.cli.session import Session, call_command, execute, open_session
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.version import __version__

app = typer.Typer(
    add_completion=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Multi-model diagnosis of slowly varying plunger-pump faults (Yu et al. 2022): "
         "simulate faults, train the SVM, run MM / SVM / SVM-MM, sweep α_p, reproduce the paper.",
)


class FormatChoice(str, enum.Enum):
    """``diagnose --format``: the large tables as CSV or Parquet."""

    csv = "csv"
    parquet = "parquet"


class ProbabilitiesChoice(str, enum.Enum):
    """``diagnose --probabilities``: every step, the steps where a state changes, or none."""

    all = "all"
    decisions = "decisions"
    none = "none"


class ScenarioChoice(str, enum.Enum):
    """``diagnose --scenario``."""

    single = "single"
    two_fault = "two-fault"
    unknown = "unknown"
    all = "all"


class BackendChoice(str, enum.Enum):
    """``sweep-alpha --backend``."""

    joblib = "joblib"
    dask = "dask"


ConfigOpt = Annotated[Optional[Path], typer.Option("--config", "-c", help="YAML config (default: the paper's scenario, built in).")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a config value: dotted.key=value (repeatable).")]


def _out_path(text: str) -> Path:
    if not text.strip() or text.startswith("-"):   # an unset shell variable, or `--out --help`
        raise typer.BadParameter(f"{text!r} looks like an option, not a folder name; to name such a folder, write ./{text}" if text.strip() else "an empty folder name (an unset shell variable?); name the run folder")
    return Path(text)


OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", parser=_out_path, help="Run folder, new or empty (default: results/<command>-<time>).")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Reuse a non-empty --out: replace the earlier pumpdiag run there (files it did not write are kept).")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress on stderr (errors still show; run.log keeps everything).")]
VerboseOpt = Annotated[bool, typer.Option("--verbose", "-v", help="Progress with elapsed times and details on stderr.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout instead of result lines and the run folder.")]
JobsOpt = Annotated[int, typer.Option(min=-1, help="Parallel workers (joblib processes, or Dask local workers); -1: all cores.")]
BackendOpt = Annotated[BackendChoice, typer.Option(help="joblib (this machine) or dask (a Dask distributed cluster).")]
ModelOpt = Annotated[Optional[Path], typer.Option(help="svm.skops from train-svm (default: train afresh).")]
KeepChunksOpt = Annotated[bool, typer.Option(help="Keep the chunk files under chunks/ after the join.")]
SchedulerOpt = Annotated[Optional[str], typer.Option(help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (with --backend dask).")]


# ---------------------------------------------------------------- checks before the heavy imports

def _sweep_options(jobs: int, backend, scheduler: str | None, model: Path | None) -> int:
    """The checks every chunked command (sweep-alpha, sweep, compare) makes first; the workers."""
    if scheduler and backend is not BackendChoice.dask:
        raise InputError("--scheduler goes with --backend dask")
    _check_file(model, "model file")
    return _jobs(jobs)


# ---------------------------------------------------------------- commands

def _version(value: bool) -> None:
    if value:
        typer.echo(f"pumpdiag {__version__}")
        raise typer.Exit()


@app.callback(invoke_without_command=True)
def _main(
    ctx: typer.Context,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
):
    """Multi-model diagnosis of slowly varying plunger-pump faults (Yu et al. 2022): simulate
    faults, train the SVM, run MM / SVM / SVM-MM, sweep α_p, reproduce the paper."""
    if ctx.invoked_subcommand is None:   # a bare `pumpdiag` shows the help, successfully
        typer.echo(ctx.get_help())
        raise typer.Exit(0)


@app.command()
def simulate(
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    fault: Annotated[str, typer.Option(help="S1…S4 (catalogue key), a pair like S1+S2, an unknown-fault key, or 'all'.")] = "all",
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Noise seeds per scenario (default: monte_carlo.seeds).")] = None,
    figures: fig.FiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Simulate measurements (N, M, p_i, p_o, q) of fault scenarios → measurements.csv (and a figure of seed 0)."""

    def body(s: Session):
        cfg = _config(s, config, set_)
        faults = list(cfg.faults) if fault == "all" else [fault]
        for name in faults:
            _check_scenario(cfg, name)
        _check_size(s, cfg, seeds or cfg.monte_carlo.seeds, "--seeds" if seeds else "monte_carlo.seeds")
        from pumpdiag_cli.commands.simulate import run_simulate

        call_command(run_simulate, s, config=cfg, out=s.folder(out, force), faults=faults, seeds=seeds or cfg.monte_carlo.seeds, formats=fig.choice(figures, no_figures, figure_format)[1])

    execute(open_session("simulate", quiet, verbose, as_json), body)


@app.command("train-svm")
def train_svm(
    config: ConfigOpt = None, set_: SetOpt = None, out: OutOpt = None, force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Train the SVM posterior model(s) → svm.skops and svm_report.md."""

    def body(s: Session):
        cfg = _config(s, config, set_)
        from pumpdiag_cli.commands.train_svm import run_train_svm

        call_command(run_train_svm, s, config=cfg, out=s.folder(out, force))

    execute(open_session("train-svm", quiet, verbose, as_json), body)


@app.command()
def diagnose(
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    model: ModelOpt = None, method: Annotated[Optional[list[str]], typer.Option("--method", help="A method to run (repeatable; default MM, SVM, SVM-MM): MM, SVM, SVM-MM, IMM, log-linear, chi2, CUSUM, GLR-mean, GLR-ramp (GLR: both). Detectors take the MM's isolation; thresholds from diagnosis.detectors (calibrate sets them).")] = None,
    measurements: Annotated[Optional[Path], typer.Option(help="CSV or Parquet measurements (default: simulate the configured scenarios).")] = None,
    units: Annotated[Optional[list[str]], typer.Option(help="Unit of a channel in the file, CHANNEL=UNIT, e.g. p_o=bar, q=m3/s (repeatable).")] = None,
    scenario: Annotated[ScenarioChoice, typer.Option(help="single (Table 3), two-fault (Table 4), unknown, or all; ignored with --measurements.")] = ScenarioChoice.single,
    residuals: Annotated[bool, typer.Option("--residuals", help="Also write residuals.csv: the normal filter's residuals and normalised innovations, every model's log-likelihood.")] = False,
    format_: Annotated[FormatChoice, typer.Option("--format", help="csv or parquet, for probabilities and residuals.")] = FormatChoice.csv,
    probabilities: Annotated[ProbabilitiesChoice, typer.Option(help="all (every step), decisions (steps where a state changes) or none.")] = ProbabilitiesChoice.all,
    figures: fig.DiagnoseFiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Run MM, SVM and SVM-MM at each α_p (or the --method chosen) → summary.json, alarms.csv, probabilities.csv, metrics.csv, Table 3, Figure 5."""

    def body(s: Session):
        cfg = _config(s, config, set_)
        parsed_units = _parse_units(units)
        _check_file(measurements, "measurement file")
        _check_file(model, "model file")
        if measurements is None:
            _check_pairs(cfg, scenario.value)
            _check_size(s, cfg, cfg.monte_carlo.seeds, "monte_carlo.seeds")
        from pumpdiag_cli.commands.diagnose import run_diagnose

        mode, formats = fig.choice(figures, no_figures, figure_format)
        call_command(run_diagnose, s, config=cfg, out=s.folder(out, force), model=model, measurements=measurements,
              units=parsed_units, scenario=scenario.value, fmt=format_.value, probabilities=probabilities.value,
              residuals=residuals, figures=mode, formats=formats, methods=method)

    execute(open_session("diagnose", quiet, verbose, as_json), body)


@app.command("sweep-alpha")
def sweep_alpha(
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    alphas: Annotated[Optional[str], typer.Option(help="start:stop:step (inclusive) or a list, e.g. 0.90:1.00:0.005 or 0.95,0.98,1 (default: the config's sweep grid).")] = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Monte Carlo seeds per fault (default: sweep.seeds).")] = None,
    fault: Annotated[Optional[str], typer.Option(help="A catalogue fault, an unknown-fault key, or 'all' (the default).")] = None,
    jobs: JobsOpt = 1,
    backend: BackendOpt = BackendChoice.joblib,
    scheduler: SchedulerOpt = None,
    resume: Annotated[bool, typer.Option(help="Continue a killed sweep in --out from its finished chunks; its settings come from the folder's plan.")] = False,
    model: ModelOpt = None,
    keep_chunks: KeepChunksOpt = False,
    figures: fig.FiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Monte Carlo over seeds for every fault and α_p → sweep.csv, sweep_summary.{csv,md}, figures."""

    def body(s: Session):
        workers = _sweep_options(jobs, backend, scheduler, model)
        if resume:
            _resumed_folder(out, "sweep")
            from pumpdiag_cli.commands.sweep_alpha import resumed_options

            given_faults = None if fault in (None, "all") else [fault]
            cfg, alpha_list, n_seeds, faults = resumed_options(out, config, set_, alphas, seeds, given_faults)
            if fault == "all" and faults != list(cfg.faults):
                raise InputError(f"--resume: --fault all conflicts with the sweep in {out}, which was started with "
                                 f"scenarios = {faults}; leave the flag out to continue it")
        else:
            cfg = _config(s, config, set_)
            faults = _sweep_faults(cfg, fault)
        from pumpdiag_cli.commands.sweep_alpha import parse_alphas, run_sweep

        mode, formats = fig.choice(figures, no_figures, figure_format)
        if not resume:
            alpha_list, n_seeds = parse_alphas(alphas, cfg), seeds or cfg.sweep.seeds
        _check_size(s, cfg, n_seeds, "the plan's seeds" if resume else "--seeds" if seeds else "sweep.seeds",
                    "sweep-alpha", alphas=len(alpha_list), jobs=workers)
        call_command(run_sweep, s, config=cfg, out=s.folder(out, force, resume), alphas=alpha_list, seeds=n_seeds, faults=faults,
              jobs=workers, backend=backend.value, scheduler=scheduler, resume=resume, model=model,
              keep_chunks=keep_chunks, figures=mode != "none", formats=formats)

    execute(open_session("sweep-alpha", quiet, verbose, as_json), body)


# ---------------------------------------------------------------- calibrate, sweep (plant helper)

@app.command()
def calibrate(
    measurements: Annotated[Path, typer.Option(help="A healthy recording, CSV or Parquet (same format as diagnose).")],
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    units: Annotated[Optional[list[str]], typer.Option(help="Unit of a channel in the file, CHANNEL=UNIT, e.g. p_o=bar (repeatable).")] = None,
    run: Annotated[Optional[str], typer.Option(help="The run to calibrate on, for a file that holds several.")] = None,
    figures: fig.FiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Fit the model to a healthy recording → config.yaml (for every command's --config), calibration.md."""

    def body(s: Session):
        cfg = _config(s, config, set_)
        parsed_units = _parse_units(units)
        _check_file(measurements, "measurement file")
        from pumpdiag_cli.commands.calibrate import run_calibrate

        call_command(run_calibrate, s, config=cfg, out=s.folder(out, force), measurements=measurements, units=parsed_units,
              run=run, formats=fig.choice(figures, no_figures, figure_format)[1])

    execute(open_session("calibrate", quiet, verbose, as_json), body)


@app.command()
def sweep(
    param: Annotated[Optional[list[str]], typer.Option(help="A config key and its values: dotted.key=start:stop:step (inclusive) or dotted.key=a,b,c (repeatable: every combination). Required unless --resume.")] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Monte Carlo seeds per point × fault (default: sweep.seeds).")] = None,
    fault: Annotated[Optional[str], typer.Option(help="A catalogue fault, an unknown-fault key, or 'all' (the default).")] = None,
    calibrate: Annotated[bool, typer.Option(help="Also calibrate each point on a healthy simulated run of its own plant (calibration.healthy_steps) and diagnose with that.")] = False,
    matched: Annotated[bool, typer.Option(help="Also diagnose with the filters told the plant's true pump and noise.")] = False,
    jobs: JobsOpt = 1,
    backend: BackendOpt = BackendChoice.joblib,
    scheduler: SchedulerOpt = None,
    resume: Annotated[bool, typer.Option(help="Continue a killed sweep in --out from its finished chunks; its settings come from the folder's plan.")] = False,
    keep_chunks: KeepChunksOpt = False,
    figures: fig.FiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Monte Carlo over the values of any config key(s) × fault × method → sweep.csv, sweep_summary.{csv,md}, figure."""

    def body(s: Session):
        workers = _sweep_options(jobs, backend, scheduler, None)
        from pumpdiag_cli.commands.sweep_params import check_keys, method_alphas, parse_param, point_count

        params = [parse_param(p) for p in param or []]
        if resume:
            from pumpdiag_cli.commands.sweep import resumed_options

            _resumed_folder(out, "sweep")
            given = None if fault in (None, "all") else [fault]
            cfg, params, n_seeds, faults, with_cal, with_matched = resumed_options(
                out, config, set_, params or None, seeds, given, calibrate, matched)
        else:
            if not params:
                raise InputError("sweep needs at least one --param dotted.key=values (or --resume)")
            cfg = _config(s, config, set_)
            faults = _sweep_faults(cfg, fault)
            n_seeds, with_cal, with_matched = seeds or cfg.sweep.seeds, calibrate, matched
        variants = ["uncalibrated"] + ["calibrated"] * with_cal + ["matched"] * with_matched
        check_keys(params, faults, cfg, variants)
        _check_size(s, cfg, n_seeds, "the plan's seeds" if resume else "--seeds" if seeds else "sweep.seeds", "sweep",
                    points=point_count(params), variants=len(variants), faults=len(faults), alphas=len(method_alphas(cfg)),
                    jobs=workers)
        from pumpdiag_cli.commands.sweep import run_general_sweep

        call_command(run_general_sweep, s, config=cfg, out=s.folder(out, force, resume), params=params,
              seeds=n_seeds, faults=faults, calibrate=with_cal, matched=with_matched, jobs=workers,
              backend=backend.value, scheduler=scheduler, resume=resume, keep_chunks=keep_chunks,
              formats=fig.choice(figures, no_figures, figure_format)[1])

    execute(open_session("sweep", quiet, verbose, as_json), body)


@app.command()
def compare(
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    seeds: Annotated[Optional[int], typer.Option(min=1, help="Seeds per fault, and healthy runs (default: compare.seeds).")] = None,
    fault: Annotated[Optional[str], typer.Option(help="A catalogue fault, or 'all' (the default: scenarios.single).")] = None,
    jobs: JobsOpt = 1,
    backend: BackendOpt = BackendChoice.joblib,
    scheduler: SchedulerOpt = None,
    resume: Annotated[bool, typer.Option(help="Continue a killed comparison in --out from its finished chunks; its settings come from the folder's plan.")] = False,
    model: ModelOpt = None,
    keep_chunks: KeepChunksOpt = False,
    figures: fig.FiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    force: ForceOpt = False,
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Every method (MM, SVM, SVM-MM, IMM, log-linear, χ², CUSUM, GLR) at matched false alarms → compare.csv, compare.md, compare_oc."""

    def body(s: Session):
        workers = _sweep_options(jobs, backend, scheduler, model)
        if resume:
            _resumed_folder(out, "comparison")
            from pumpdiag_cli.commands.compare import resumed_options

            given = None if fault in (None, "all") else [fault]
            cfg, n_seeds, faults = resumed_options(out, config, set_, seeds, given)
        else:
            cfg = _config(s, config, set_)
            faults = list(cfg.scenarios.single) if fault in (None, "all") else [fault]
            for name in faults:
                if name not in cfg.faults:
                    raise InputError(f"--fault {name!r}: not a catalogue fault; choose from {', '.join(cfg.faults)} or all")
            n_seeds = seeds or cfg.compare.seeds
        _check_size(s, cfg, n_seeds, "the plan's seeds" if resume else "--seeds" if seeds else "compare.seeds",
                    "compare", faults=len(faults), jobs=workers)
        from pumpdiag_cli.commands.compare import run_compare

        call_command(run_compare, s, config=cfg, out=s.folder(out, force, resume), seeds=n_seeds, faults=faults, jobs=workers,
              backend=backend.value, scheduler=scheduler, resume=resume, model=model, keep_chunks=keep_chunks,
              formats=fig.choice(figures, no_figures, figure_format)[1])

    execute(open_session("compare", quiet, verbose, as_json), body)


@app.command()
def reproduce(
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", parser=_out_path, help="Report folder, new or empty (default: results/reproduce-<time>, git-ignored).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Reuse a non-empty --out, e.g. to regenerate reference/paper: the earlier run's files are replaced, others kept.")] = False,
    figures: fig.FiguresOpt = fig.FiguresChoice.runs, no_figures: fig.NoFiguresOpt = False, figure_format: fig.FigureFormatOpt = "png",
    quiet: QuietOpt = False, verbose: VerboseOpt = False, as_json: JsonOpt = False,
):
    """Everything for the paper's config, with REPORT.md, into a new run folder."""

    def body(s: Session):
        cfg = _config(s, config, set_)
        _check_size(s, cfg, cfg.monte_carlo.seeds, "monte_carlo.seeds")
        _check_size(s, cfg, cfg.sweep.seeds, "sweep.seeds", "sweep-alpha", alphas=len(_config_alphas(cfg)))
        from pumpdiag_cli.commands.reproduce import run_reproduce

        mode, formats = fig.choice(figures, no_figures, figure_format)
        call_command(run_reproduce, s, config=cfg, out=s.folder(out, force=force), figures=mode != "none", formats=formats)

    execute(open_session("reproduce", quiet, verbose, as_json), body)


def _config_alphas(cfg) -> list[float]:
    from pumpdiag_cli.config import alpha_grid

    return alpha_grid(cfg.sweep.start, cfg.sweep.stop, cfg.sweep.step)


def main() -> None:
    """Console-script entry point (``pumpdiag`` and ``python -m pumpdiag_cli``).

    When the command has finished (its files written and closed, run.log included), the
    process ends at once: the exit handlers run (locks released, worker pools stopped),
    stdout and stderr are flushed, and then ``os._exit`` skips tearing down the thousands
    of modules a run imports (numpy, scikit-learn, matplotlib, numba), which would only
    add a second or more to every command.
    """
    try:
        app(prog_name="pumpdiag")
        code = 0
    except SystemExit as exc:
        code = exc.code
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    import atexit

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe: nothing more can be said there
            pass
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
