"""One command's run: its terminal (progress on stderr, results on stdout), its run.log, and
its outcome as an exit code (:func:`execute`): 0 ok, 1 runtime failure, 2 bad input or usage,
130 Ctrl-C, 143 SIGTERM and 129 SIGHUP (handled like Ctrl-C). Tracebacks only with PUMPDIAG_DEBUG=1 (or
true/yes/on). :mod:`pumpdiag_cli.cli.app` parses each command's options and runs its body here.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import inspect
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from pumpdiag_cli.errors import InputError, PumpdiagError
from pumpdiag_cli.version import __version__


class Session:
    """One command's terminal: ``log`` (stderr, and run.log), ``echo`` (stdout result lines),
    and at the end the run folder or the JSON summary on stdout and run.log in the folder."""

    def __init__(self, command: str, quiet: bool = False, verbose: bool = False, as_json: bool = False):
        if quiet and verbose:
            raise InputError("--quiet and --verbose exclude each other")
        self.command, self.quiet, self.verbose, self.as_json = command, quiet, verbose, as_json
        self.started = time.monotonic()
        self.lines: list[str] = []
        self.out: Path | None = None
        self.run: Any = None   # the run folder's state (runfolder._Run), once chosen

    def _record(self, message: str) -> float:
        elapsed = time.monotonic() - self.started
        stamp = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        self.lines.append(f"{stamp} {elapsed:8.2f} s  {message}")
        return elapsed

    def log(self, message: str) -> None:
        """Progress: stderr unless ``-q``; always run.log."""
        elapsed = self._record(message)
        if not self.quiet:
            typer.echo(f"[{elapsed:7.2f} s] {message}" if self.verbose else message, err=True)

    def debug(self, message: str) -> None:
        """Details: stderr only with ``-v``; always run.log."""
        elapsed = self._record(message)
        if self.verbose:
            typer.echo(f"[{elapsed:7.2f} s] {message}", err=True)

    def echo(self, line: str) -> None:
        """A result line: stdout (with ``--json`` it goes to the log, stdout holds only JSON)."""
        if self.as_json:
            self.log(line)
            return
        self._record(f"stdout: {line}")
        typer.echo(line)

    def folder(self, out: Path | None, force: bool = False, resume: bool = False) -> Path:
        from pumpdiag_cli.io.runfolder import run_folder, run_of

        self.out = run_folder(out, self.command, force, resume=resume, log=self.log)
        self.run = run_of(self.out)
        self.debug(f"run folder {self.out}")
        return self.out

    def write_log(self) -> None:
        """run.log in the run folder, if the run wrote anything there (a refused run leaves
        nothing). Its header names this run's id (as the manifest and INCOMPLETE do), so a
        later --force or --resume can tell it is pumpdiag's; a resumed sweep keeps the
        history of the runs before it, and a run.log no pumpdiag run wrote is never touched."""
        run = self.run
        if (self.out is None or run is None or not run.begun or not self.out.is_dir()
                or not any(p.name != "run.log" for p in self.out.iterdir())):
            return
        from pumpdiag_cli.io import filecheck, runfolder
        from pumpdiag_cli.io.runrecords import log_header

        path = self.out / "run.log"
        old = ""
        if filecheck.kind(path) is not None:
            if not run.log_ours():
                raise InputError(f"{path} was not written by a pumpdiag run; pumpdiag will not overwrite it")
            old = (filecheck.read_text(path) or "") if run.resume else ""   # a resumed sweep keeps its history
        header = log_header(__version__, run.run_id, " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]))
        runfolder.write_text(path, old + header + "\n".join(self.lines) + "\n")

    def result(self) -> None:
        """The last stdout output: the run folder, or the JSON summary."""
        if self.out is None:
            return
        if self.as_json:   # the summary this run wrote, never one an earlier run (or anyone) left there
            summary = self.out / "summary.json"
            wrote = None if self.run is None else self.run.written.get("summary.json")
            from pumpdiag_cli.io import filecheck

            if wrote is not None and filecheck.fingerprint(summary) == wrote:
                typer.echo((filecheck.read_text(summary) or "").rstrip("\n"))
            else:
                typer.echo(json.dumps({"out": str(self.out), "command": self.command, "pumpdiag": __version__}))
        else:
            typer.echo(str(self.out))


def _debug() -> bool:
    return os.environ.get("PUMPDIAG_DEBUG", "").strip().lower() in ("1", "true", "yes", "on")


class Terminated(KeyboardInterrupt):
    """SIGTERM (what batch schedulers send) or SIGHUP (a closed terminal), raised where the
    process is, like Ctrl-C."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signum)
        self.signum = signum


