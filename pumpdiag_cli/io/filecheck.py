"""Safe access to the files of a folder pumpdiag owns (a run folder, the trained-SVM cache):
paths that stay inside the folder once resolved, files opened without following a symbolic
link (a FIFO or a device is never opened for reading), and the size and SHA-256 that prove
a file is still the one a pumpdiag run wrote.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import stat
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from pumpdiag_cli.errors import InputError

#: Flags for reading a file that must be a regular file and not a symbolic link: a FIFO
#: opened with O_NONBLOCK returns at once (and is then refused by :func:`_regular`).
READ_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK
#: Flags for writing a bookkeeping file in place.
WRITE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW


#: Where a warning of the shell goes (a command's log, set by its session); stderr without one.
NOTICE: list[Callable[[str], None]] = []
_NOTICED: set[str] = set()


def notice(message: str) -> None:
    """A one-line warning, once per process: through the command's log, else on stderr."""
    if message in _NOTICED:
        return
    _NOTICED.add(message)
    if NOTICE:
        NOTICE[-1](f"warning: {message}")
    else:
        print(f"warning: {message}", file=sys.stderr)


def private(path: Path, folder: bool) -> str | None:
    """Why ``path`` cannot be trusted as this user's own (a cache folder or one of its files),
    or None: it must be a folder (or a regular file), not a symbolic link, owned by this user,
    and writable by nobody else."""
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not (stat.S_ISDIR(st.st_mode) if folder else stat.S_ISREG(st.st_mode)):
        return "is not a folder" if folder else "is not a regular file"
    if st.st_uid != os.geteuid():
        return f"belongs to another user (uid {st.st_uid})"
    if st.st_mode & 0o022:
        return f"is writable by other users (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def inside(folder_real: str, path: Path) -> bool:
    """Whether ``path``'s folder, resolved (symbolic links followed), is ``folder_real``
    (itself resolved) or a folder below it: a name ``sub/x`` with ``sub -> ../elsewhere``
    leaves the folder and is refused."""
    parent = os.path.realpath(Path(path).parent)
    return parent == folder_real or parent.startswith(folder_real.rstrip(os.sep) + os.sep)


def kind(path: Path) -> str | None:
    """What is at ``path`` without following a link: "file", "link", "folder", "other"
    (a FIFO, a socket, a device), or None when nothing is."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None
    except OSError:
        return "other"
    if stat.S_ISLNK(mode):
        return "link"
    if stat.S_ISREG(mode):
        return "file"
    return "folder" if stat.S_ISDIR(mode) else "other"


def describe(what: str | None) -> str:
    return {"link": "a symbolic link", "folder": "a folder", "other": "not a regular file (a FIFO, socket or device)",
            None: "missing"}.get(what, "a file")


def open_regular(path: Path, flags: int = READ_FLAGS, mode: int = 0o644) -> int:
    """A descriptor of the regular file ``path``, opened without following a symbolic link
    (``O_NOFOLLOW``) and checked with ``fstat``; an InputError naming the file otherwise."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW, mode)
    except OSError:
        if kind(path) in ("link", "other", "folder"):
            raise InputError(f"{path} is {describe(kind(path))}; pumpdiag reads and writes only regular files "
                             "in the folders it owns: remove it or choose another folder") from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise InputError(f"{path} is not a regular file (a FIFO, socket or device); pumpdiag reads and writes "
                         "only regular files in the folders it owns: remove it or choose another folder")
    if flags & os.O_NONBLOCK and not flags & (os.O_WRONLY | os.O_RDWR):
        os.set_blocking(fd, True)
    return fd


def read_bytes(path: Path) -> bytes | None:
    """The bytes of the regular file ``path`` (never through a link), or None when it is
    missing, a link, not a regular file, or unreadable."""
    try:
        fd = open_regular(path)
    except (InputError, OSError):
        return None
    with os.fdopen(fd, "rb") as fh:
        try:
            return fh.read()
        except OSError:
            return None


