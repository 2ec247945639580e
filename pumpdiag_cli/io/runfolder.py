"""Run folders: the INCOMPLETE mark, atomic writes inside a run, and what a run wrote (for
its manifest). Every file pumpdiag writes goes through :func:`atomic_path`.

A run touches only what is its own: every path it writes, deletes or reads back must stay
inside the run folder once resolved (a symbolic link to elsewhere, at the name or in a
subfolder, is refused), and ``--force`` deletes only files whose size and SHA-256 still
match what a pumpdiag run recorded writing (:mod:`pumpdiag_cli.io.runrecords`). The lock
is :mod:`pumpdiag_cli.io.runlock`; safe opening and hashing :mod:`pumpdiag_cli.io.filecheck`.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import re
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pumpdiag_cli.config import check_safe_name
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.io import filecheck, runlock
from pumpdiag_cli.io.runlock import LOCK_FILE, now
from pumpdiag_cli.io.runrecords import (
    INCOMPLETE_FILE,
    MANIFEST_FILE,
    RUN_LOG,
    Earlier,
    Print,
    log_run_id,
    manifest_entry,
    marker_line,
    new_run_id,
    read_earlier,
)

__all__ = ["INCOMPLETE_FILE", "LOCK_FILE", "MANIFEST_FILE", "RUN_LOG", "now"]

#: Writers still saving files in the background (figures): a manifest waits for them, a forked child forgets them.
PENDING_WRITERS: list = []
#: In a process forked to write files of its parent's run (a figure): the parent's pid.
_PARENT: list[int] = []


class ParentGone(BaseException):
    """A forked writer's parent run has ended: its file must not appear in the folder now."""


# ---------------------------------------------------------------- atomic writes

@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder, moved over ``path`` only if the block succeeds.

    The file gets the umask's mode (0644 under 022; ``mkstemp`` alone gives 0600). Inside a
    run folder (:func:`run_folder`) the first write takes the folder's lock and marks it
    incomplete, and every file written is recorded for the manifest; a file there that no
    pumpdiag run wrote, or a symbolic link, is never replaced."""
    path = Path(path)
    run = run_of(path)
    if run is not None:
        run.before_write(path)
    elif filecheck.kind(path) == "link":
        raise InputError(f"{path} is a symbolic link; pumpdiag will not write through or over it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = None
    try:   # a SIGTERM or Ctrl-C while the file is made is raised once tmp_path is set: the finally removes it
        with filecheck.signals_held():
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            tmp_path = Path(tmp)
        os.close(fd)
        os.chmod(tmp_path, 0o666 & ~filecheck.umask())
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        if _PARENT and os.getppid() != _PARENT[0]:
            raise ParentGone()   # the run that wanted this file has ended: it would be nobody's
        if run is not None:
            run.check_place(path)   # again, now that the folders exist
        elif filecheck.kind(path) == "link":
            raise InputError(f"{path} is a symbolic link; pumpdiag will not write through or over it")
        os.replace(tmp_path, path)
        if run is not None:
            run.wrote(path)
    finally:
        if tmp_path is not None and tmp_path.exists():
            tmp_path.unlink()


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


#: A temporary file of :func:`atomic_path` (``.<name>.<8 random characters>.tmp``).
TMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")


def run_folder(out: Path | None, command: str, force: bool = False, results: Path = Path("results"),
               *, resume: bool = False, log: Callable[[str], None] | None = None) -> Path:
    """The folder a run writes to: ``--out`` or ``results/<command>-<UTC time>``.

    The folder must be new or empty, unless ``force`` (an earlier pumpdiag run there is
    replaced: the files its manifest lists whose size and SHA-256 still match are deleted,
    any other file is left alone, said so through ``log``, and never overwritten) or
    ``resume`` (a killed sweep continues). It is checked here, before any work, for being
    writable, not the filesystem root, not too long a path, and not locked by a running
    pumpdiag. Nothing is created until the first file is written: then the folder is locked
    (``.pumpdiag.lock``) and marked incomplete (``INCOMPLETE``, which lists the files written
    so far with their hashes) until :func:`write_manifest` writes the manifest last.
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
    where = filecheck.usable_out(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    run = _Run(where, out, command, force, resume, log)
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


def forked_child(parent: int | None = None) -> None:
    """What a process forked from a run does first (a sweep's worker, a :class:`ForkedJob`).

    It forgets the parent's locks, touching no file. A sweep's worker forgets the runs too
    (the parent claims and adopts its atomic writes); given its ``parent``'s pid (a figure's
    process) it keeps them to list each file it writes in ``INCOMPLETE`` at once, writes
    nothing once the parent has gone, and dies with it (Linux). It ignores Ctrl-C and takes
    SIGTERM's default: the parent, which gets them too, stops it.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    runlock.OWN_LOCKS.clear()
    PENDING_WRITERS.clear()   # the parent's: this process saves its figures itself
    if parent is None:
        _RUNS.clear()
        return
    _PARENT[:] = [parent]
    _die_with_parent()
    for run in _RUNS:
        run.child = True


def child_runs() -> list[tuple[Path, Path, str]]:
    """The runs begun here, for a figure process forked before them (:func:`as_child_runs`)."""
    return [(run.folder, run.shown, run.real) for run in _RUNS if run.begun]


def as_child_runs(runs: list[tuple[Path, Path, str]]) -> None:
    """In that process: the runs, kept as :func:`forked_child` keeps its parent's (each file
    written checked against its folder and listed in ``INCOMPLETE`` at once)."""
    _RUNS[:] = [_Run(Path(folder), Path(shown), "figure", False, False) for folder, shown, _ in runs]
    for run, (*_, real) in zip(_RUNS, runs):
        run.real, run.begun, run.child = real, True, True


def _die_with_parent() -> None:
    """Linux's PR_SET_PDEATHSIG: SIGKILL this process when its parent dies."""
    import ctypes

    with contextlib.suppress(OSError, AttributeError, TypeError):
        libc = ctypes.CDLL(None, use_errno=True)   # the loaded libc (find_library would run ldconfig)
        libc.prctl(1, 9, 0, 0, 0)   # PR_SET_PDEATHSIG, SIGKILL
    if _PARENT and os.getppid() != _PARENT[0]:
        os._exit(1)   # the parent died before the signal was set up


