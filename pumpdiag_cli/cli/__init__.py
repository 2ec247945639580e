"""The ``pumpdiag`` command line: the typer app (:mod:`.app`) and one command's run
(:mod:`.session`: its terminal, run.log and exit code). The commands themselves are in
:mod:`pumpdiag_cli.commands`, which the Python API (:mod:`pumpdiag_cli.api`) calls too."""
