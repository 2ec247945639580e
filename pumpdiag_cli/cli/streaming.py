"""The typer commands of the streams, ``monitor`` and ``replay``, registered on the app of
:mod:`pumpdiag_cli.cli.app` (at the end of this module, which :mod:`pumpdiag_cli.cli` imports);
each parses its options and calls one function of :mod:`pumpdiag_cli.commands`. Events go
to stdout one line each, flushed once per batch of samples (replay's rows: each as it comes)."""

from __future__ import annotations

import enum
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from pumpdiag_cli.cli.app import app
from pumpdiag_cli.cli.checks import _parse_units
from pumpdiag_cli.cli.session import Session, call_command, execute, open_session
from pumpdiag_cli.errors import InputError


class EventFormat(str, enum.Enum):
    json = "json"
    text = "text"


def _emit(line: str) -> None:
    try:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()
    except BrokenPipeError:   # the reader went away: stop as on a signal
        raise KeyboardInterrupt from None


#: The batch's event lines not yet written (:func:`_write`, :func:`_flush`).
_PENDING: list[str] = []


def _write(line: str) -> None:
    """An event line, written with its batch by :func:`_flush`: one write for the batch,
    also where Python's stdout writes every line through (``PYTHONUNBUFFERED``), so that the
    reader is woken once per batch, not once per event."""
    _PENDING.append(line + "\n")


def _flush() -> None:
    lines = "".join(_PENDING)
    _PENDING.clear()
    try:
        if lines:
            sys.stdout.write(lines)
        sys.stdout.flush()
    except BrokenPipeError:
        raise KeyboardInterrupt from None


def monitor(
    config: Annotated[Optional[Path], typer.Option("--config", "-c", help="YAML config (default: the paper's scenario, built in).")] = None,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="Override a config value: dotted.key=value (repeatable).")] = None,
    model: Annotated[Optional[Path], typer.Option(help="svm.skops from train-svm (default: trained for the config, or from the cache).")] = None,
    source: Annotated[Optional[str], typer.Option(help="- (stdin: CSV with a header, or JSON lines), a file, or mqtt://host:port.")] = None,
    follow: Annotated[bool, typer.Option("--follow", help="Follow the file as it is written (tail -F: rotation and truncation).")] = False,
    state: Annotated[Optional[Path], typer.Option(help="Checkpoint folder: written every monitor.checkpoint_every records and on SIGTERM/SIGINT; a restart continues from it.")] = None,
    history: Annotated[Optional[Path], typer.Option(help="SQLite history of every event (default: <state>/history.sqlite with --state).")] = None,
    report: Annotated[Optional[Path], typer.Option(help="Print each pump's state now from this history, and exit.")] = None,
    method: Annotated[Optional[list[str]], typer.Option(help="Methods whose alarms are events (repeatable): SVM-MM (at the first α_p; the default: diagnosis.verdict_method), SVM-MM(0.95), MM, SVM, IMM, log-linear, chi2, CUSUM, GLR-mean, GLR-ramp (GLR: both), or all (every method streamed: these and diagnosis.methods')")] = None,
    units: Annotated[Optional[list[str]], typer.Option(help="Unit of a channel in the stream, CHANNEL=UNIT, e.g. p_o=bar (repeatable).")] = None,
    format_: Annotated[EventFormat, typer.Option("--format", help="json (one JSON object a line) or text.")] = EventFormat.json,
    topic: Annotated[str, typer.Option(help="MQTT topic to subscribe to; a + names the pump.")] = "pumpdiag/+/samples",
    client_id: Annotated[str, typer.Option(help="MQTT client id of the persistent session.")] = "pumpdiag-monitor",
    idle_exit: Annotated[float, typer.Option(min=0, help="With --follow or MQTT: stop after this many seconds without data (0: never).")] = 0.0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the alarm events (and no progress on stderr).")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Progress with elapsed times on stderr.")] = False,
):
    """Watch pumps: diagnose a stream sample by sample → events on stdout, a SQLite history, checkpoints."""

    def body(s: Session):
        if report is not None:
            from pumpdiag_cli.commands.monitor import run_report

            call_command(run_report, s, history=report, fmt=format_.value, emit=_emit)
            return
        if source is None:
            raise InputError("--source is needed: - (stdin), a file (with --follow) or mqtt://host:port")
        from pumpdiag_cli.config import load_config

        cfg = load_config(config, set_ or [])
        parsed = _parse_units(units)
        if model is not None and not model.is_file():
            raise InputError(f"model file not found: {model}")
        from pumpdiag_cli.commands.monitor import run_monitor

        try:
            call_command(run_monitor, s, config=cfg, source=source, model=model, follow=follow, state_dir=state,
                         history=history, methods=method, units=parsed, fmt=format_.value, alarms_only=quiet,
                         idle_exit=idle_exit, topic=topic, client_id=client_id, emit=_write, flush=_flush)
        finally:
            _flush()

    execute(open_session("monitor", quiet, verbose, False), body)


def replay(
    file: Annotated[Path, typer.Argument(help="A CSV measurement file (a header, then one row a sample).")],
    rate: Annotated[float, typer.Option(min=0, help="Rows per second (0: as fast as possible).")] = 50.0,
    to: Annotated[str, typer.Option(help="- (stdout) or mqtt://host:port.")] = "-",
    topic: Annotated[str, typer.Option(help="MQTT topic of each row; {pump} is its pump or run column.")] = "pumpdiag/{pump}/samples",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress on stderr.")] = False,
):
    """Play a recording back as a live stream, e.g. pumpdiag replay FILE --rate 50 | pumpdiag monitor --source -."""

    def body(s: Session):
        from pumpdiag_cli.commands.replay import run_replay

        call_command(run_replay, s, file=file, rate=rate, target=to, topic=topic, emit=_emit)

    execute(open_session("replay", quiet, False, False), body)


app.command()(monitor)
app.command()(replay)
