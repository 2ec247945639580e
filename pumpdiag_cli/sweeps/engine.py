"""The one sweep machinery: chunked, parallel, resumable runs over seeds.

Every command that runs many seeds (``sweep-alpha``, ``sweep``, ``compare``) splits its
work into :class:`Task` chunks, hands them to :func:`run_chunked` with a module-level
worker function, and gets one table back. The engine

* runs the chunks where a :class:`pumpdiag_cli.sweeps.backends.Backend` says: in this process,
  in worker processes on this machine, or on a Dask cluster;
* writes each finished chunk atomically under ``chunks/`` beside a small JSON record of
  what it is (the plan's hash, the task's name and seeds, its row count, columns and the
  SHA-256 of its bytes), so that ``--resume`` reruns every chunk that is missing, damaged,
  truncated or from another plan, and trusts none by its name alone;
* joins the chunks in task order into the result by streaming them one at a time (memory
  flat in the number of seeds), after parsing each one and checking its columns and row
  count, and then deletes the chunk files (unless ``keep_chunks``).

A chunk's numbers depend only on the task (seeds are keyed by scenario and seed index,
never by worker or order), so the result is the same bytes at any worker count, on either
backend, interrupted and resumed or not.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pumpdiag_cli.errors import InputError, PumpdiagError
from pumpdiag_cli.io import runfolder

if TYPE_CHECKING:
    from pumpdiag_cli.sweeps.backends import Backend
from pumpdiag_cli.sweeps.chunkfiles import (
    Task,
    chunk_problem,
    chunk_stem,
    csv_path,
    meta_path,
    read_chunk,
    write_chunk_csv,
    write_record,
)

PLAN_FILE = "sweep_plan.json"
CHUNK_DIR = "chunks"
#: Seconds between plain progress lines when stderr is not a terminal.
PROGRESS_EVERY = 10.0

Log = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def seed_tasks(names: Sequence[str], seeds: int, chunk: int,
               args_of: Callable[[str], tuple] | None = None) -> list[Task]:
    """Tasks of ``chunk`` seeds each for every name, names first (the join order)."""
    tasks = []
    for name in names:
        args = args_of(name) if args_of is not None else ()
        for start in range(0, seeds, chunk):
            tasks.append(Task(name, tuple(range(start, min(start + chunk, seeds))), args))
    return tasks


def plan_hash(plan: dict[str, Any]) -> str:
    """SHA-256 of the plan's canonical JSON: what every chunk of the run is checked against."""
    text = json.dumps(plan, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def read_plan(out: Path) -> dict[str, Any]:
    """The plan a sweep folder was started with; InputError if there is none or it is corrupt."""
    path = Path(out) / PLAN_FILE
    if not path.is_file():
        raise InputError(f"--resume: {out} holds no sweep to resume (no {PLAN_FILE})")
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"--resume: {path} is not a readable sweep plan ({exc.__class__.__name__}); "
                         "start the sweep afresh in a new folder") from None
    if not isinstance(plan, dict) or not isinstance(plan.get("settings"), dict) or "config" not in plan:
        raise InputError(f"--resume: {path} is not a sweep plan of this pumpdiag version; "
                         "start the sweep afresh in a new folder")
    return plan


def differing_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys at which two JSON-like values differ (for error messages)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in list(a) + [k for k in b if k not in a]:
            out += differing_keys(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".") or "(value)"]


def resume_settings(out: Path, given: dict[str, Any], kind: str | None = None) -> dict[str, Any]:
    """The saved settings of the sweep in ``out``; a given (non-None) value must agree.

    ``given`` maps a setting's name (as the plan stores it, e.g. ``seeds``) to what the
    command line said, None where the flag was not given. The first disagreement is an
    InputError that names the setting and both values, so nothing needs repeating on
    ``--resume`` and nothing silently changes.
    """
    plan = read_plan(out)
    if kind is not None and plan.get("kind") != kind:
        raise InputError(f"--resume: {out} holds a {plan.get('kind')!r} run, not {kind!r}")
    saved = plan["settings"]
    for key, value in given.items():
        if value is None:
            continue
        value = json.loads(json.dumps(value, default=str))
        if key not in saved or saved[key] != value:
            raise InputError(f"--resume: --{key.replace('_', '-')} {_show(value)} conflicts with the sweep in "
                             f"{out}, which was started with {key} = {_show(saved.get(key))}; "
                             f"leave the flag out to continue it")
    return plan


