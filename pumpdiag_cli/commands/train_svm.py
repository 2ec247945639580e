"""`pumpdiag train-svm`: every SVM posterior model the scenarios need → svm.skops."""

from __future__ import annotations

from pathlib import Path

from pumpdiag_cli.commands.common import Log, quiet, remember_models, start, train_models, write_models
from pumpdiag_cli.config import Config
from pumpdiag_cli.io import manifests


def run_train_svm(*, config: Config, out: Path, log: Log = quiet) -> Path:
    """Train every SVM the configured scenarios need; write svm.skops and svm_report.md."""
    started = start(out, config)
    models, sets, evaluations = train_models(config, log)
    path = write_models(out, config, models, sets, evaluations)
    remember_models(config, out, models, sets, evaluations)   # later runs of these training inputs reuse them
    manifests.write_manifest(out, config, started, {
        "model_sets": {k: list(s.states) for k, s in sets.items()},
        "holdout_accuracy": {k: ev.accuracy for k, ev in evaluations.items()},
    })
    log(f"wrote {path}")
    return path

