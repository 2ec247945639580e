"""The ``pumpdiag`` command line: the typer app (:mod:`.app`) and one command's run
(:mod:`.session`: its terminal, run.log and exit code). The commands themselves are in
:mod:`pumpdiag_cli.commands`, which the Python API (:mod:`pumpdiag_cli.api`) calls too.
The stream commands, ``monitor`` and ``replay``, are in :mod:`.streaming`, which registers
them on the app when this package is imported (before any use of the app)."""

from pumpdiag_cli.cli import streaming  # noqa: F401 (registers monitor and replay)
