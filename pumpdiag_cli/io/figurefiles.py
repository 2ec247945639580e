"""Figures to files (PNG by default, PDF on request; atomically), here or in forked processes
while the run goes on. A figure is laid out once (constrained layout or fixed margins, set when
it is made) and each format is saved from that layout: no tight-bbox pass per file.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from glob import escape as glob_escape
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pumpdiag_cli.errors import PumpdiagError
from pumpdiag_cli.io.figureservers import FigureServer, close_servers_ends
from pumpdiag_cli.io.runfolder import PENDING_WRITERS as _FIGURE_WRITERS
from pumpdiag_cli.io.runfolder import TMP_NAME, ParentGone, adopt, atomic_path, claim, forked_child

if TYPE_CHECKING:   # pandas is imported where a table is read (a sweep's workers write without it)
    pass


#: The formats a figure can be saved in (``--figure-format``), in the order they are written.
FORMATS = ("png", "pdf")
#: How a PNG is saved: 130 dpi, zlib level 3 (half level 6's time, a file ~10 % larger).
PNG = {"dpi": 130, "pil_kwargs": {"compress_level": 3}}
#: The formats of the innermost :func:`figure_formats` block (PNG outside any).
_FORMATS: list[tuple[str, ...]] = [("png",)]


def parse_formats(text: str) -> tuple[str, ...]:
    """``png``, ``pdf`` or ``png,pdf`` (any order, repeats ignored) as formats in :data:`FORMATS`'
    order; an unknown one is an InputError naming it."""
    from pumpdiag_cli.errors import InputError

    given = [part.strip().lower() for part in text.split(",") if part.strip()]
    wrong = [f for f in given if f not in FORMATS]
    if wrong or not given:
        raise InputError(f"--figure-format {text!r}: choose png, pdf or png,pdf")
    return tuple(f for f in FORMATS if f in given)


@contextlib.contextmanager
def figure_formats(formats: Iterable[str]) -> Iterator[None]:
    """Inside the block, figures are saved in ``formats`` (a subset of :data:`FORMATS`; none:
    no figure is saved at all)."""
    _FORMATS.append(tuple(f for f in FORMATS if f in set(formats)))
    try:
        yield
    finally:
        _FORMATS.pop()


def current_formats() -> tuple[str, ...]:
    """The formats figures are saved in here (see :func:`figure_formats`)."""
    return _FORMATS[-1]


def figure_paths(folder: Path, stem: str) -> list[Path]:
    """The files :func:`save_figure` writes: ``stem``.png (and ``stem``.pdf with PDF on)."""
    return [Path(folder) / f"{stem}.{ext}" for ext in current_formats()]


def save_figure(fig: Any, folder: Path, stem: str) -> list[Path]:
    """Save a matplotlib figure in the current formats (:func:`figure_formats`), each
    atomically: here, or, inside :func:`figures_in_background`, in a forked process while
    the caller goes on (the caller may close ``fig`` at once; the files are the same bytes
    either way)."""
    if not current_formats():
        return []
    if _FIGURE_WRITERS and can_fork():
        return _FIGURE_WRITERS[-1].submit(fig, folder, stem)
    return _save_figure_now(fig, folder, stem)


def _save_figure_now(fig: Any, folder: Path, stem: str) -> list[Path]:
    """Each format from one layout: the first save runs the figure's layout engine, which is
    then frozen (the axes keep their places), so a second format draws without laying out
    again; no tight-bbox pass (its extra draw per file)."""
    out = figure_paths(folder, stem)
    for k, path in enumerate(out):
        ext = path.suffix[1:]
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=ext, **PNG if ext == "png" else {})
        if k == 0 and len(out) > 1 and fig.get_layout_engine() is not None:
            fig.set_layout_engine(None)   # not "none": its placeholder would still cost a layout draw
    return out


def import_drawing() -> None:
    """matplotlib with the writer of each format the figures are saved in, imported here:
    in a process about to fork drawing processes (they then share it, instead of each
    importing it again, ~0.4 s of CPU), or in a figure server; only a run that draws
    imports it at all."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.pyplot  # noqa: F401

    if "pdf" in current_formats():   # costs more to import than the PNG figures to draw
        import matplotlib.backends.backend_pdf  # noqa: F401


