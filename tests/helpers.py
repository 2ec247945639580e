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


def manifest_paths(folder) -> list[str]:
    """The paths a run folder's manifest lists, each file but the manifest checked against
    the size and SHA-256 recorded for it (what --force relies on)."""
    import hashlib
    import json
    from pathlib import Path

    entries = json.loads((Path(folder) / "manifest.json").read_text(encoding="utf-8"))["files"]
    for entry in entries:
        if entry["path"] != "manifest.json":
            data = (Path(folder) / entry["path"]).read_bytes()
            assert (entry["size"], entry["sha256"]) == (len(data), hashlib.sha256(data).hexdigest()), entry
    return [entry["path"] for entry in entries]
