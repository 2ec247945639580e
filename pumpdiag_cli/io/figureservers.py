"""Figure processes forked at the start of a run, before its numbers (:class:`FigureServer`).

A run whose figures need its numbers (``diagnose`` of a file) would otherwise import
matplotlib itself just before it forks its first drawing process (~0.4 s of CPU, in line
with the run), or have each drawing process import it again. A figure server is forked
first of all: it imports matplotlib on a core the run leaves idle meanwhile, then forks a
drawing process for each batch of figures the run sends it (at most two at a time), while
the run goes on: they share its import. A figure goes to
a server as a picklable builder (a module-level function and its arguments, such as a
``functools.partial``); one that does not pickle, or is too large to send, is drawn by a
process forked then, as before (:mod:`.figurefiles`). The run claims each file before it
sends it and adopts it once drawn, as a :class:`figurefiles.ForkedJob`'s; the server writes
it as a figure's forked process does (:func:`runfolder.as_child_runs`).
"""

from __future__ import annotations

import contextlib
import functools
import os
import pickle
from collections.abc import Callable, Iterable
from glob import escape as glob_escape
from pathlib import Path
from typing import Any

import numpy as np

from pumpdiag_cli.errors import PumpdiagError
from pumpdiag_cli.io import pipes
from pumpdiag_cli.io.runfolder import TMP_NAME, ParentGone, adopt, as_child_runs, child_runs, claim, forked_child

#: A batch that pickles larger than this is drawn by a process forked for it instead (it
#: shares this process's memory; a pipe would copy it).
MAX_BATCH_BYTES = 32 << 20
#: The pipes' capacity asked of Linux (F_SETPIPE_SZ), so that sending a batch to a server
#: still drawing the one before does not wait for it.
PIPE_BYTES = 1 << 20
#: This process's ends of its servers' pipes: a process forked later closes them, so that a
#: server sees the end of its work only from this process.
_OWN_ENDS: set[int] = set()


def close_servers_ends() -> None:
    """In a process just forked: close the pipes of its parent's servers."""
    for fd in list(_OWN_ENDS):
        with contextlib.suppress(OSError):
            os.close(fd)
    _OWN_ENDS.clear()


def _enlarge(fd: int) -> None:
    with contextlib.suppress(OSError, AttributeError, ImportError):   # Linux only (no fcntl on Windows)
        import fcntl

        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)


class FigureServer:
    """A process forked now that runs ``prepare()`` (the imports) and then, for each batch of
    figures :meth:`send` gives it, forks a drawing process of its own (small and cheap to
    fork, with matplotlib imported once for all of them), at most ``drawers`` at a time,
    which draws the batch with ``draw(builder, folder, stem)`` and reports to this process."""

    def __init__(self, prepare: Callable[[], Any], draw: Callable[[Any, Path, str], Any], drawers: int = 2):
        work_read, self._work = os.pipe()
        self._results, result_write = os.pipe()
        _enlarge(self._work)
        self.pending: dict[int, tuple[list[Path], str]] = {}   # batch number → (files, what)
        self._next = 0
        run = os.getpid()
        self.pid = os.fork()
        if self.pid:
            os.close(work_read)
            os.close(result_write)
            _OWN_ENDS.update((self._work, self._results))
            return
        code = 1   # the child: never returns, never runs the parent's exit handlers
        try:
            close_servers_ends()   # an earlier server's
            os.close(self._work)   # and this one's, the run's ends
            os.close(self._results)
            forked_child(run)
            prepare()
            _serve(work_read, result_write, draw, max(1, drawers))
            code = 0
        except ParentGone:
            code = 1   # its run has ended: nothing more to write, nobody to tell
        finally:
            os._exit(code)

    def send(self, figures: list[tuple[Any, Path, str]], files: Iterable[Path], what: str) -> bool:
        """Give the server ``figures`` ((builder, folder, stem) each), which write ``files``
        (claimed here first); False, with nothing claimed or sent, if they do not pickle
        or would be larger than :data:`MAX_BATCH_BYTES`."""
        if _array_bytes(figures) > MAX_BATCH_BYTES:   # (not pickled to find out: a large file's copy)
            return False
        try:
            data = pickle.dumps(figures, protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, TypeError, AttributeError):
            return False
        if len(data) > MAX_BATCH_BYTES:
            return False
        files = [Path(f) for f in files]
        for path in files:
            claim(path)
        number, self._next = self._next, self._next + 1
        pipes.send(self._work, (number, child_runs()))   # (after the claims: the run has begun)
        pipes.write_frame(self._work, data)
        self.pending[number] = (files, what)
        return True

    def wait(self) -> list[Path]:
        """Wait for every batch sent; the files they wrote (adopted as this run's), or a
        PumpdiagError naming a figure that failed."""
        written: list[Path] = []
        while self.pending:
            try:
                number, message = pipes.receive(self._results)
            except EOFError:
                number, message = min(self.pending), "its process ended"
            files, what = self.pending[number]
            if message is not None:
                raise PumpdiagError(f"{what} failed: {message}")
            del self.pending[number]
            for path in files:
                if path.exists():
                    adopt(path)
                    written.append(path)
        return written

    def close(self) -> None:
        """No more figures: the server ends once the ones sent are drawn (see :meth:`wait`)."""
        for fd in (self._work, self._results):
            if fd in _OWN_ENDS:
                _OWN_ENDS.discard(fd)
                os.close(fd)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(self.pid, 0)

    def cancel(self) -> None:
        """Stop the server and its drawing processes (they die with it), whatever they are
        drawing; the temporary files they were writing go with them."""
        with contextlib.suppress(OSError):
            os.kill(self.pid, 9)
        self.close()
        for files, _ in self.pending.values():
            for path in files:
                for tmp in path.parent.glob(f".{glob_escape(path.name)}.*.tmp"):
                    if TMP_NAME.match(tmp.name):
                        tmp.unlink(missing_ok=True)
        self.pending.clear()


