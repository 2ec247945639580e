"""A run folder's lock (``.pumpdiag.lock``): who holds it, taking it, releasing it at exit.

The lock must be a regular file: a FIFO, a symbolic link or a folder in its place is
refused at once, naming it (a FIFO would block the open; a link would point the lock's
writes elsewhere).
"""

from __future__ import annotations

import atexit
import contextlib
import datetime as _dt
import json
import os
import platform
from pathlib import Path

from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import filecheck

LOCK_FILE = ".pumpdiag.lock"
#: Locks this process holds, released at exit whatever happens (SIGTERM included).
OWN_LOCKS: set[Path] = set()


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _refuse_odd(lock: Path, shown: Path) -> None:
    what = filecheck.kind(lock)
    if what not in (None, "file"):
        raise InputError(f"--out {shown}: {lock} is {filecheck.describe(what)}, not a pumpdiag lock; pumpdiag "
                         f"will not use it: remove it (if no run is writing there) or choose another --out")


def holder(lock: Path, shown: Path | None = None) -> str | None:
    """Who holds ``lock``, or None if nobody does (no lock, or a dead process's)."""
    _refuse_odd(lock, shown or lock.parent)
    try:
        fd = filecheck.open_regular(lock)
    except FileNotFoundError:
        return None
    except InputError:
        _refuse_odd(lock, shown or lock.parent)
        raise
    except OSError:
        return "an unreadable lock"
    with os.fdopen(fd, "rb") as fh:
        try:
            text = fh.read(1 << 16).decode("utf-8", "replace")
        except OSError:
            return "an unreadable lock"
    try:
        info = json.loads(text)
        pid, host = int(info["pid"]), str(info["host"])
    except (ValueError, KeyError, TypeError):
        # half-written by a run killed at that instant: stale once it is a few seconds old
        try:
            age = _dt.datetime.now().timestamp() - lock.lstat().st_mtime
        except OSError:
            return None
        return None if age > 10 else "a lock being written"
    who = f"pid {pid} on {host}, {info.get('command', '?')} since {info.get('started', '?')}"
    if host != platform.node():
        return who   # another machine's process: cannot tell whether it lives
    if pid == os.getpid():
        return who if lock in OWN_LOCKS else None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return who
    return who


def take(folder: Path, shown: Path, command: str) -> Path:
    """Take ``folder``'s lock (clearing a dead run's); an InputError if a live run holds it."""
    lock = folder / LOCK_FILE
    for _ in range(2):
        _refuse_odd(lock, shown)
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_NOFOLLOW, 0o666)
        except FileExistsError:
            who = holder(lock, shown)
            if who is not None:
                raise InputError(f"--out {shown} is locked by a running pumpdiag ({who}); "
                                 "a second run into the same folder is refused") from None
            lock.unlink(missing_ok=True)   # a dead run's lock (a regular file: checked above)
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump({"pid": os.getpid(), "host": platform.node(), "command": command, "started": now()}, fh)
        OWN_LOCKS.add(lock)
        return lock
    raise InputError(f"--out {shown}: cannot take the folder's lock {lock}")


def release(lock: Path) -> None:
    if filecheck.kind(lock) == "file":
        lock.unlink(missing_ok=True)
    OWN_LOCKS.discard(lock)


@atexit.register
def _release_own_locks() -> None:
    for lock in list(OWN_LOCKS):
        with contextlib.suppress(OSError):
            if filecheck.kind(lock) == "file":
                lock.unlink()