def _terminate(signum, frame):
    """SIGTERM and SIGHUP raised as :class:`Terminated`; Ctrl-C as KeyboardInterrupt, as
    Python's own handler does. Each is raised where the process is, or just after the few
    steps that must not be cut apart (:func:`filecheck.signals_held`)."""
    from pumpdiag_cli.io import filecheck

    def raiser() -> None:
        raise Terminated(signum) if signum in HANDLED else KeyboardInterrupt

    filecheck.hold_or_raise(raiser)


#: Signals handled like Ctrl-C, with their exit codes (128 + the signal's number).
HANDLED = {signal.SIGTERM: ("SIGTERM", 143), signal.SIGHUP: ("SIGHUP", 129)}


def execute(session: Session, body: Callable[[Session], Any]) -> None:
    """Run a command body; map pumpdiag's typed errors (and anything unexpected) to a
    message and an exit code; write run.log and the stdout result. SIGTERM and SIGHUP are
    handled like Ctrl-C (temporary files removed, exit 143 or 129); a run folder no manifest finished is
    unlocked before run.log is written."""
    from pumpdiag_cli.io import filecheck

    code = 0
    main_thread = threading.current_thread() is threading.main_thread()
    filecheck.NOTICE.append(session.log)   # the shell's warnings (an untrusted cache) go to the log
    caught = [*HANDLED] + ([signal.SIGINT] if signal.getsignal(signal.SIGINT) is signal.default_int_handler else [])
    previous = {sig: signal.signal(sig, _terminate) for sig in caught} if main_thread else {}
    try:
        body(session)
        session.debug(f"done in {time.monotonic() - session.started:.2f} s")
    except PumpdiagError as exc:
        if _debug():
            raise
        session._record(f"error: {exc}")
        typer.echo(f"error: {exc}", err=True)
        code = exc.exit_code
    except Terminated as exc:
        name, code = HANDLED.get(exc.signum, ("SIGTERM", 143))
        message = f"terminated ({name}); temporary files removed, the run folder is left marked INCOMPLETE"
        session._record(message)
        with contextlib.suppress(OSError):   # a closed terminal (SIGHUP) may not take it
            typer.echo(message, err=True)
    except KeyboardInterrupt:
        session._record("interrupted")
        typer.echo("interrupted", err=True)
        code = 130
    except (typer.Exit, typer.Abort, SystemExit):
        raise
    except Exception as exc:  # a bug or an environment failure: say so, briefly
        if _debug():
            raise
        message = f"error: unexpected {exc.__class__.__name__}: {exc} (set PUMPDIAG_DEBUG=1 for a traceback)"
        session._record(message)
        typer.echo(message, err=True)
        code = 1
    finally:
        filecheck.NOTICE.remove(session.log)
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        runfolder = sys.modules.get("pumpdiag_cli.io.runfolder")
        if runfolder is not None:   # a run folder was opened: end it
            runfolder.close_runs()
    try:
        session.write_log()
    except (PumpdiagError, OSError) as exc:   # cannot write run.log: say so, keep the run's own outcome
        typer.echo(f"error: cannot write run.log: {exc}", err=True)
        code = code or 1
    if code:
        raise typer.Exit(code)
    session.result()


def open_session(command: str, quiet: bool, verbose: bool, as_json: bool) -> Session:
    try:
        return Session(command, quiet, verbose, as_json)
    except InputError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exc.exit_code) from None


def call_command(func: Callable[..., Any], session: Session, *, formats: tuple[str, ...] = ("png",),
                 **kwargs: Any) -> Any:
    """Call a command function with the session's ``log``, and its ``echo`` where it takes
    one; its figures are saved in ``formats`` (``--figure-format``; none: no figure at all,
    ``--figures none``). A command without ``--jobs`` (reproduce, diagnose, simulate,
    calibrate) has its figures drawn in forked processes while it goes on with its numbers
    (:func:`figurefiles.figures_in_background`; its manifest waits for them); one with ``--jobs``
    uses the processes it is given."""
    import contextlib

    from pumpdiag_cli.io import figurefiles

    if "echo" in inspect.signature(func).parameters:
        kwargs["echo"] = session.echo
    with figurefiles.figure_formats(formats), (
            figurefiles.figures_in_background() if "jobs" not in kwargs else contextlib.nullcontext()):
        return func(log=session.log, **kwargs)