def _array_bytes(value: Any, depth: int = 0) -> int:
    """The bytes of the numpy arrays in ``value`` (builders' arguments: partials, tuples,
    lists, dicts), a few levels deep."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    if depth > 6:
        return 0
    if isinstance(value, functools.partial):
        return _array_bytes((value.args, value.keywords), depth + 1)
    if isinstance(value, dict):
        value = tuple(value.values())
    if isinstance(value, (list, tuple)):
        return sum(_array_bytes(v, depth + 1) for v in value)
    return 0


def _serve(work: int, results: int, draw: Callable[[Any, Path, str], Any], drawers: int) -> None:
    """The server's loop: a drawing process per batch, at most ``drawers`` at a time, until
    the run closes its end of the work pipe; then it waits for the last ones. A drawing
    process that ended without its report (killed) is reported here, so the run never
    waits for a report that cannot come."""
    import select

    active: dict[int, int] = {}   # pid → batch number
    more = True
    while more or active:
        if more and len(active) < drawers:   # room for a batch: take one as it comes
            if select.select([work], [], [], 0.05)[0]:
                try:
                    (number, runs), batch = pipes.receive(work), pipes.read_frame(work)
                except EOFError:
                    more = False
                    continue
                pid = os.fork()
                if not pid:
                    _draw_batch(work, results, draw, number, runs, batch)   # never returns
                active[pid] = number
                continue
            if not active:
                continue
            pid, status = os.waitpid(-1, os.WNOHANG)   # meanwhile: one that ended?
        else:
            pid, status = os.waitpid(-1, 0)
        if pid in active:
            number = active.pop(pid)
            if status:
                pipes.send(results, (number, f"its process ended with code {os.waitstatus_to_exitcode(status)}"))


def _draw_batch(work: int, results: int, draw: Callable[[Any, Path, str], Any], number: int,
                runs: list, batch: bytes) -> None:
    code = 1   # a drawing process: never returns
    try:
        os.close(work)
        forked_child(os.getppid())   # dies with the server, which dies with the run
        as_child_runs(runs)
        try:
            for builder, folder, stem in pickle.loads(batch):
                draw(builder, folder, stem)
            message = None
        except ParentGone:
            raise
        except BaseException as exc:   # cut to stay one write under PIPE_BUF, whole beside another's
            message = f"{exc.__class__.__name__}: {exc}".encode()[:3000].decode(errors="ignore")
        pipes.send(results, (number, message))
        code = 0
    except ParentGone:
        code = 1
    finally:
        os._exit(code)
