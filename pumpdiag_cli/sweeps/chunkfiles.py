"""A sweep's chunk files: each task's rows (CSV) and its record (JSON: the plan's key, the
rows' SHA-256), written by whichever process ran the task and checked before they are joined.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, NamedTuple

from pumpdiag_cli.config import check_safe_name
from pumpdiag_cli.errors import InputError, PumpdiagError
from pumpdiag_cli.io import runfolder, tablefiles


class Task(NamedTuple):
    """One chunk of work: a named scenario (or variant) and a run of seed indices."""

    name: str                 # safe file-name part: letters, digits, _ - + .
    seeds: tuple[int, ...]    # seed indices of this chunk
    args: tuple = ()          # per-task picklable arguments (e.g. a config variant)


def chunk_stem(task: Task) -> str:
    stem = f"{task.name}-{task.seeds[0]:07d}-{task.seeds[-1]:07d}"
    try:
        return check_safe_name(stem, "chunk name")
    except ValueError as exc:
        raise InputError(str(exc)) from None


# ---------------------------------------------------------------- plans and --resume

def meta_path(chunk_dir: Path, task: Task) -> Path:
    return chunk_dir / f"{chunk_stem(task)}.json"


def csv_path(chunk_dir: Path, task: Task) -> Path:
    return chunk_dir / f"{chunk_stem(task)}.csv"


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_chunk_csv(chunk_dir: Path, task: Task, table: Any) -> dict[str, Any]:
    """Write the chunk's CSV (atomically) and verify it: its record's shape and checksum,
    read back from the file."""
    text, columns, rows = tablefiles.csv_text(table)
    path = csv_path(chunk_dir, task)
    with runfolder.atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    data = path.read_bytes()
    if data != text.encode("utf-8"):
        raise PumpdiagError(f"chunk {chunk_stem(task)} reads back other bytes than were written")
    return {"rows": rows, "columns": columns, "sha256": hashlib.sha256(data).hexdigest()}


def write_record(chunk_dir: Path, task: Task, record: dict[str, Any], key: str) -> None:
    """The chunk's record, written last (a chunk without one is unfinished); the CSV, which
    a worker process may have written, is recorded as this run's file."""
    runfolder.adopt(csv_path(chunk_dir, task))
    meta = {"plan": key, "name": task.name, "seeds": list(task.seeds), "rows": int(record["rows"]),
            "columns": list(record["columns"]), "sha256": record["sha256"]}
    runfolder.write_text(meta_path(chunk_dir, task), json.dumps(meta) + "\n")


def chunk_problem(chunk_dir: Path, task: Task, key: str) -> str | None:
    """Why the chunk file of ``task`` cannot be trusted, or None if it can."""
    csv, meta = csv_path(chunk_dir, task), meta_path(chunk_dir, task)
    if not csv.is_file() or not meta.is_file():
        return "missing"
    try:
        record = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return "its record is unreadable"
    if not isinstance(record, dict) or record.get("plan") != key:
        return "it belongs to another sweep plan"
    if record.get("name") != task.name or record.get("seeds") != list(task.seeds):
        return "it holds other seeds"
    if record.get("sha256") != sha256(csv):
        return "its bytes changed (truncated or edited)"
    return None


def read_chunk(chunk_dir: Path, task: Task) -> tuple[list[str], str, str]:
    """(columns, header line, data lines) of a verified chunk, its shape checked against
    its record: the header names the recorded columns, the body has the recorded rows."""
    meta = json.loads(meta_path(chunk_dir, task).read_text(encoding="utf-8"))
    text = csv_path(chunk_dir, task).read_text(encoding="utf-8")
    header, _, body = text.partition("\n")
    columns = header.split(",")
    rows = body.count("\n")
    if columns != meta["columns"] or rows != meta["rows"] or (body and not body.endswith("\n")):
        raise PumpdiagError(f"chunk {chunk_stem(task)} does not match its record "
                            f"({rows} rows of {columns}, recorded {meta['rows']} of {meta['columns']})")
    return columns, header, body


# ---------------------------------------------------------------- the run

