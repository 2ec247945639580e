"""Shared, cached fixtures-as-functions for the tests (trained once per session)."""

from functools import lru_cache

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.pipeline import single_model_set, train_svm


@lru_cache(maxsize=None)
def default_svm():
    """The default config's single-fault SVM (deterministic: keyed noise, fixed folds)."""
    config = Config()
    model, evaluation = train_svm(config, single_model_set(config))
    return model, evaluation
