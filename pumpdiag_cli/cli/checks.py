"""The command line's checks before the heavy imports: the config, a run's size, scenarios,
input files, ``--units``, ``--jobs``. Each refusal is an InputError (exit 2, one line)."""

from __future__ import annotations

from pathlib import Path

from pumpdiag_cli.cli.session import Session
from pumpdiag_cli.errors import InputError


def _config(session: Session, config: Path | None, overrides: list[str] | None):
    from pumpdiag_cli.config import load_config

    cfg = load_config(config, overrides or [])
    session.debug(f"config {config or 'built-in (the paper)'}" + (f" with --set {' '.join(overrides)}" if overrides else ""))
    return cfg


def _check_size(s: Session | None, cfg, seeds: int, what: str, kind: str = "diagnose", **size) -> None:
    """Refuse, before any work, a run beyond the bounds or this machine's memory (the one
    place every command's size is checked: :func:`limits.check_run`); log a long run's estimate."""
    from pumpdiag_cli.experiments import limits

    note = limits.check_run(cfg, kind, seeds, what, available=limits.available_memory(), **size)
    if note and s is not None:
        s.log(note)


def _check_pairs(cfg, scenario: str) -> None:
    """``--scenario two-fault`` (or ``all``) needs ``scenarios.pairs``."""
    if scenario in ("two-fault", "all") and not cfg.scenarios.pairs:
        raise InputError(f"--scenario {scenario}: scenarios.pairs is empty ([]), so there is no two-fault scenario "
                         "to run; list pairs like [[S1, S2]] or use --scenario single")


def _check_scenario(cfg, name: str, pairs: bool = True) -> None:
    """``--fault``: a catalogue fault, an unknown-fault key, or (where ``pairs``) F+G."""
    parts = name.split("+")
    known = set(cfg.faults)
    if pairs and len(parts) == 2 and all(p in known for p in parts) and parts[0] != parts[1]:
        return
    if len(parts) == 1 and (name in known or name in cfg.scenarios.unknown):
        return
    choices = ", ".join([*cfg.faults, *cfg.scenarios.unknown, "all"])
    raise InputError(f"--fault {name!r}: not a scenario; choose from {choices}"
                     + (" or a pair like S1+S2" if pairs else ""))


def _check_file(path: Path | None, what: str) -> None:
    """A missing input file is refused before anything heavy is imported (io checks again)."""
    if path is not None and not path.is_file():
        raise InputError(f"{what} {'is not a file' if path.exists() else 'not found'}: {path}")


def _parse_units(units: list[str] | None) -> dict[str, str]:
    parsed = {}
    for item in units or []:
        channel, sep, unit = item.partition("=")
        if not sep or not channel.strip() or not unit.strip():
            raise InputError(f"--units {item!r}: expected CHANNEL=UNIT, like p_o=bar")
        parsed[channel.strip()] = unit.strip()
    return parsed


def _resumed_folder(out: Path | None, what: str) -> Path:
    """``--resume``'s folder: it must be given (it holds the plan to continue)."""
    if out is None:
        raise InputError(f"--resume needs --out: the folder of the {what} to continue")
    return out


def _sweep_faults(cfg, fault: str | None) -> list[str]:
    """``--fault`` of a sweep over single faults: one catalogue or unknown fault, or all."""
    faults = list(cfg.faults) if fault in (None, "all") else [fault]
    for name in faults:
        _check_scenario(cfg, name, pairs=False)
    return faults


def _jobs(jobs: int) -> int:
    """``--jobs``: a positive count, or -1 for every CPU (resolved and capped by the sweep engine)."""
    if jobs == 0:
        raise InputError("--jobs 0: give a positive number of workers, or -1 for all cores")
    return jobs
