"""Shared pieces of the commands: the log callback, ramp spans, and the SVM models
every diagnosing command loads or trains."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from pumpdiag_cli.config import Config
from pumpdiag_cli.io import manifests, modelfiles, runfolder

if TYPE_CHECKING:   # the numerical core and pandas are imported where used, not with the command
    from pumpdiag_cli.experiments.pipeline import ModelSet
    from pumpdiag_cli.experiments.simulate import Scenario

Log = Callable[[str], None]


def quiet(_: str) -> None:
    pass


def ramp_spans(scenario: Scenario) -> list[tuple[int, int]]:
    return [(k0, k0 + scenario.ramp_steps) for k0 in scenario.onsets]


def start(folder: Path, config: Config) -> str:
    """The start time; nothing is written until the inputs have been checked."""
    return manifests.now()


def svm_report(config: Config, evaluations: dict[str, Any], sets: dict[str, ModelSet]) -> str:
    from pumpdiag_cli.report import tables

    lines = ["# SVM posterior models", "",
             f"RBF SVC (C = {config.svm.C:g}, γ = {config.svm.gamma}) with per-class Platt sigmoids "
             f"(Eq. 11) fitted on {config.svm.calibration_folds} held-out folds, on residuals of each set's "
             f"normal model: {config.svm.train_steps_per_state} steady steps per state after "
             f"{config.svm.settle_steps} settling steps. Evaluated on an independent noise stream.", ""]
    for key, ev in evaluations.items():
        states = sets[key].states
        lines += [f"## Model set {key}: {', '.join(states)}", "",
                  f"Held-out accuracy {ev.accuracy:.4f}, Brier score {ev.brier:.4f} "
                  "(mean over samples of Σᵢ (pᵢ − 1[i = true])²).", "",
                  "Confusion matrix (rows: true state, columns: predicted):", ""]
        rows = [[s, *(str(v) for v in ev.confusion[i])] for i, s in enumerate(states)]
        lines.append(tables.markdown_table(["true \\ predicted", *states], rows))
    return "\n".join(lines)


def train_models(config: Config, log: Log = quiet) -> tuple[dict[str, Any], dict[str, ModelSet], dict[str, Any]]:
    from pumpdiag_cli.experiments.pipeline import model_sets_needed, train_svm

    models, sets, evaluations = {}, {}, {}
    for model_set in model_sets_needed(config):
        log(f"training the SVM of model set {model_set.key} ({', '.join(model_set.states)})")
        model, ev = train_svm(config, model_set)
        models[model_set.key], sets[model_set.key], evaluations[model_set.key] = model, model_set, ev
    return models, sets, evaluations


def write_models(out: Path, config: Config, models: dict[str, Any], sets: dict[str, ModelSet],
                 evaluations: dict[str, Any] | None = None) -> Path:
    """svm.skops (every set's SVM together) and, with evaluations, svm_report.md."""
    path = modelfiles.save_models(out / "svm.skops", config, models, {k: list(s.states) for k, s in sets.items()})
    if evaluations is not None:
        runfolder.write_text(out / "svm_report.md", svm_report(config, evaluations, sets))
    return path


def load_models(path: Path, config: Config) -> dict[str, Any]:
    """{model-set key: fitted SVM} from a model file.

    A file that loaded and passed its checks for this config before gives its models'
    plain arrays from the cache (:mod:`pumpdiag_cli.io.model_cache`; everything downstream
    evaluates a :class:`svm.PosteriorModel`), without importing skops or scikit-learn."""
    from pumpdiag_cli.experiments.pipeline import model_sets_needed
    from pumpdiag_cli.io import model_cache

    states = {s.key: list(s.states) for s in model_sets_needed(config)}
    cached = model_cache.find_loaded(path, config, states)
    if cached is not None:
        return cached
    models = {k: v["model"] for k, v in modelfiles.load_models(path, config).items()}
    from pumpdiag_cli.diagnosis.svm import PosteriorModel, posterior_model

    arrays = {k: posterior_model(m) for k, m in models.items()}
    if set(arrays) == set(states) and all(isinstance(a, PosteriorModel) for a in arrays.values()):
        model_cache.store_loaded(path, config, states, arrays)
    return models


def load_or_train(config: Config, model: Path | None, out: Path, log: Log) -> dict[str, Any]:
    """Models from ``--model``, or :func:`trained_models` saved beside the results."""
    if model is not None:
        return load_models(model, config)
    return trained_models(config, out, log)[0]


def trained_models(config: Config, out: Path, log: Log = quiet) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every SVM the configured scenarios need and its held-out evaluation, with svm.skops
    and svm_report.md written into ``out``: the models trained before for this config's
    training inputs, from the cache (:mod:`pumpdiag_cli.io.model_cache`; plain arrays, neither
    scikit-learn nor skops imported), else trained now and kept there (:func:`remember_models`)."""
    from pumpdiag_cli.experiments.pipeline import model_sets_needed
    from pumpdiag_cli.io import model_cache

    states = {s.key: list(s.states) for s in model_sets_needed(config)}
    cached = model_cache.find(config, states)
    if cached is not None and cached.evaluations is not None:
        log(f"the SVMs trained for this config before, from the cache ({cached.folder})")
        cached.copy_into(out)
        return dict(cached.models), dict(cached.evaluations)
    models, sets, evaluations = train_models(config, log)
    write_models(out, config, models, sets, evaluations)
    remember_models(config, out, models, sets, evaluations)
    return models, evaluations


def remember_models(config: Config, out: Path, models: dict[str, Any], sets: dict[str, ModelSet],
                    evaluations: dict[str, Any]) -> None:
    """Keep models just trained and written into ``out`` in the cache, as one entry for all
    their sets and, when there are several, one for the single set alone: the entry a sweep
    of the same training inputs looks up (its model file written apart, into a temporary
    folder, as a sweep would write it)."""
    import contextlib
    import tempfile

    from pumpdiag_cli.diagnosis import svm
    from pumpdiag_cli.experiments.pipeline import single_model_set
    from pumpdiag_cli.io import model_cache

    arrays = {k: svm.posterior_model(m) for k, m in models.items()}
    if model_cache.root() is None or not all(isinstance(a, svm.PosteriorModel) for a in arrays.values()):
        return
    model_cache.store(config, {k: list(s.states) for k, s in sets.items()}, out, arrays, evaluations)
    single = single_model_set(config).key
    if len(sets) > 1 and single in sets:
        with contextlib.suppress(OSError), tempfile.TemporaryDirectory(prefix="pumpdiag-svm-") as tmp:
            write_models(Path(tmp), config, {single: models[single]}, {single: sets[single]},
                         {single: evaluations[single]})   # best effort, as the cache: no room costs a later run's time
            model_cache.store(config, {single: list(sets[single].states)}, Path(tmp), {single: arrays[single]},
                              {single: evaluations[single]})



def _nothing() -> None:
    pass


class SweepSvm(NamedTuple):
    """The SVM of a chunked command (sweep-alpha, compare), as its workers get it."""

    posterior: Any                  # svm.PosteriorModel (or a pipeline of another layout)
    save: Callable[[], None]        # writes svm.skops and svm_report.md into the run folder
    source: str                     # "file", "cache" or "trained" (the manifest says which)
    finish: Callable[[], None] = _nothing   # waits for what ``save`` left writing (a trainer's files)


def must_train(config: Config, model_set: ModelSet, out: Path, model: Path | None, resume: bool) -> bool:
    """Whether :func:`sweep_svm` will train: no model file to use and none in the cache."""
    from pumpdiag_cli.io import model_cache

    if model is not None or (resume and (out / "svm.skops").exists()):
        return False
    return model_cache.find(config, {model_set.key: list(model_set.states)}) is None


def sweep_svm(config: Config, model_set: ModelSet, out: Path, model: Path | None, resume: bool,
              log: Log = quiet, trainer: Any = None) -> SweepSvm:
    """``--model``, the folder's own model file on ``--resume``, the model trained for this
    config before (:mod:`pumpdiag_cli.io.model_cache`), or one trained now: here, or by
    ``trainer`` (a :class:`svm_training.ForkedTraining` started for it; cancelled if it is
    not needed). Nothing is written here: the caller runs ``save`` when the folder may be
    written (in a thread, while the chunks run, if it likes), and ``finish`` before it
    ends; a model trained now is then kept in the cache."""
    from pumpdiag_cli.diagnosis import svm
    from pumpdiag_cli.experiments.pipeline import train_svm
    from pumpdiag_cli.io import model_cache

    model_path = out / "svm.skops"
    if model is not None or (resume and model_path.exists()):
        if trainer is not None:
            trainer.cancel()
        models = load_models(model or model_path, config)
        return SweepSvm(svm.posterior_model(models[model_set.key]), lambda: None, "file")
    states = {model_set.key: list(model_set.states)}
    cached = model_cache.find(config, states)
    if cached is not None:
        if trainer is not None:
            trainer.cancel()
        log(f"the SVM trained for this config before, from the cache ({cached.folder})")
        return SweepSvm(cached.models[model_set.key], lambda: cached.copy_into(out), "cache")
    log("training the SVM")
    if trainer is not None:
        posterior, _ = trainer.train()
        return SweepSvm(posterior, trainer.save, "trained", trainer.wait)
    fitted, evaluation = train_svm(config, model_set)
    arrays = {model_set.key: svm.posterior_model(fitted)}

    def save() -> None:
        write_models(out, config, {model_set.key: fitted}, {model_set.key: model_set}, {model_set.key: evaluation})
        if all(isinstance(a, svm.PosteriorModel) for a in arrays.values()):
            model_cache.store(config, states, out, arrays, {model_set.key: evaluation})

    return SweepSvm(arrays[model_set.key], save, "trained")