def _show(value: Any) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 80 else text[:77] + "..."


def resume_plan(out: Path, kind: str, given: dict[str, Any], config_path: Path | None = None,
                overrides: Sequence[str] | None = None, settings_model: Any = None,
                scenarios: Callable[[Any], Sequence[str]] | None = None):
    """(config, settings) of ``--resume`` for a ``kind`` run in ``out``: the plan's config
    and settings; every given flag (``given`` as in :func:`resume_settings`) and a given
    ``--config``/``--set`` must agree with them, and a disagreement names the setting or key.

    The plan is read as strictly as the command line (M6): its settings are validated by
    ``settings_model`` (a pydantic model; its dump is returned) and its scenarios must be in
    ``scenarios(config)``; a problem is an InputError naming the plan's field."""
    from pumpdiag_cli.config import load_config, validate

    plan = resume_settings(out, given, kind=kind)
    where = Path(out) / PLAN_FILE
    config = validate(plan["config"], f"{where}")
    settings = plan["settings"]
    if settings_model is not None:
        settings = checked_settings(settings, settings_model, where)
    if scenarios is not None:
        known = list(scenarios(config))
        for name in settings.get("scenarios", ()):
            if name not in known:
                raise InputError(f"--resume: {where}: settings.scenarios: {name!r} is not a scenario of the plan's "
                                 f"config (choose from {', '.join(known)})")
    if config_path is not None or overrides:
        check_resumed_config(plan, load_config(config_path, list(overrides or [])).model_dump(mode="json"), out)
    return config, settings


def checked_settings(settings: dict[str, Any], model: Any, where: Path) -> dict[str, Any]:
    """``settings`` validated by the pydantic ``model``; InputError naming the first bad field."""
    from pydantic import ValidationError

    try:
        return model.model_validate(settings).model_dump()
    except ValidationError as err:
        item = err.errors()[0]
        field = ".".join(str(p) for p in ("settings", *item["loc"]))
        msg = "required key is missing" if item["type"] == "missing" else item["msg"]
        got = "" if item["type"] == "missing" else f" (got {_show(item.get('input'))})"
        raise InputError(f"--resume: {where}: {field}: {msg}{got}; start the sweep afresh in a new folder") from None


def check_resumed_config(plan: dict[str, Any], config_dump: dict[str, Any], out: Path) -> None:
    """A --config/--set given with --resume must resolve to the plan's configuration."""
    diff = differing_keys(plan["config"], config_dump)
    if diff:
        shown = ", ".join(diff[:5]) + (f" and {len(diff) - 5} more" if len(diff) > 5 else "")
        raise InputError(f"--resume: the configuration differs from the one the sweep in {out} was started "
                         f"with, at {shown}; leave out --config/--set to continue it")


# ---------------------------------------------------------------- progress