def close_runs() -> None:
    """End every run folder of this process that no manifest finished (a refused, failed or
    interrupted run): release its lock; a folder the run created and wrote nothing into is
    removed, one it wrote into keeps its ``INCOMPLETE`` mark."""
    while _RUNS:
        _RUNS.pop().close()


class _Run:
    """The state of one run folder while a run writes to it."""

    def __init__(self, folder: Path, shown: Path, command: str, force: bool, resume: bool,
                 log: Callable[[str], None] | None = None):
        self.folder, self.shown, self.command = folder, shown, command
        self.force, self.resume, self.log = force, resume, log
        self.run_id = new_run_id()
        self.real = os.path.realpath(folder)
        self.created = not folder.exists()
        self.begun = False
        self.child = False                   # in a figure's forked process
        self.lock: Path | None = None
        self.written: dict[str, Print] = {}  # relative path → (size, SHA-256), in the order written
        self.earlier = Earlier({}, frozenset(), "none", "none")
        self._matched: dict[str, bool] = {}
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
        holder = runlock.holder(self.folder / LOCK_FILE, self.shown)
        if holder is not None:
            raise InputError(f"--out {self.shown} is locked by a running pumpdiag ({holder}); wait for it to "
                             f"finish or choose another --out (if no run is writing there, delete {LOCK_FILE})")
        self.snapshot = frozenset(self._contents())
        self.earlier = read_earlier(self.folder)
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
        for name in ("config.yaml", MANIFEST_FILE, INCOMPLETE_FILE, RUN_LOG):
            if name not in self.snapshot or self._ours(name):
                continue
            if name == MANIFEST_FILE and self.earlier.manifest == "pumpdiag":
                raise InputError(f"--out {self.shown}: {MANIFEST_FILE} there does not prove that a pumpdiag run "
                                 "wrote the files it lists (it records no size and SHA-256 for them, or they no "
                                 "longer match); pumpdiag will not delete or overwrite them: choose another --out, "
                                 "or remove the earlier run's files yourself")
            raise InputError(f"--out {self.shown}: {name} there was not written by a pumpdiag run (your own "
                             "file?); pumpdiag will not overwrite it: choose another --out")

    def _contents(self) -> list[str]:
        """Entries of the folder that count: not the lock of a dead run, not stale temporary files."""
        names = []
        for entry in os.scandir(self.folder):
            if entry.name == LOCK_FILE or (TMP_NAME.match(entry.name) and entry.is_file(follow_symlinks=False)):
                continue
            names.append(entry.name)
        return names

    def _matches(self, rel: str) -> bool:
        """Is ``rel`` a regular file inside the folder whose size and SHA-256 are an earlier run's record?"""
        if rel not in self._matched:
            recorded = self.earlier.files.get(rel)
            path = self.folder / rel
            self._matched[rel] = (recorded is not None and filecheck.inside(self.real, path)
                                  and filecheck.fingerprint(path) == recorded)
        return self._matched[rel]

    def _manifest_ours(self) -> bool:
        """A pumpdiag manifest that records hashes, of which those of the files still there
        match at least one (one copied from another folder, or forged, matches none)."""
        hashed = [rel for rel, fp in self.earlier.files.items() if fp is not None]
        there = [rel for rel in hashed if filecheck.kind(self.folder / rel) is not None]
        return self.earlier.manifest == "pumpdiag" and bool(hashed) and (not there or any(map(self._matches, there)))

    def log_ours(self) -> bool:
        """Was ``run.log`` written by a run this folder's records name (its last header's id)?"""
        text = filecheck.read_text(self.folder / RUN_LOG)
        return text is not None and log_run_id(text) in self.earlier.run_ids

    def _ours(self, rel: str) -> bool:
        """May this run replace ``rel``? What it wrote, and what earlier pumpdiag runs recorded
        writing that is unchanged since; when resuming, every regular file inside the folder
        (it is the sweep being continued)."""
        if rel in self.written:
            return True
        path = self.folder / rel
        what = filecheck.kind(path)
        if what is None:
            return True
        if what != "file" or not filecheck.inside(self.real, path):
            return False
        if rel == MANIFEST_FILE:
            return self._manifest_ours()
        if rel == INCOMPLETE_FILE:
            return self.earlier.marker == "pumpdiag"
        if rel == RUN_LOG:
            return self.log_ours()
        return self.resume or self._matches(rel)

    # -- the first write
    def check_place(self, path: Path) -> None:
        """``path`` must stay inside the folder once resolved, and must not be a symbolic link."""
        if not filecheck.inside(self.real, path):
            raise InputError(f"{path} resolves outside the run folder {self.shown} (through a symbolic link); "
                             "pumpdiag will not write there: choose another --out")
        if filecheck.kind(path) in ("link", "other"):
            raise InputError(f"{path} is {filecheck.describe(filecheck.kind(path))}; pumpdiag will not write "
                             "through or over it: remove it or choose another --out")

    def before_write(self, path: Path) -> None:
        if self.child:   # a figure's process: the parent claimed the file
            self.check_place(path)
            return
        with self.mutex:   # a run may write from two threads (a sweep saves its model beside the chunks)
            if not self.begun:
                self.begin()
        self.check_place(path)
        rel = self.rel(path)
        if not self._ours(rel):
            raise InputError(f"{path} exists and was not written by a pumpdiag run; pumpdiag will not overwrite "
                             "it: choose another --out")

    def begin(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.real = os.path.realpath(self.folder)
        self.lock = runlock.take(self.folder, self.shown, self.command)
        self.begun = True
        try:
            now_there = frozenset(self._contents())
            if now_there - self.snapshot - {INCOMPLETE_FILE}:
                raise InputError(f"--out {self.shown}: another run wrote into the folder meanwhile "
                                 f"({', '.join(sorted(now_there - self.snapshot)[:3])}); choose another --out")
            self._remove_stale_temporaries()
            kept: list[str] = []
            manifest = self.folder / MANIFEST_FILE
            if filecheck.kind(manifest) == "file" and self._ours(MANIFEST_FILE):
                manifest.unlink()   # first of all: from now on the folder is not complete
            if self.force:
                self._remove_earlier()
            elif self.resume:
                kept = sorted(f for f in self.earlier.files if f not in (INCOMPLETE_FILE, MANIFEST_FILE, RUN_LOG)
                              and filecheck.kind(self.folder / f) == "file"
                              and filecheck.inside(self.real, self.folder / f))
            prints = {f: fp for f in kept if (fp := filecheck.fingerprint(self.folder / f)) is not None}
            header = (f"# pumpdiag {self.command} (run {self.run_id}, pid {os.getpid()}, started {now()}): this "
                      f"folder is incomplete until {MANIFEST_FILE} is written; files written so far "
                      "(SHA-256, size, path):\n")
            marker = self.folder / INCOMPLETE_FILE
            self.check_place(marker)
            filecheck.write_new(marker, header + "".join(marker_line(f, fp) for f, fp in prints.items()))
            self.written.update(prints)
        except BaseException:
            self._unlock()
            self.begun = False
            raise

    def _unlock(self) -> None:
        if self.lock is not None:
            runlock.release(self.lock)
            self.lock = None

    def _remove_stale_temporaries(self) -> None:
        """``.tmp`` files a killed run left (the lock is ours, so no live run writes here);
        symbolic links to folders are not followed."""
        for root, _dirs, files in os.walk(self.folder):
            for name in files:
                if TMP_NAME.match(name) and filecheck.kind(Path(root, name)) == "file":
                    Path(root, name).unlink(missing_ok=True)

    def _remove_earlier(self) -> None:
        """--force: delete what earlier pumpdiag runs recorded writing here and is unchanged
        since, nothing else; say what is left and why."""
        folders, left = set(), []
        for rel in sorted(self.earlier.files):
            target = self.folder / rel
            what = filecheck.kind(target)
            if rel in (INCOMPLETE_FILE, MANIFEST_FILE, RUN_LOG) or what is None:
                continue
            if not filecheck.inside(self.real, target):
                left.append(f"{rel} (outside the folder, through a symbolic link)")
            elif what != "file":
                left.append(f"{rel} ({filecheck.describe(what)})")
            elif self.earlier.files[rel] is None:
                left.append(f"{rel} (its record has no size and SHA-256, so it cannot be shown to be pumpdiag's)")
            elif not self._matches(rel):
                left.append(f"{rel} (changed since a pumpdiag run wrote it)")
            else:
                target.unlink()
                folders.update(p for p in Path(rel).parents if p != Path("."))
        if filecheck.kind(self.folder / RUN_LOG) == "file" and self.log_ours():
            (self.folder / RUN_LOG).unlink()
        for rel in sorted(folders, key=lambda p: len(p.parts), reverse=True):
            if filecheck.kind(self.folder / rel) == "folder":
                with contextlib.suppress(OSError):
                    (self.folder / rel).rmdir()   # only if now empty
        if left and self.log is not None:
            more = f" and {len(left) - 5} more" if len(left) > 5 else ""
            self.log(f"--force: left in place {len(left)} file(s) an earlier run listed: {'; '.join(left[:5])}{more}")

    # -- while writing
    def rel(self, path: Path) -> str:
        return Path(os.path.abspath(path)).relative_to(self.folder).as_posix()

    def wrote(self, path: Path) -> None:
        rel = self.rel(path)
        fp = filecheck.fingerprint(path)
        if fp is None or rel == MANIFEST_FILE:
            return
        line = marker_line(rel, fp)
        if self.child:   # listed at once, from here: the parent may be stopped before it adopts the file
            with contextlib.suppress(OSError, InputError):
                filecheck.append_line(self.folder / INCOMPLETE_FILE, line)
            return
        with self.mutex:
            if self.written.get(rel) == fp:
                return
            self.written[rel] = fp
            filecheck.append_line(self.folder / INCOMPLETE_FILE, line, create=True)

    def files(self) -> list[dict[str, Any]]:
        """What this run wrote and is still there (a sweep deletes its chunks), with sizes and
        hashes, and the manifest."""
        return self._entries("")

    def files_under(self, folder: Path) -> list[dict[str, Any]]:
        """:meth:`files` inside ``folder`` (a section's folder of this run, such as
        reproduce's ``mismatch/``), relative to it, with its own manifest."""
        return self._entries(self.rel(Path(folder) / MANIFEST_FILE).rpartition("/")[0] + "/")

    def _entries(self, prefix: str) -> list[dict[str, Any]]:
        prefix = prefix.lstrip("/")
        found = {f.removeprefix(prefix): fp for f, fp in self.written.items()
                 if f.startswith(prefix) and filecheck.kind(self.folder / f) == "file"}
        found[MANIFEST_FILE] = None
        return [manifest_entry(f, found[f]) for f in sorted(found)]

    # -- the end
    def finish(self) -> None:
        if filecheck.kind(self.folder / INCOMPLETE_FILE) == "file":
            (self.folder / INCOMPLETE_FILE).unlink()
        self._unlock()

    def close(self) -> None:
        if not self.begun:
            return
        if self.created and not any(f for f in self.written if (self.folder / f).exists()):
            if filecheck.kind(self.folder / INCOMPLETE_FILE) == "file":
                (self.folder / INCOMPLETE_FILE).unlink()
            self._unlock()
            with contextlib.suppress(OSError):
                self.folder.rmdir()
            return
        self._unlock()


def end_run(run: _Run) -> None:
    """A run's manifest is written: its folder is finished (mark and lock gone) and forgotten."""
    run.finish()
    _RUNS.remove(run)


_RUNS: list[_Run] = []