def serve(drawers: int = 2, modules: Sequence[str] = ()) -> None:
    """Inside :func:`figures_in_background`, where it can fork and figures are on: start a
    figure server now (:mod:`.figureservers`), which imports matplotlib and ``modules``
    (those of the builders to come) while this process works out its numbers, and then
    draws the figures :func:`draw_figures` gives it, ``drawers`` at a time."""
    writers = _FIGURE_WRITERS[-1] if _FIGURE_WRITERS else None
    if writers is None or writers.server is not None or not current_formats() or not can_fork():
        return

    def prepare() -> None:
        import importlib

        import_drawing()
        for name in modules:
            importlib.import_module(name)

    writers.server = FigureServer(prepare, _build_and_save, drawers)


def _build_and_save(builder: Callable[[], Any], folder: Path, stem: str) -> list[Path]:
    import matplotlib.pyplot as plt

    fig = builder()
    try:
        return _save_figure_now(fig, folder, stem)
    finally:
        plt.close(fig)


def draw_figures(folder: Path, figures: Iterable[tuple[Callable[[], Any], str]], children: int = 2) -> list[Path]:
    """Build and save figures given as (builder, stem) pairs, a builder returning a
    matplotlib figure: inside :func:`figures_in_background` (where :func:`can_fork`) in up to
    ``children`` forked processes (the figures dealt out in turn) that build them from this
    process's data while it goes on; else here, one after another. Inside a
    :func:`batched` block they are only collected, and started with the block's others at
    its end. The files they will write."""
    figures = [(builder, Path(folder), stem) for builder, stem in figures] if current_formats() else []
    if not figures:
        return []
    if _BATCHES:
        _BATCHES[-1].extend(figures)
        return [path for _, where, stem in figures for path in figure_paths(where, stem)]
    return _start(figures, children)


def _start(figures: list[tuple[Callable[[], Any], Path, str]], children: int) -> list[Path]:
    """Each figure to a figure server (:func:`serve`) if the block has them and it pickles;
    the others in up to ``children`` processes forked now, or here."""
    paths = [path for _, where, stem in figures for path in figure_paths(where, stem)]
    writers = _FIGURE_WRITERS[-1] if _FIGURE_WRITERS else None
    if writers is not None and writers.server is not None:
        figures = [item for item in figures if not writers.send(item)]
    if not figures:
        return paths
    if writers is None or not can_fork():
        for builder, where, stem in figures:
            _build_and_save(builder, where, stem)
        return paths
    import_drawing()   # once, here: the processes forked to draw share it
    n = min(max(1, children), len(figures))
    for k in range(n):
        group = figures[k::n]
        files = [path for _, where, stem in group for path in figure_paths(where, stem)]
        writers.start_job(lambda group=group: [_build_and_save(*item) for item in group], files,
                          f"drawing the figure(s) {', '.join(stem for *_, stem in group)}")
    return paths


#: The figures collected by the innermost :func:`batched` block.
_BATCHES: list[list[tuple[Callable[[], Any], Path, str]]] = []


@contextlib.contextmanager
def batched(children: int = 1) -> Iterator[None]:
    """Inside the block, :func:`draw_figures` collects its figures; when the block ends they
    are started together, in up to ``children`` forked processes (a run's figures made one
    by one, a scenario at a time, drawn by one process instead of a process each: every
    fork of a large process costs ~0.1 s of CPU in copied pages). A block left by an error
    draws nothing."""
    batch: list[tuple[Callable[[], Any], Path, str]] = []
    _BATCHES.append(batch)
    try:
        yield
    finally:
        _BATCHES.remove(batch)
    if batch:
        _start(batch, children)


def save_figures(folder: Path, figures: Iterable[tuple[Callable[[], Any], str]], parallel: bool = False) -> list[Path]:
    """Draw and save figures (:func:`save_figure`): ``figures`` are (builder, stem) pairs,
    a builder returning a matplotlib figure, which is closed once saved.

    With ``parallel`` (and where :func:`can_fork`), every figure but the first is built and
    drawn in a forked process of :func:`figures_in_background` while this process draws the
    first: drawing is Python through and through (threads would take turns), ~0.3 s a
    figure. The files are the same bytes either way; a child that fails is an error naming
    the figure.
    """
    import matplotlib.pyplot as plt

    if not current_formats():
        return []

    def here(builder: Callable[[], Any], stem: str, save: Callable[..., list[Path]] = save_figure) -> list[Path]:
        fig = builder()
        try:
            return save(fig, folder, stem)
        finally:
            plt.close(fig)

    figures = list(figures)
    if not (parallel and len(figures) > 1 and can_fork()):
        return [path for builder, stem in figures for path in here(builder, stem)]
    with figures_in_background(limit=len(figures) - 1):
        others = [path for builder, stem in figures[1:] for path in _FIGURE_WRITERS[-1].start(
            lambda builder=builder, stem=stem: _save_figure_now(builder(), folder, stem), folder, stem)]
        first = here(*figures[0], save=_save_figure_now)
    return first + others