def read_text(path: Path) -> str | None:
    data = read_bytes(path)
    if data is None:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def fingerprint(path: Path) -> tuple[int, str] | None:
    """(size, SHA-256 hex) of the regular file ``path`` (never through a link), or None."""
    try:
        fd = open_regular(path)
    except (InputError, OSError):
        return None
    digest, size = hashlib.sha256(), 0
    with os.fdopen(fd, "rb") as fh:
        try:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
                size += len(block)
        except OSError:
            return None
    return size, digest.hexdigest()


def append_line(path: Path, line: str, create: bool = False) -> None:
    """Append ``line`` to the regular file ``path`` (one write, ``O_APPEND``, never through
    a link); with ``create``, make it (mode 0644 under the umask) when missing."""
    flags = os.O_WRONLY | os.O_APPEND | (os.O_CREAT if create else 0)
    fd = open_regular(path, flags, 0o666)
    try:
        os.write(fd, line.encode("utf-8"))
    finally:
        os.close(fd)


def write_new(path: Path, text: str) -> None:
    """Write ``text`` over the regular file ``path`` (or a new one), never through a link."""
    fd = open_regular(path, WRITE_FLAGS | os.O_TRUNC, 0o666)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)


#: Longest --out accepted, leaving room for the names of the files written inside.
_NAME_MAX, _PATH_MAX, _ROOM = 255, 4096, 100


def usable_out(out: Path) -> Path:
    """``--out`` as an absolute path, checked: no symbolic-link loop on the way, not the
    filesystem root, no name or path too long for the files to be written inside."""
    where = Path(os.path.abspath(out))
    for part in (where, *where.parents):   # a symbolic-link loop on the way is a message, not a crash
        try:
            os.stat(part)
        except (FileNotFoundError, NotADirectoryError):
            continue
        except OSError as exc:
            if exc.errno != errno.ELOOP:
                continue   # a name too long, say: the checks below name it
            raise InputError(f"--out {out}: {part} cannot be resolved (a symbolic-link loop); "
                             "choose another --out") from None
        break
    if where.resolve() == Path(where.anchor):
        raise InputError(f"--out {out}: refusing to write a run into the filesystem root")
    too_long = [part for part in where.parts if len(os.fsencode(part)) > _NAME_MAX]
    if too_long:
        raise InputError(f"--out: the folder name {too_long[0][:40]}… has {len(os.fsencode(too_long[0]))} bytes; "
                         f"at most {_NAME_MAX} are allowed")
    if len(os.fsencode(str(where))) > _PATH_MAX - _ROOM:
        raise InputError(f"--out: the path has {len(os.fsencode(str(where)))} bytes; at most {_PATH_MAX - _ROOM}, "
                         "so that the files inside fit too")
    return where


_UMASK_LOCK = threading.Lock()


def umask() -> int:
    """The process umask (os.umask can only be read by setting it, so under a lock)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


#: Each thread's :func:`signals_held` blocks (how deep, and the raise a signal deferred); the
#: handler runs in the main thread, so it is the main thread's that count.
_HOLD = threading.local()


def hold_or_raise(raiser: Callable[[], None]) -> None:
    """What a signal handler that raises (cli.session's: Ctrl-C, SIGTERM, SIGHUP) calls with
    its raise: at once, or, inside a :func:`signals_held` block of this thread, as it ends."""
    if getattr(_HOLD, "depth", 0):
        _HOLD.pending = getattr(_HOLD, "pending", None) or raiser
        return
    raiser()


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Inside the block, a signal that pumpdiag raises as an exception is held and raised as
    the block ends, so a few steps that must not be cut apart (a temporary file made, and its
    name kept for its removal) are not. (The mask of a thread would not do: another thread
    may take the signal, and Python raises it in the main thread at once.)"""
    _HOLD.depth = getattr(_HOLD, "depth", 0) + 1
    try:
        yield
    finally:
        _HOLD.depth -= 1
        raiser = getattr(_HOLD, "pending", None)
        if not _HOLD.depth and raiser is not None:
            _HOLD.pending = None
            raiser()
