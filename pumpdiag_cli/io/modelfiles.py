"""Model files (svm.skops): saved with what they were trained for, loaded only after checks.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import ModelFileError
from pumpdiag_cli.io.runfolder import atomic_path
from pumpdiag_cli.version import __version__

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    pass



#: Types a pumpdiag model file may hold beyond skops' own defaults (numpy arrays, builtins,
#: and scikit-learn estimators skops trusts). Anything else is refused, by name.
TRUSTED_TYPES: tuple[str, ...] = (
    "sklearn.calibration._CalibratedClassifier",
    "sklearn.calibration._SigmoidCalibration",
    "sklearn.model_selection._split.StratifiedKFold",
)
MODEL_FORMAT = "pumpdiag-svm"
MODEL_FORMAT_VERSION = 1
# ---------------------------------------------------------------- model files

def training_inputs(config: Config) -> dict[str, Any]:
    """What an SVM depends on: pump, faults (in catalogue order: class i of an SVM is
    state i), noise, filter and SVM settings, the base seed, and the single set's states.
    Nothing else of the config (seeds, schedule, plant, diagnosis, outputs) enters training."""
    relevant = config.model_dump(mode="json", include={"pump", "faults", "noise", "filter", "svm"})
    relevant["base_seed"] = config.monte_carlo.base_seed
    relevant["states"] = list(config.states)
    return relevant


def config_fingerprint(config: Config) -> str:
    """A short digest of :func:`training_inputs`, written into a model file and checked
    when it is loaded."""
    return hashlib.sha256(json.dumps(training_inputs(config)).encode()).hexdigest()[:16]


#: Largest uncompressed size and member count of a model file (a real one is a few MB).
MAX_MODEL_BYTES = 256 << 20
MAX_MODEL_MEMBERS = 100_000


def save_models(path: Path, config: Config, models: dict[str, Any], states: dict[str, list[str]]) -> Path:
    """Write every SVM of a scenario together, with what they were trained for."""
    import skops.io as sio

    payload = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "pumpdiag": __version__,
        "fingerprint": config_fingerprint(config),
        "sets": {key: {"states": list(states[key]), "model": model} for key, model in models.items()},
    }
    with atomic_path(path) as tmp:
        sio.dump(payload, tmp)
    return path


def load_models(path: Path, config: Config) -> dict[str, Any]:
    """Load a model file through skops with pumpdiag's trusted-types list; never unpickles.

    Returns ``{set key: {"states": [...], "model": estimator}}``. A file holding any other
    type is refused and the type is named; so is one trained for another configuration.
    """
    import skops.io as sio

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}")
    _check_archive_size(path)
    try:
        untrusted = sio.get_untrusted_types(file=path)
    except Exception as exc:  # only reads schema.json, never builds objects; a bad schema raises anything
        raise ModelFileError(f"{path} is not a skops model file ({exc.__class__.__name__})") from None
    refused = sorted(set(untrusted) - set(TRUSTED_TYPES))
    if refused:
        raise ModelFileError(f"{path} holds type(s) not on pumpdiag's trusted list: {', '.join(refused)}; refusing to load it")
    try:
        payload = sio.load(path, trusted=list(TRUSTED_TYPES))
    except Exception as exc:  # skops raises many kinds on a corrupt file
        raise ModelFileError(f"{path} cannot be loaded: {exc.__class__.__name__}: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path} is not a pumpdiag model file")
    if payload.get("format_version") != MODEL_FORMAT_VERSION:
        raise ModelFileError(f"{path} has format version {payload.get('format_version')}, expected {MODEL_FORMAT_VERSION}")
    sets = payload.get("sets")
    if not isinstance(sets, dict) or not sets or not all(
            isinstance(v, dict) and isinstance(v.get("states"), list) and hasattr(v.get("model"), "predict_proba")
            for v in sets.values()):
        raise ModelFileError(f"{path} is not a pumpdiag model file (its model sets are missing or malformed)")
    _check_states(path, sets, config)
    if payload.get("fingerprint") != config_fingerprint(config):
        raise ModelFileError(
            f"{path} was trained for another configuration (pump, faults, noise, filter or svm "
            "settings differ); run `pumpdiag train-svm` with this config")
    for key, entry in sets.items():
        problem = model_problem(entry["model"], len(entry["states"]))
        if problem:
            raise ModelFileError(f"{path}: the SVM of model set {key} is not usable: {problem}; the file is damaged "
                                 "or was not written by `pumpdiag train-svm`")
    return sets


def _check_archive_size(path: Path) -> None:
    """Refuse a zip whose members would inflate beyond :data:`MAX_MODEL_BYTES` (a zip bomb)
    before anything is decompressed."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ModelFileError(f"{path} is not a skops model file ({exc.__class__.__name__})") from None
    total = sum(i.file_size for i in infos)
    if total > MAX_MODEL_BYTES or len(infos) > MAX_MODEL_MEMBERS:
        raise ModelFileError(f"{path} would inflate to {total / 2**20:,.0f} MB in {len(infos):,} members, more than "
                             f"the {MAX_MODEL_BYTES >> 20} MB a pumpdiag model file may hold; refusing to load it")


