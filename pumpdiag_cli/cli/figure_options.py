"""The figure options every drawing command shares: ``--figures``, ``--no-figures`` and
``--figure-format`` (checked at parse time; nothing heavy imported)."""

from __future__ import annotations

import enum
from typing import Annotated

import typer


class FiguresChoice(str, enum.Enum):
    """``--figures``: which figures are drawn."""

    none = "none"
    overview = "overview"
    runs = "runs"
    all = "all"


#: --figures on a command without runs of a file: anything but none draws its figures.
_FIGURES_HELP = ("none, or the command's figures (overview, runs and all draw the same ones here; each figure costs "
                 "about 0.15-1 s of CPU, drawn in a forked process beside the numbers; reproduce's add ~5.5 s to "
                 "~12.5 s).")
FiguresOpt = Annotated[FiguresChoice, typer.Option("--figures", help=_FIGURES_HELP)]
NoFiguresOpt = Annotated[bool, typer.Option("--no-figures", help="No figures: the same as --figures none.")]


def _figure_format(text: str) -> str:
    """--figure-format: png, pdf or png,pdf, checked at parse time (no heavy import)."""
    given = [part.strip().lower() for part in text.split(",") if part.strip()]
    if not given or any(f not in ("png", "pdf") for f in given):
        raise typer.BadParameter(f"{text!r}: choose png, pdf or png,pdf")
    return ",".join(f for f in ("png", "pdf") if f in given)


FigureFormatOpt = Annotated[str, typer.Option("--figure-format", parser=_figure_format, metavar="png|pdf|png,pdf",
                                              help="The figures' file formats: png (the default), pdf, or png,pdf.")]


def choice(figures: FiguresChoice, no_figures: bool, figure_format: str) -> tuple[str, tuple[str, ...]]:
    """(the --figures choice, the formats figures are saved in; none with --figures none)."""
    mode = "none" if no_figures else figures.value
    return mode, () if mode == "none" else tuple(figure_format.split(","))


DiagnoseFiguresOpt = Annotated[FiguresChoice, typer.Option("--figures", help=(

        "none; overview (a file: one timeline of every run's held state and alarms); runs (the default: the "
        "overview, and the own figures of the first run and of the worst one: the most false-alarm steps if any "
        "run has some, else the latest isolation of its true fault, never isolated counting as latest, else "
        "without truth the most alarm episodes; by the verdict line's method); all (every run's figures, "
        "0.2-0.7 s of CPU each). Without --measurements anything but none draws the scenarios' figures. A file's "
        "figures are drawn beside the numbers by a process forked first of all (it imports matplotlib "
        "meanwhile): the default ones of a 20-run file add ~2.5 s of CPU to ~2.5 s, about 1.5x the time of "
        "--no-figures on two free cores (more on a loaded machine)."))]
