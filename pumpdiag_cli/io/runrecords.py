"""What a run folder says about the pumpdiag runs that wrote into it: the files its
``manifest.json`` and ``INCOMPLETE`` list, each with its size and SHA-256 (the proof that the
file on disk is still the one a run wrote), and the runs' ids (``run.log``'s headers name them).

The ``files`` of a manifest are ``{"path", "size", "sha256"}`` entries; an earlier
manifest's plain list of names is read too, but such a name proves nothing (no hash). An
``INCOMPLETE`` lists one file a line as ``<sha256> <size> <path>``; a line of a path alone
(written before hashes were kept) proves nothing either.
"""

from __future__ import annotations

import json
import re
import secrets
from pathlib import Path
from typing import Any, NamedTuple

from pumpdiag_cli.io import filecheck

INCOMPLETE_FILE = "INCOMPLETE"
MANIFEST_FILE = "manifest.json"
RUN_LOG = "run.log"

_HASH_LINE = re.compile(r"^([0-9a-f]{64}) (\d+) (.+)$")
_RUN_ID = re.compile(r"\(run ([0-9a-f]{16})[,)]")
#: The first line of a pumpdiag INCOMPLETE and of each run's part of a run.log.
MARK_PREFIX = "# pumpdiag "

Print = tuple[int, str]   # (size, SHA-256 hex)


def new_run_id() -> str:
    return secrets.token_hex(8)


class Earlier(NamedTuple):
    """What the folder's records say."""

    files: dict[str, Print | None]   # relative path → its size and hash, or None (none recorded)
    run_ids: frozenset[str]          # runs whose run.log part may be kept or replaced
    manifest: str                    # "none", "pumpdiag" (a pumpdiag manifest) or "foreign"
    marker: str                      # "none", "pumpdiag" or "foreign" (INCOMPLETE)


def safe_relative(rel: str) -> bool:
    p = Path(rel)
    return not p.is_absolute() and ".." not in p.parts and rel not in ("", ".") and "\n" not in rel


def manifest_entry(rel: str, fp: Print | None) -> dict[str, Any]:
    return {"path": rel} if fp is None else {"path": rel, "size": fp[0], "sha256": fp[1]}


def marker_line(rel: str, fp: Print) -> str:
    return f"{fp[1]} {fp[0]} {rel}\n"


def _manifest_files(files: Any) -> dict[str, Print | None]:
    found: dict[str, Print | None] = {}
    if not isinstance(files, list):
        return found
    for item in files:
        if isinstance(item, str) and safe_relative(item):
            found[item] = None          # an earlier manifest's plain name: no proof
        elif isinstance(item, dict) and isinstance(item.get("path"), str) and safe_relative(item["path"]):
            size, digest = item.get("size"), item.get("sha256")
            ok = isinstance(size, int) and isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest)
            found[item["path"]] = (size, digest) if ok else None
    return found


def read_earlier(folder: Path) -> Earlier:
    files: dict[str, Print | None] = {}
    ids: set[str] = set()
    manifest, marker = "none", "none"
    if filecheck.kind(folder / MANIFEST_FILE) is not None:
        manifest = "foreign"
        text = filecheck.read_text(folder / MANIFEST_FILE)
        try:
            data = json.loads(text) if text is not None else None
        except json.JSONDecodeError:
            data = None
        if isinstance(data, dict) and "pumpdiag" in data:
            manifest = "pumpdiag"
            files.update(_manifest_files(data.get("files")))
            if isinstance(data.get("run"), str):
                ids.add(data["run"])
    if filecheck.kind(folder / INCOMPLETE_FILE) is not None:
        marker = "foreign"
        text = filecheck.read_text(folder / INCOMPLETE_FILE)
        lines = text.splitlines() if text is not None else []
        if lines and lines[0].startswith(MARK_PREFIX):
            marker = "pumpdiag"
            found = _RUN_ID.search(lines[0])
            if found:
                ids.add(found.group(1))
            for line in lines[1:]:
                if not line or line.startswith("#"):
                    continue
                hashed = _HASH_LINE.match(line)
                if hashed and safe_relative(hashed.group(3)):
                    files[hashed.group(3)] = (int(hashed.group(2)), hashed.group(1))
                elif not hashed and safe_relative(line):
                    files.setdefault(line, None)
    return Earlier(files, frozenset(ids), manifest, marker)


def log_header(version: str, run_id: str | None, command_line: str) -> str:
    return f"{MARK_PREFIX}{version}" + (f" (run {run_id})" if run_id else "") + f": {command_line}\n"


def log_run_id(text: str) -> str | None:
    """The run that wrote the last part of a run.log (its last header's id), or None."""
    for line in reversed(text.splitlines()):
        if line.startswith(MARK_PREFIX):
            found = _RUN_ID.search(line)
            return found.group(1) if found else None
    return None