class Progress:
    """A rich progress bar on a terminal; off a terminal a plain line every ~10 s
    (done/total, rate, ETA) through ``log``."""

    def __init__(self, total: int, label: str, log: Log = _quiet, every: float = PROGRESS_EVERY):
        self.total, self.label, self.log, self.every = total, label, log, every
        self.done = 0
        self.start = self.last = time.monotonic()
        self.bar = None
        if total and sys.stderr.isatty():
            from rich.progress import Progress as RichProgress

            self.bar = RichProgress(transient=False)
            self.bar.start()
            self.task = self.bar.add_task(label, total=total)

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.advance(self.task, n)
            return
        now = time.monotonic()
        if now - self.last >= self.every and self.done < self.total:
            self.last = now
            rate = self.done / max(now - self.start, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            self.log(f"{self.label}: {self.done}/{self.total} chunks, {rate:.2f} chunks/s, ETA {_duration(eta)}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _duration(seconds: float) -> str:
    if seconds == float("inf"):
        return "unknown"
    seconds = int(round(seconds))
    return f"{seconds // 60} min {seconds % 60:02d} s" if seconds >= 60 else f"{seconds} s"


# ---------------------------------------------------------------- chunk files

def start_plan(out: Path, plan: dict[str, Any], resume: bool = False) -> str:
    """Write the plan of a fresh run (its first file), or check a resumed run's saved plan
    against it; the plan's hash. :func:`run_chunked` does this first; a command may call it
    earlier (again is harmless: the same bytes) to begin the run folder before it writes from a thread."""
    key = plan_hash(plan)
    if resume:
        saved = read_plan(out)
        if plan_hash(saved) != key:
            diff = differing_keys(saved, plan)
            raise InputError(f"--resume: the sweep in {out} was started with other settings "
                             f"(they differ at {', '.join(diff[:5])})")
    else:
        runfolder.write_text(Path(out) / PLAN_FILE, json.dumps(plan, indent=2, sort_keys=True, default=str) + "\n")
    return key


def run_chunked(worker: Callable[[Any, Task], Any], tasks: Sequence[Task], *, out: Path, plan: dict[str, Any],
                backend: Backend, shared: Any = None, resume: bool = False, keep_chunks: bool = False,
                result: str = "sweep.csv", log: Log = _quiet, label: str = "sweep") -> Path:
    """Run every task (those a resumed run finished are verified and kept), then join.

    ``worker(shared, task)`` returns a table with the same columns for every task: a pandas
    DataFrame, or a dict of columns (a worker that needs no pandas). ``plan`` identifies the run (its hash is stored with each chunk); it is written
    to ``sweep_plan.json`` on a fresh start, and must equal the saved one on ``resume``.
    Returns the path of ``out/result``, the chunks' rows in task order.
    """
    out = Path(out)
    tasks = list(tasks)
    if not tasks:
        raise InputError("nothing to run: no scenarios or no seeds")
    key = start_plan(out, plan, resume)
    chunk_dir = out / CHUNK_DIR

    todo = []
    for i, task in enumerate(tasks):
        problem = chunk_problem(chunk_dir, task, key) if resume else "new"
        if problem is None:
            continue
        if resume and problem != "missing":
            log(f"chunk {chunk_stem(task)}: {problem}; running it again")
        todo.append(i)
    done = len(tasks) - len(todo)
    log(f"{label}: {len(tasks)} chunks" + (f" ({done} already done)" if done else "")
        + (f" on {backend.jobs} worker(s)" if backend.kind == "joblib" else " on Dask"))

    for i in todo:   # the folder's rules hold for the files the workers write, too
        runfolder.claim(csv_path(chunk_dir, tasks[i]))
    chunk_dir.mkdir(parents=True, exist_ok=True)
    where = chunk_dir if backend.local else None
    progress = Progress(len(todo), label, log)
    began = time.monotonic()
    try:
        for j, done_ in backend.map(worker, shared, [tasks[i] for i in todo], chunk_dir=where):
            task = tasks[todo[j]]
            record = done_ if where is not None else write_chunk_csv(chunk_dir, task, done_)
            write_record(chunk_dir, task, record, key)
            progress.advance()
    finally:
        progress.close()
    if todo:
        log(f"{label}: {len(todo)} chunk(s) done in {time.monotonic() - began:.2f} s")

    path = out / result
    columns = None
    with runfolder.atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        for task in tasks:
            problem = chunk_problem(chunk_dir, task, key)
            if problem is not None:
                raise PumpdiagError(f"chunk {chunk_stem(task)} changed while the sweep ran ({problem})")
            cols, header, body = read_chunk(chunk_dir, task)
            if columns is None:
                columns = cols
                fh.write(header + "\n")
            elif cols != columns:
                raise PumpdiagError(f"chunk {chunk_stem(task)} has columns {cols}, the others {columns}")
            fh.write(body)
    if not keep_chunks:
        for task in tasks:
            for p in (csv_path(chunk_dir, task), meta_path(chunk_dir, task)):
                p.unlink(missing_ok=True)
        try:
            chunk_dir.rmdir()
        except OSError:
            pass   # not empty: something else lives there, and it is not ours to delete
    return path
