"""``python -m pumpdiag_cli``: the same command line as ``pumpdiag``."""

from pumpdiag_cli.cli.app import main

main()
