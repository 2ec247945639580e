"""The Python API: what the commands do, as functions that return DataFrames and write no file.

Import it as the package itself::

    import pumpdiag_cli as pdg

    config = pdg.load_config("configs/paper.yaml", monte_carlo__seeds=5)
    recording = pdg.simulate(config, "S1", seeds=3)          # a measurement table, as `simulate` writes
    result = pdg.diagnose(config, recording)                 # trains, or takes the SVMs from the cache
    result.verdicts                                          # one row per run × method
    result.probabilities.query("run == 'S1_0'")

Each function calls the same functions as its command (:mod:`pumpdiag_cli.commands`), so a
result equals the command's files: ``diagnose`` → summary.json's rows (``verdicts``),
alarms.csv, probabilities.csv, metrics.csv, severity.csv and prognosis.csv; ``simulate`` →
measurements.csv; ``sweep`` → sweep-alpha's sweep.csv. Errors are the typed errors of
:mod:`pumpdiag_cli.errors` (bad input is an :class:`~pumpdiag_cli.errors.InputError` or
:class:`~pumpdiag_cli.errors.ConfigError` naming the field, row or file).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io.ingest import Run

Log = Callable[[str], None]
#: What :func:`read_measurements`, :func:`calibrate` and :func:`diagnose` take as data: a
#: measurement file's path, a table in its format, or runs already read.
Data = str | Path | pd.DataFrame | Sequence[Run]


def _quiet(_: str) -> None:
    pass


def load_config(path: str | Path | None = None, overrides: Sequence[str] = (), /, **keys: Any) -> Config:
    """A validated config: the YAML file at ``path`` (the paper's defaults without one), with
    ``overrides`` as ``--set`` takes them (``"monte_carlo.seeds=5"``) and ``keys`` as Python
    values, a double underscore for each dot (``monte_carlo__seeds=5``)."""
    import yaml

    from pumpdiag_cli.config import load_config as load

    more = []
    for key, value in keys.items():
        text = yaml.safe_dump(value, default_flow_style=True).strip()
        more.append(f"{key.replace('__', '.')}={text.removesuffix('...').strip()}")
    return load(Path(path) if path is not None else None, [*overrides, *more])


def read_measurements(data: Data, units: Mapping[str, str] | None = None, *, config: Config | None = None,
                      warn: Log | None = None) -> list[Run]:
    """The runs of a measurement file or table, validated and in internal units, as
    ``diagnose --measurements`` reads them. ``units`` names a channel's unit where the file
    uses another (``{"p_i": "bar"}``; the config's ``input_units`` apply first); with
    ``config`` each channel is checked against its operating point (a factor 2 off is refused,
    10 % passed to ``warn``)."""
    from pumpdiag_cli.io import measurementfiles
    from pumpdiag_cli.io.ingest import config_checks, validate_measurements

    if isinstance(data, (list, tuple)) and all(isinstance(r, Run) for r in data):
        return list(data)
    wanted = {**(config.input_units if config is not None else {}), **(units or {})}
    if isinstance(data, pd.DataFrame):
        return validate_measurements(data, "the table", wanted, warn=warn, **config_checks(config))
    if isinstance(data, (str, Path)):
        return measurementfiles.read_measurements(Path(data), wanted, config=config, warn=warn)
    raise InputError(f"measurements: expected a file path, a DataFrame or runs, not {type(data).__name__}")


def simulate(config: Config, fault: str = "S1", seeds: int = 1, *, steps: int | None = None) -> pd.DataFrame:
    """Noisy measurements of a scenario for ``seeds`` seeds, in the measurement-file format
    that ``pumpdiag simulate`` writes (measurements.csv): a catalogued fault (``S1``–``S4``),
    a pair (``S1+S2``), an unknown fault the config names, or ``S0``, a healthy run of
    ``steps`` steps (default: the schedule's length)."""
    from pumpdiag_cli.experiments import limits
    from pumpdiag_cli.experiments.simulate import healthy, scenario_by_name
    from pumpdiag_cli.experiments.simulate import simulate as simulated
    from pumpdiag_cli.pump.faults import NORMAL
    from pumpdiag_cli.report import tables

    limits.check_seeds(seeds, "seeds")
    first, _, second = fault.partition("+")
    known = {NORMAL, *config.faults, *config.scenarios.unknown}
    if fault not in known and not (second and {first, second} <= set(config.faults) and first != second):
        raise InputError(f"fault {fault!r}: choose S0, a catalogued fault ({', '.join(config.faults)}), a pair "
                         "such as S1+S2" + (f", or an unknown fault ({', '.join(config.scenarios.unknown)})"
                                             if config.scenarios.unknown else ""))
    if fault == NORMAL:
        s = config.schedule
        scenario = healthy(steps or s.normal_steps + s.ramp_steps + s.fault_steps, NORMAL)
    else:
        scenario = scenario_by_name(config, fault)
    return tables.measurements_frame(scenario, range(seeds), simulated(config, scenario, range(seeds)))


def calibrate(config: Config, healthy: Data, *, run: str | None = None, units: Mapping[str, str] | None = None):
    """The model calibrated to a healthy recording (``pumpdiag calibrate``): a
    :class:`~pumpdiag_cli.experiments.calibration.Calibration` whose ``config`` is the
    calibrated config, with every estimate's 90 % interval and the residual checks."""
    from pumpdiag_cli.commands.calibrate import check_truth, run_id, select_run
    from pumpdiag_cli.experiments.calibration import calibrate as calibrated

    runs = read_measurements(healthy, units, config=None)
    chosen = select_run(runs, run, "the recording")
    label = "the recording" + (f": run {run_id(chosen, runs)}" if len(runs) > 1 else "")
    check_truth(chosen, label)
    return calibrated(config, chosen.y, label)


def train(config: Config, *, cache: bool = True, log: Log = _quiet) -> dict[str, Any]:
    """Every SVM posterior model the configured scenarios need, keyed by model set: from the
    trained-model cache when these training inputs were trained before (nothing is trained),
    else trained now and, with ``cache``, kept there for later runs and commands."""
    from pumpdiag_cli.commands.common import remember_models, train_models, write_models
    from pumpdiag_cli.experiments.pipeline import model_sets_needed
    from pumpdiag_cli.io import model_cache

    states = {s.key: list(s.states) for s in model_sets_needed(config)}
    if cache:
        cached = model_cache.find(config, states)
        if cached is not None:
            log(f"the SVMs trained for this config before, from the cache ({cached.folder})")
            return dict(cached.models)
    models, sets, evaluations = train_models(config, log)
    if cache and model_cache.root() is not None:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="pumpdiag-train-") as tmp:   # the cache copies the model file in
            write_models(Path(tmp), config, models, sets, evaluations)
            remember_models(config, Path(tmp), models, sets, evaluations)
    return models


@dataclass(frozen=True)
class DiagnosisResult:
    """What ``pumpdiag diagnose --measurements`` writes, as DataFrames named by run.

    - ``verdicts``: one row per run × method (summary.json's rows): first alarm, isolation,
      final state, alarm episodes, and the truth metrics where the data has a true state;
    - ``alarms``: one row per alarm episode (alarms.csv);
    - ``probabilities``: every step's probabilities per method (probabilities.csv);
    - ``metrics``: the paper's metrics per run × method, runs with a true fault (metrics.csv);
    - ``severity``: the severity and RUL reports (severity.csv), None when turned off;
    - ``prognosis``: their metrics per fault × method (prognosis.csv), None without truth;
    - ``summary``: summary.json as a dict; ``lines``: the verdict lines the CLI prints.
    """

    verdicts: pd.DataFrame
    alarms: pd.DataFrame
    probabilities: pd.DataFrame
    metrics: pd.DataFrame
    severity: pd.DataFrame | None
    prognosis: pd.DataFrame | None
    summary: dict[str, Any] = field(repr=False)
    lines: list[str] = field(repr=False)


def diagnose(config: Config, data: Data, models: Mapping[str, Any] | None = None, *,
             units: Mapping[str, str] | None = None, probabilities: str = "all", severity: bool = True,
             methods: Sequence[str] | None = None, log: Log = _quiet) -> DiagnosisResult:
    """MM, SVM and SVM-MM on recorded runs (``pumpdiag diagnose --measurements``), or the
    ``methods`` named as ``--method`` names them (``["CUSUM", "MM"]``; detectors take the
    MM's isolation): ``data``
    as :func:`read_measurements` takes it, ``models`` as :func:`train` returns them (trained
    or taken from the cache when omitted). ``probabilities`` is ``all``, ``decisions`` (the
    steps where a state changes) or ``none``. Writes no file."""
    from pumpdiag_cli.commands.diagnose import diagnose_runs, time_unit
    from pumpdiag_cli.commands.run_tables import batch_verdicts, fit_warning, sensor_notes, summary_json, verdict_lines
    from pumpdiag_cli.commands.severity_files import severity_frames
    from pumpdiag_cli.experiments.methods import configured
    from pumpdiag_cli.report.held_severity import held_estimates, with_severity

    if probabilities not in ("all", "decisions", "none"):
        raise InputError(f"probabilities={probabilities!r}: choose all, decisions or none")
    config = configured(config, methods)
    runs = read_measurements(data, units, config=config, warn=log)
    models = dict(models) if models is not None else train(config, log=log)
    batches = diagnose_runs(config, models, runs, log)
    results = [batch_verdicts(config, b, probabilities) for b in batches]
    unit = time_unit(runs)

    def joined(frames: list[pd.DataFrame | None]) -> pd.DataFrame:
        present = [f for f in frames if f is not None]
        return pd.concat(present, ignore_index=True) if present else pd.DataFrame()

    verdicts = joined([r.summary for r in results])
    warning = fit_warning(verdicts, "the recording")
    if warning:   # the model does not fit some runs: what the command prints on stderr
        log(warning)
    sev = prog = None
    table = verdicts   # summary.json's rows: with the held fault's severity and RUL, as the CLI writes them
    if severity and config.prognosis.write:
        sev, prog, _ = severity_frames(config, models, runs, [(b.run, b.d) for b in batches])
        table = with_severity(config, verdicts, held_estimates(config, sev)) if len(verdicts) else verdicts
    return DiagnosisResult(
        verdicts=table, alarms=joined([r.alarms for r in results]),
        probabilities=joined([r.probabilities for r in results]),
        metrics=joined([r.metrics for r in results]).drop(columns=["unknown_steps"], errors="ignore"),
        severity=sev, prognosis=prog, summary=json.loads(summary_json(config, table, unit, sensor_notes(batches))),
        lines=verdict_lines(config, table, unit, sensor_notes(batches)))


def sweep(config: Config, *, alphas: Sequence[float] | None = None, seeds: int | None = None,
          faults: Sequence[str] | None = None, models: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """``pumpdiag sweep-alpha`` in this process: ε_d, ε_i, false-alarm and wrong-isolation
    steps of every fault × α_p × seed (sweep.csv's rows, in its order). ``alphas`` default to
    the config's grid, ``seeds`` to ``sweep.seeds``, ``faults`` to the catalogue."""
    from pumpdiag_cli.commands.sweep_alpha import parse_alphas
    from pumpdiag_cli.experiments import limits
    from pumpdiag_cli.experiments.pipeline import single_model_set, sweep_chunk
    from pumpdiag_cli.experiments.simulate import scenario_by_name

    seeds = config.sweep.seeds if seeds is None else seeds
    limits.check_seeds(seeds, "seeds")
    grid = list(alphas) if alphas is not None else parse_alphas(None, config)
    names = list(faults) if faults is not None else list(config.faults)
    for name in names:
        scenario_by_name(config, name)   # an unknown fault is refused before any work
    model_set = single_model_set(config)
    svm_model = (models if models is not None else train(config))[model_set.key]
    chunk = config.sweep.chunk_seeds
    frames = [sweep_chunk(config, svm_model, name, range(lo, min(lo + chunk, seeds)), grid)
              for name in names for lo in range(0, seeds, chunk)]
    return pd.concat(frames, ignore_index=True)


class Monitor:
    """The streaming diagnosis of ``pumpdiag monitor``, fed from Python: lines in (a CSV header
    first, then one row a sample, or JSON objects; a ``pump`` column or field for a fleet),
    the events of the samples they carry out, as the command prints them (one dict each:
    ``alarm_raised``, ``held_changed``, ``alarm_cleared``, ``status``, ``model_misfit``,
    ``sample_dropped``, …). Each call continues every pump's filters, probabilities and alarm
    logic from the calls before; the numbers are ``diagnose``'s on the same samples. No
    source, history or checkpoint: those are the command's."""

    def __init__(self, config: Config, models: Mapping[str, Any] | None = None, *,
                 units: Mapping[str, str] | None = None, methods: Sequence[str] | None = None):
        from pumpdiag_cli.commands.monitor import event_methods, input_factors
        from pumpdiag_cli.errors import InputError
        from pumpdiag_cli.monitor.methods import extra_names
        from pumpdiag_cli.monitor.parse import Parser
        from pumpdiag_cli.monitor.stream import Core, Fleet

        try:
            extra = extra_names(config, list(methods) if methods else None)
        except ValueError as exc:
            raise InputError(f"methods: {exc}") from None
        models = dict(models) if models is not None else train(config)
        self._core = Core(config, models["S0"], None, extra)
        self._core.event_methods = event_methods(self._core.labels, list(methods) if methods else None,
                                                 config.diagnosis.reported())
        self._fleet = Fleet.empty(self._core)
        self._parser = Parser(input_factors(config, dict(units) if units else None))

    def feed(self, lines: str | Sequence[str]) -> list[dict[str, Any]]:
        """Take ``lines`` (or one text of lines) in arrival order; the events they raise."""
        from pumpdiag_cli.monitor.stream import advance

        if isinstance(lines, str):
            lines = lines.splitlines()
        records = [r for r in map(self._parser.parse, lines) if r is not None]
        return advance(self._core, self._fleet, records).events if records else []

    @property
    def pumps(self) -> list[str]:
        """The pumps seen so far, in the order they joined."""
        return list(self._fleet.ids)


__all__ = ["Data", "DiagnosisResult", "Monitor", "calibrate", "diagnose", "load_config", "read_measurements", "simulate",
           "sweep", "train"]