def _check_states(path: Path, sets: dict[str, Any], config: Config) -> None:
    """Each stored set's states, in order, must be the config's (class i means state i)."""
    from pumpdiag_cli.experiments.pipeline import single_model_set, updated_model_set

    for key, entry in sets.items():
        if key == "S0":
            expected = single_model_set(config).states
        elif key in config.faults:
            expected = updated_model_set(config, key).states
        else:
            raise ModelFileError(f"{path} holds a model set {key!r}, which is not a state of this config's catalogue "
                                 f"({', '.join(config.states)}); run `pumpdiag train-svm` with this config")
        stored = tuple(str(s) for s in entry["states"])
        if stored != tuple(expected):
            raise ModelFileError(
                f"{path}: model set {key} was trained for the states {', '.join(stored)} in that order, but this "
                f"config's are {', '.join(expected)}; class i of the SVM means state i, so it would name the wrong "
                "fault: run `pumpdiag train-svm` with this config")


def model_problem(model: Any, n_states: int) -> str | None:
    """Why a loaded SVM posterior model is not the pipeline :func:`svm.make_svm` fits (or has
    numbers it cannot use), or None: estimator types, shapes, finite numbers, classes."""
    import numpy as _np
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    from pumpdiag_cli.units import CHANNELS

    n_features = len(CHANNELS)
    if not isinstance(model, Pipeline) or [name for name, _ in model.steps] != ["scale", "svm"]:
        return f"it is a {type(model).__name__}, not the scaler + calibrated SVC pipeline"
    scale, calibrated = model.named_steps["scale"], model.named_steps["svm"]
    if not isinstance(scale, StandardScaler) or not isinstance(calibrated, CalibratedClassifierCV):
        return f"its steps are {type(scale).__name__} and {type(calibrated).__name__}"

    def finite(name: str, value: Any, shape: tuple | None = None) -> str | None:
        try:
            arr = _np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return f"{name} is not numeric"
        if shape is not None and arr.shape != shape:
            return f"{name} has shape {arr.shape}, expected {shape}"
        if not _np.isfinite(arr).all():
            return f"{name} holds NaN or infinite values"
        return None

    for name, value in (("the scaler's mean", getattr(scale, "mean_", None)), ("the scaler's scale", getattr(scale, "scale_", None))):
        problem = finite(name, value, (n_features,))
        if problem:
            return problem
    classes = _np.asarray(getattr(calibrated, "classes_", []))
    if (classes.ndim != 1 or len(classes) < 2 or not _np.issubdtype(classes.dtype, _np.integer)
            or len(set(classes.tolist())) != len(classes) or classes.min() < 0 or classes.max() >= n_states):
        return f"its classes {classes.tolist()} are not distinct state indices in 0…{n_states - 1}"
    if classes.tolist() != list(range(len(classes))):   # class i is state i: any other order names the wrong fault
        return (f"its classes {classes.tolist()} are not 0…{len(classes) - 1} in order (class i must be state i, "
                "or the SVM names the wrong fault)")
    inners = getattr(calibrated, "calibrated_classifiers_", None)
    if not inners:
        return "it holds no calibrated classifier"
    for inner in inners:
        svc = getattr(inner, "estimator", None)
        if not isinstance(svc, SVC) or svc.kernel != "rbf":
            return f"its classifier is {type(svc).__name__}, not an RBF SVC"
        sv = _np.asarray(getattr(svc, "support_vectors_", _np.zeros((0, 0))))
        if sv.ndim != 2 or sv.shape[1] != n_features or len(sv) == 0:
            return f"its support vectors have shape {sv.shape}, expected (n, {n_features})"
        k = len(svc.classes_)
        if _np.asarray(svc.classes_).tolist() != classes.tolist():
            return f"its classifier's classes {_np.asarray(svc.classes_).tolist()} are not its classes {classes.tolist()}"
        for name, value, shape in (("support vectors", sv, None), ("dual coefficients", svc.dual_coef_, (k - 1, len(sv))),
                                   ("intercepts", svc.intercept_, (k * (k - 1) // 2,)), ("γ", getattr(svc, "_gamma", None), ())):
            problem = finite(name, value, shape)
            if problem:
                return problem
        if int(_np.sum(svc.n_support_)) != len(sv):
            return "its support-vector counts do not add up"
        calibrators = getattr(inner, "calibrators", [])
        expected = 1 if len(classes) == 2 else len(classes)   # a binary problem has one sigmoid
        if len(calibrators) != expected:
            return f"it has {len(calibrators)} sigmoids for {len(classes)} classes"
        for c in calibrators:
            problem = finite("a sigmoid's parameters", [getattr(c, "a_", _np.nan), getattr(c, "b_", _np.nan)])
            if problem:
                return problem
    return None