class FigureWriters:
    """Figures drawn and saved by forked processes (:class:`ForkedJob`), at most ``limit``
    at a time, while the command goes on with its numbers: drawing is Python through and
    through, and most of ``reproduce``'s time. Made by :func:`figures_in_background`."""

    def __init__(self, limit: int):
        self.limit = limit
        self.pending: list[ForkedJob] = []
        self.server: FigureServer | None = None   # started by :func:`serve`

    def send(self, item: tuple[Callable[[], Any], Path, str]) -> bool:
        """A (builder, folder, stem) to the figure server; False if it cannot go there (see
        :meth:`FigureServer.send`)."""
        _, where, stem = item
        return self.server.send([item], figure_paths(where, stem), f"drawing the figure {stem}")

    def submit(self, fig: Any, folder: Path, stem: str) -> list[Path]:
        """Save ``fig`` (built here) in a forked process."""
        return self.start(lambda: _save_figure_now(fig, folder, stem), folder, stem)

    def start(self, draw: Callable[[], Any], folder: Path, stem: str) -> list[Path]:
        """``draw()`` (which writes the figure ``stem``'s files) in a forked process, once
        fewer than ``limit`` are drawing; the files it will write."""
        return self.start_job(draw, figure_paths(folder, stem), f"drawing the figure {stem}")

    def start_job(self, draw: Callable[[], Any], files: list[Path], what: str) -> list[Path]:
        """``draw()`` (which writes ``files``) in a forked process, once fewer than ``limit``
        are drawing; ``files``."""
        while len(self.pending) >= self.limit:   # the oldest first: a core for this one
            self._finish(self.pending.pop(0))
        self.pending.append(ForkedJob(draw, files, what))
        return files

    def _finish(self, job: ForkedJob) -> None:
        try:
            job.wait()
        except BaseException:
            job.cancel()    # no longer pending: stopped here, or it would outlive an interrupted run
            self.cancel()
            raise

    def wait(self) -> None:
        """Every figure saved (its files this run's), or the first failure's error."""
        while self.pending:
            self._finish(self.pending.pop(0))
        if self.server is not None:
            try:
                self.server.wait()
            except BaseException:
                self.cancel()
                raise

    def cancel(self) -> None:
        for job in [*self.pending, *([self.server] if self.server is not None else [])]:
            with contextlib.suppress(OSError):   # each one stopped, whatever another's does
                job.cancel()
        self.pending.clear()
        self.server = None

    def close(self) -> None:
        """The figure server ends (once :meth:`wait` has had every figure)."""
        if self.server is not None:
            self.server.close()
            self.server = None


#: (the figure writers of the block of :func:`figures_in_background` running live in
#: :data:`runfolder.PENDING_WRITERS`, so that a manifest waits for them)


@contextlib.contextmanager
def figures_in_background(limit: int = 4) -> Iterator[None]:
    """Inside the block, :func:`save_figure` draws in forked processes (where
    :func:`can_fork`; else here, as without the block). The block ends once every figure
    is saved; a figure that failed is an error naming it. A block left by an error lets
    the figures still drawing finish (what the run wrote stays recorded, as when they are
    drawn in place) before the error goes on; one left by Ctrl-C or SIGTERM stops them. A
    forked process draws its own figures itself."""
    writers = FigureWriters(limit)
    _FIGURE_WRITERS.append(writers)
    try:
        yield
        writers.wait()
        writers.close()
    except (KeyboardInterrupt, SystemExit):
        writers.cancel()
        raise
    except BaseException:
        with contextlib.suppress(BaseException):   # the run's own error is the one to report
            writers.wait()
        writers.cancel()
        raise
    finally:
        _FIGURE_WRITERS.remove(writers)


