"""``--state DIR``: checkpoints of a stream, written atomically (a temporary file moved over
``DIR/checkpoint.npz``), so a process killed at any moment leaves the last whole one.

A checkpoint holds every pump's filter means (and covariances where they left the shared
recursion; otherwise the step count is the steady-state index), the recursion's priors,
the SVM window's last residuals, the alarm logic, the running NIS, the samples held for the
unit check, the severity filters (and the degradation models' filters and weights, the candidates'
windows and own weights), the CSV header and the source's position; and what made it: the config (every
section but ``monitor``) and a digest of the SVM model, so that a restart under another
config or model is refused, naming what differs.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io.runfolder import atomic_path
from pumpdiag_cli.monitor.fit import ARRAYS as FIT_ARRAYS
from pumpdiag_cli.monitor.methods import ARRAYS as METHOD_ARRAYS
from pumpdiag_cli.monitor.prognosis import ARRAYS as PROGNOSIS_ARRAYS
from pumpdiag_cli.monitor.severity import ARRAYS as SEVERITY_ARRAYS
from pumpdiag_cli.monitor.stream import Core, Fleet

FILE = "checkpoint.npz"
FORMAT = 4          # 2: with the severity filters; 3: with the extra methods' carries and the model-fit window;
#                     4: with the degradation models' filters and weights and the candidates' carries
_ARRAYS = ("status", "steps", "general", "x", "P", "prior", "tail", "recent", "normal_run", "alarmed", "value",
           "held", "held_p", "alarms", "last_time", "dropped", "nis", "misfit", *SEVERITY_ARRAYS, *PROGNOSIS_ARRAYS,
           *METHOD_ARRAYS, *FIT_ARRAYS)


def config_record(core: Core) -> dict:
    """The config a checkpoint's numbers depend on: all of it but the ``monitor`` section
    (of which only ``severity_from`` changes a number), and the methods streamed (their
    state is in the checkpoint: another set is refused)."""
    data = core.config.model_dump(mode="json")
    monitor = data.pop("monitor", {})
    data["monitor.severity_from"] = monitor.get("severity_from", "start")   # it changes the severity filters
    data["methods streamed"] = [core.label(j) for j in range(len(core.labels))]   # --method and diagnosis.methods
    return data


def model_digest(core: Core) -> str:
    """SHA-256 of the SVM's arrays (or of its pickled form, for another layout)."""
    h = hashlib.sha256()
    svm = core.svm
    fields = getattr(svm, "_fields", None)
    if fields:
        for name in fields:
            h.update(name.encode())
            h.update(np.ascontiguousarray(getattr(svm, name), dtype=float).tobytes())
    else:
        import pickle

        h.update(pickle.dumps(svm))
    return h.hexdigest()


def save(folder: Path, core: Core, fleet: Fleet, header: list[str] | None, position: dict) -> Path:
    folder = Path(folder)
    meta = {"format": FORMAT, "config": config_record(core), "model": model_digest(core), "ids": fleet.ids,
            "seq": fleet.seq, "unassigned_dropped": fleet.unassigned_dropped, "header": header,
            "position": position,
            "pending": [[(int(s), None if t is None else float(t), _label(lab), [float(v) for v in y], bool(gap))
                         for s, t, lab, y, gap in buffer] for buffer in fleet.pending]}
    arrays = {name: getattr(fleet, name) for name in _ARRAYS}
    with atomic_path(folder / FILE) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta, allow_nan=True)), **arrays)
    return folder / FILE


def _label(value):
    return value.item() if hasattr(value, "item") else value


def load(folder: Path, core: Core) -> tuple[Fleet, list[str] | None, dict] | None:
    """The fleet, CSV header and source position of ``folder``'s checkpoint (None if there
    is none yet); :class:`InputError` if it was made under another config or model."""
    path = Path(folder) / FILE
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            # an older format lacks arrays: say so, not that a key is missing
            arrays = {name: data[name] for name in _ARRAYS} if meta.get("format") == FORMAT else {}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: not a pumpdiag monitor checkpoint ({exc.__class__.__name__})") from None
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: checkpoint format {meta.get('format')!r}, this pumpdiag writes {FORMAT}")
    differs = config_differences(meta["config"], config_record(core))
    if differs:
        shown = "; ".join(differs[:5]) + (f"; and {len(differs) - 5} more" if len(differs) > 5 else "")
        raise InputError(f"--state {folder}: the checkpoint was made under another config: {shown}")
    if meta["model"] != model_digest(core):
        raise InputError(f"--state {folder}: the checkpoint was made with another SVM model (digest "
                         f"{meta['model'][:12]}…, this one {model_digest(core)[:12]}…)")
    fleet = Fleet.empty(core)
    for name, value in arrays.items():
        setattr(fleet, name, value)
    fleet.ids, fleet.seq = list(meta["ids"]), int(meta["seq"])
    fleet.unassigned_dropped = int(meta["unassigned_dropped"])
    fleet.pending = [[(s, t, lab, np.array(y), gap) for s, t, lab, y, gap in buffer] for buffer in meta["pending"]]
    return fleet, meta["header"], meta["position"]


def config_differences(old, new, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ, with both values."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in list(old) + [k for k in new if k not in old]:
            where = f"{prefix}.{key}" if prefix else str(key)
            if key not in old:
                out.append(f"{where} not in the checkpoint's config")
            elif key not in new:
                out.append(f"{where} only in the checkpoint's config")
            else:
                out += config_differences(old[key], new[key], where)
        return out
    if old != new:
        return [f"{prefix} is {json.dumps(old)} there, {json.dumps(new)} now"]
    return []
