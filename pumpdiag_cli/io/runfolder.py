"""Run folders: the lock, the INCOMPLETE mark, atomic writes inside a run, and what a run
wrote (for its manifest). Every file pumpdiag writes goes through :func:`atomic_path`.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime as _dt
import json
import os
import platform
import re
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from pumpdiag_cli.config import check_safe_name
from pumpdiag_cli.errors import InputError

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    pass

#: Writers still saving files in the background (figures): a manifest waits for them, a
#: forked child forgets them.
PENDING_WRITERS: list = []


# ---------------------------------------------------------------- atomic writes

@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder, moved over ``path`` only if the block succeeds.

    The file gets the mode the umask gives a new file (0644 under 022; ``mkstemp`` alone
    would make it 0600). Inside a run folder (:func:`run_folder`) the first write takes the
    folder's lock and marks it incomplete, and every file written is recorded for the
    manifest; a file there that no pumpdiag run wrote is never overwritten.
    """
    path = Path(path)
    run = run_of(path)
    if run is not None:
        run.before_write(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        os.chmod(tmp_path, 0o666 & ~_umask())
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
        if run is not None:
            run.wrote(path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask (os.umask can only be read by setting it, so under a lock)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def write_text(path: Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def claim(path: Path) -> None:
    """Before another process (a sweep's worker) writes ``path``: the checks of this
    process's own writes (the folder locked and marked incomplete, no foreign file replaced)."""
    run = run_of(Path(path))
    if run is not None:
        run.before_write(Path(path))


def adopt(path: Path) -> None:
    """Record ``path``, written atomically by another process (a sweep's worker) after
    :func:`claim`, as a file of this run (listed by ``INCOMPLETE`` and the manifest)."""
    run = run_of(Path(path))
    if run is not None:
        run.wrote(Path(path))


# ---------------------------------------------------------------- run folders

def safe_child(folder: Path, name: str) -> Path:
    """``folder / name`` for a name that came from a config or file; refuses escapes."""
    try:
        check_safe_name(name, "name")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return Path(folder) / name


#: Files pumpdiag keeps in a run folder besides the results.
LOCK_FILE = ".pumpdiag.lock"
INCOMPLETE_FILE = "INCOMPLETE"
MANIFEST_FILE = "manifest.json"
RUN_LOG = "run.log"
#: A temporary file of :func:`atomic_path` (``.<name>.<8 random characters>.tmp``).
TMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")
#: Longest --out accepted, leaving room for the names of the files written inside.
_NAME_MAX, _PATH_MAX, _ROOM = 255, 4096, 100


def run_folder(out: Path | None, command: str, force: bool = False, results: Path = Path("results"),
               *, resume: bool = False) -> Path:
    """The folder a run writes to: ``--out`` or ``results/<command>-<UTC time>``.

    The folder must be new or empty, unless ``force`` (an earlier pumpdiag run there is
    replaced: the files its manifest lists are deleted, any other file is left alone and
    never overwritten) or ``resume`` (a killed sweep continues). It is checked here, before
    any work, for being writable, not the filesystem root, not too long a path, and not
    locked by a running pumpdiag. Nothing is created until the first file is written: then
    the folder is locked (``.pumpdiag.lock``) and marked incomplete (``INCOMPLETE``, which
    lists the files written so far) until :func:`write_manifest` writes the manifest last.
    """
    if out is None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
        out = results / f"{command}-{stamp}"
        n = 1
        while out.exists():
            n += 1
            out = results / f"{command}-{stamp}-{n}"
    out = Path(out)
    if force and resume:
        raise InputError("--force and --resume contradict each other: --force replaces the run in --out, "
                         "--resume continues it; pass one")
    where = Path(os.path.abspath(out))
    if where.resolve() == Path(where.anchor):
        raise InputError(f"--out {out}: refusing to write a run into the filesystem root")
    too_long = [part for part in where.parts if len(os.fsencode(part)) > _NAME_MAX]
    if too_long:
        raise InputError(f"--out: the folder name {too_long[0][:40]}… has {len(os.fsencode(too_long[0]))} bytes; "
                         f"at most {_NAME_MAX} are allowed")
    if len(os.fsencode(str(where))) > _PATH_MAX - _ROOM:
        raise InputError(f"--out: the path has {len(os.fsencode(str(where)))} bytes; at most {_PATH_MAX - _ROOM}, "
                         "so that the files inside fit too")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    run = _Run(where, out, command, force, resume)
    run.check()
    _RUNS[:] = [r for r in _RUNS if r.folder != where]
    _RUNS.append(run)
    return out  # created by the first file written, so a run refused up front leaves nothing


def run_of(path: Path) -> _Run | None:
    if not _RUNS:
        return None
    where = Path(os.path.abspath(path))
    for run in _RUNS:
        if where.is_relative_to(run.folder):
            return run
    return None


def forked_child() -> None:
    """What a process forked from a run does first (a sweep's worker, a :class:`ForkedJob`).

    The run folders and their locks are the parent's: it forgets them, without touching a
    file (its own writes are plain atomic writes, which the parent claims and adopts). It
    ignores Ctrl-C and takes SIGTERM's default: the parent, which gets them too, stops it.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _RUNS.clear()
    _OWN_LOCKS.clear()
    PENDING_WRITERS.clear()   # the parent's: this process saves its figures itself


def close_runs() -> None:
    """End every run folder of this process that no manifest finished (a refused, failed or
    interrupted run): release its lock; a folder the run created and wrote nothing into is
    removed, one it wrote into keeps its ``INCOMPLETE`` mark."""
    while _RUNS:
        _RUNS.pop().close()


class _Run:
    """The state of one run folder while a run writes to it."""

    def __init__(self, folder: Path, shown: Path, command: str, force: bool, resume: bool):
        self.folder, self.shown, self.command = folder, shown, command
        self.force, self.resume = force, resume
        self.created = not folder.exists()
        self.begun = False
        self.locked = False
        self.written: dict[str, None] = {}   # relative paths, in the order written
        self.earlier: set[str] = set()       # written by earlier pumpdiag runs here
        self.legacy = False                  # an earlier manifest that lists no files
        self.snapshot: frozenset[str] = frozenset()
        self.mutex = threading.RLock()

    # -- before any work
    def check(self) -> None:
        if self.created:
            parent = self.folder.parent
            while not parent.exists():
                parent = parent.parent
            if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(f"--out {self.shown} cannot be created: {parent} is not a writable folder")
            return
        if not os.access(self.folder, os.W_OK | os.X_OK):
            raise InputError(f"--out {self.shown} is not writable")
        holder = _lock_holder(self.folder / LOCK_FILE)
        if holder is not None:
            raise InputError(f"--out {self.shown} is locked by a running pumpdiag ({holder}); wait for it to "
                             f"finish or choose another --out (if no run is writing there, delete {LOCK_FILE})")
        self.snapshot = frozenset(self._contents())
        self.earlier, self.legacy = self._earlier_files()
        if not self.snapshot:
            return
        if not (self.force or self.resume):
            shown = sorted(self.snapshot)
            listed = ", ".join(shown[:3]) + (f" and {len(shown) - 3} more" if len(shown) > 3 else "")
            state = " (an incomplete run)" if INCOMPLETE_FILE in self.snapshot else ""
            raise InputError(f"--out {self.shown} already holds files{state}: {listed}; a run folder must be new "
                             "or empty, so that two runs never mix: choose another --out, or pass --force to "
                             "replace the earlier pumpdiag run there (files it did not write are kept)"
                             + (", or --resume to continue a killed sweep" if "sweep" in self.command else ""))
        for name in ("config.yaml", MANIFEST_FILE):
            if name in self.snapshot and not self._ours(name):
                raise InputError(f"--out {self.shown}: {name} there was not written by a pumpdiag run (your own "
                                 "file?); pumpdiag will not overwrite it: choose another --out")

    def _contents(self) -> list[str]:
        """Entries of the folder that count: not the lock of a dead run, not stale temporary files."""
        names = []
        for entry in os.scandir(self.folder):
            if entry.name == LOCK_FILE or (TMP_NAME.match(entry.name) and entry.is_file()):
                continue
            names.append(entry.name)
        return names

    def _earlier_files(self) -> tuple[set[str], bool]:
        earlier: set[str] = set()
        legacy = False
        manifest = self.folder / MANIFEST_FILE
        if manifest.is_file():
            try:
                data = json.loads(manifest.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                data = None
            if isinstance(data, dict) and "pumpdiag" in data:
                earlier.add(RUN_LOG)   # the CLI writes it after the manifest
                files = data.get("files")
                if isinstance(files, list):
                    earlier |= {f for f in files if isinstance(f, str) and _safe_relative(f)}
                else:
                    legacy = True   # written before manifests listed their files
        marker = self.folder / INCOMPLETE_FILE
        if marker.is_file():
            earlier |= set(_marker_files(marker))
            earlier |= {INCOMPLETE_FILE, RUN_LOG}
        return earlier, legacy

    def _ours(self, rel: str) -> bool:
        """May this run replace ``rel``? What it wrote, what earlier pumpdiag runs wrote, and,
        when resuming, everything (the folder is the sweep being continued)."""
        return rel in self.written or rel in self.earlier or self.legacy or self.resume

    # -- the first write
    def before_write(self, path: Path) -> None:
        with self.mutex:   # a run may write from two threads (a sweep saves its model beside the chunks)
            if not self.begun:
                self.begin()
        rel = self.rel(path)
        if path.exists() and not self._ours(rel):
            raise InputError(f"{path} exists and was not written by a pumpdiag run; pumpdiag will not overwrite "
                             "it: choose another --out")

    def begin(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock()
        self.begun = True
        try:
            now_there = frozenset(self._contents())
            if now_there - self.snapshot - {INCOMPLETE_FILE}:
                raise InputError(f"--out {self.shown}: another run wrote into the folder meanwhile "
                                 f"({', '.join(sorted(now_there - self.snapshot)[:3])}); choose another --out")
            self._remove_stale_temporaries()
            kept: list[str] = []
            manifest = self.folder / MANIFEST_FILE
            if manifest.exists() and self._ours(MANIFEST_FILE):
                manifest.unlink()   # first of all: from now on the folder is not complete
            if self.force:
                self._remove_earlier()
            elif self.resume:
                kept = sorted(f for f in self.earlier - {INCOMPLETE_FILE, MANIFEST_FILE}
                              if (self.folder / f).is_file())
            with open(self.folder / INCOMPLETE_FILE, "w", encoding="utf-8") as fh:
                fh.write(f"# pumpdiag {self.command} (pid {os.getpid()}, started {now()}): this folder is "
                         f"incomplete until {MANIFEST_FILE} is written; files written so far:\n")
                fh.writelines(f"{f}\n" for f in kept)
            os.chmod(self.folder / INCOMPLETE_FILE, 0o666 & ~_umask())
            for f in kept:
                self.written[f] = None
        except BaseException:
            self._unlock()
            self.begun = False
            raise

    def _lock(self) -> None:
        lock = self.folder / LOCK_FILE
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                holder = _lock_holder(lock)
                if holder is not None:
                    raise InputError(f"--out {self.shown} is locked by a running pumpdiag ({holder}); "
                                     "a second run into the same folder is refused") from None
                lock.unlink(missing_ok=True)   # a dead run's lock
                continue
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump({"pid": os.getpid(), "host": platform.node(), "command": self.command,
                           "started": now()}, fh)
            self.locked = True
            _OWN_LOCKS.add(lock)
            return
        raise InputError(f"--out {self.shown}: cannot take the folder's lock {lock}")

    def _unlock(self) -> None:
        if self.locked:
            lock = self.folder / LOCK_FILE
            lock.unlink(missing_ok=True)
            _OWN_LOCKS.discard(lock)
            self.locked = False

    def _remove_stale_temporaries(self) -> None:
        """``.tmp`` files a killed run left (the lock is ours, so no live run writes here)."""
        for root, _dirs, files in os.walk(self.folder):
            for name in files:
                if TMP_NAME.match(name):
                    Path(root, name).unlink(missing_ok=True)

    def _remove_earlier(self) -> None:
        """--force: delete what earlier pumpdiag runs recorded writing here, nothing else."""
        folders = set()
        for rel in sorted(self.earlier):
            target = self.folder / rel
            if target.is_file() or target.is_symlink():
                target.unlink()
                folders.update(p for p in Path(rel).parents if p != Path("."))
        for rel in sorted(folders, key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(OSError):
                (self.folder / rel).rmdir()   # only if now empty

    # -- while writing
    def rel(self, path: Path) -> str:
        return Path(os.path.abspath(path)).relative_to(self.folder).as_posix()

    def wrote(self, path: Path) -> None:
        rel = self.rel(path)
        with self.mutex:
            if rel in self.written or rel == MANIFEST_FILE:
                return
            self.written[rel] = None
            with open(self.folder / INCOMPLETE_FILE, "a", encoding="utf-8") as fh:
                fh.write(rel + "\n")

    def files(self) -> list[str]:
        """What this run wrote and is still there (a sweep deletes its chunks), and the manifest."""
        return sorted({*(f for f in self.written if (self.folder / f).is_file()), MANIFEST_FILE})

    def files_under(self, folder: Path) -> list[str]:
        """:meth:`files` inside ``folder`` (a section's folder of this run, such as
        reproduce's ``mismatch/``), relative to it, with its own manifest."""
        prefix = self.rel(Path(folder) / MANIFEST_FILE).rpartition("/")[0] + "/"
        return sorted({*(f.removeprefix(prefix) for f in self.written
                         if f.startswith(prefix) and (self.folder / f).is_file()), MANIFEST_FILE})

    # -- the end
    def finish(self) -> None:
        (self.folder / INCOMPLETE_FILE).unlink(missing_ok=True)
        self._unlock()

    def close(self) -> None:
        if not self.begun:
            return
        if self.created and not any(f for f in self.written if (self.folder / f).exists()):
            (self.folder / INCOMPLETE_FILE).unlink(missing_ok=True)
            self._unlock()
            with contextlib.suppress(OSError):
                self.folder.rmdir()
            return
        self._unlock()

def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def end_run(run: _Run) -> None:
    """A run's manifest is written: its folder is finished (mark and lock gone) and forgotten."""
    run.finish()
    _RUNS.remove(run)


_RUNS: list[_Run] = []
#: Locks this process holds, released at exit whatever happens (SIGTERM included).
_OWN_LOCKS: set[Path] = set()


@atexit.register
def _release_own_locks() -> None:
    for lock in list(_OWN_LOCKS):
        with contextlib.suppress(OSError):
            lock.unlink()


def _lock_holder(lock: Path) -> str | None:
    """Who holds ``lock``, or None if nobody does (no lock, or a dead process's)."""
    try:
        text = lock.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError:
        return "an unreadable lock"
    try:
        info = json.loads(text)
        pid, host = int(info["pid"]), str(info["host"])
    except (ValueError, KeyError, TypeError):
        # half-written by a run killed at that instant: stale once it is a few seconds old
        try:
            age = _dt.datetime.now().timestamp() - lock.stat().st_mtime
        except OSError:
            return None
        return None if age > 10 else "a lock being written"
    who = f"pid {pid} on {host}, {info.get('command', '?')} since {info.get('started', '?')}"
    if host != platform.node():
        return who   # another machine's process: cannot tell whether it lives
    if pid == os.getpid():
        return who if lock in _OWN_LOCKS else None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return who
    return who


def _marker_files(marker: Path) -> list[str]:
    try:
        lines = marker.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return []
    return [line for line in lines if line and not line.startswith("#") and _safe_relative(line)]


def _safe_relative(rel: str) -> bool:
    p = Path(rel)
    return not p.is_absolute() and ".." not in p.parts and rel not in ("", ".")