def can_fork() -> bool:
    """Whether a :class:`ForkedJob` can start here: on Linux, in a process that runs no
    other thread (a fork copies the calling thread only, and any lock another one held)."""
    return sys.platform.startswith("linux") and threading.active_count() == 1


class ForkedJob:
    """``job()`` in a child process forked now: files of the run written beside this
    process's work, in parallel.

    The child starts as :func:`forked_child` says, runs ``prepare()`` (imports, say) at
    once (with ``prepare_gated``, once :meth:`prepare` says so: when a core is free), and
    then ``job()``: at once, or with ``gated`` once :meth:`go` says so (a child forked at
    the start of a run imports on a core the parent leaves idle, and makes the run's last
    outputs when they can be made). The ``files`` it writes are claimed here
    before it may write them and adopted by :meth:`wait`, which raises a PumpdiagError
    with the child's message if it failed. A child whose parent dies, or that is
    cancelled, before its go exits without running ``job``. Needs :func:`can_fork`.
    """

    def __init__(self, job: Callable[[], Any], files: Iterable[Path], what: str,
                 prepare: Callable[[], Any] | None = None, gated: bool = False, prepare_gated: bool = False):
        self.files, self.what = [Path(f) for f in files], what
        self._ended: tuple[int, str] | None = None   # (exit code, message) once reaped
        self._prepare_held = prepare_gated and gated
        if not gated:
            for path in self.files:
                claim(path)
        go_read, self._go = os.pipe()
        self._errors, error_write = os.pipe()
        parent = os.getpid()
        self.pid = os.fork()
        if self.pid:
            os.close(go_read)
            os.close(error_write)
            if not gated:
                os.close(self._go)
                self._go = -1
            return
        code = 1   # the child: never returns, never runs the parent's exit handlers
        try:
            os.close(self._go)
            os.close(self._errors)
            close_servers_ends()
            forked_child(parent)
            if self._prepare_held and os.read(go_read, 1) != b"p":
                os._exit(1)   # cancelled before it prepared
            if prepare is not None:
                prepare()
            if not gated or os.read(go_read, 1) == b"g":
                job()
            code = 0
        except ParentGone:
            code = 1   # its run has ended: nothing more to write, nobody to tell
        except BaseException as exc:
            with contextlib.suppress(BaseException):
                os.write(error_write, f"{exc.__class__.__name__}: {exc}".encode("utf-8", "replace")[:4000])
        finally:
            os._exit(code)

    def prepare(self) -> None:
        """Let a child forked with ``prepare_gated`` run its ``prepare`` (once)."""
        if self._prepare_held and self._go >= 0:
            self._prepare_held = False
            os.write(self._go, b"p")

    def go(self) -> None:
        """Let a gated child run its job (its files are claimed first; it prepares first if
        it has not yet)."""
        for path in self.files:
            claim(path)
        self.prepare()
        os.write(self._go, b"g")
        os.close(self._go)
        self._go = -1

    def _reap(self) -> tuple[int, str]:
        if self._ended is None:
            if self._go >= 0:        # never told to go: end of file, and it exits
                os.close(self._go)
                self._go = -1
            message = ""
            if self._errors >= 0:   # once: a read cut short by Ctrl-C or SIGTERM has closed it
                fd, self._errors = self._errors, -1
                with os.fdopen(fd, "rb") as fh:
                    message = fh.read().decode("utf-8", "replace")
            _, status = os.waitpid(self.pid, 0)
            self._ended = (os.waitstatus_to_exitcode(status), message)
        return self._ended

    def wait(self) -> list[Path]:
        """Wait for the child; the files it wrote (adopted as this run's), or a PumpdiagError."""
        code, message = self._reap()
        if code != 0:
            raise PumpdiagError(f"{self.what} failed: {message or f'its process ended with code {code}'}")
        written = [path for path in self.files if path.exists()]
        for path in written:
            adopt(path)
        return written

    def cancel(self) -> None:
        """Stop the child, whatever it is doing, and reap it (once: a child already reaped
        is left alone); the temporary files it was writing go with it."""
        if self._ended is None:
            with contextlib.suppress(OSError):
                os.kill(self.pid, 9)
            self._reap()
            for path in self.files:
                for tmp in path.parent.glob(f".{glob_escape(path.name)}.*.tmp"):
                    if TMP_NAME.match(tmp.name):
                        tmp.unlink(missing_ok=True)


