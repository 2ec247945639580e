"""pumpdiag: multi-model diagnosis of slowly varying plunger-pump faults.

The package is also the Python API (:mod:`pumpdiag_cli.api`)::

    import pumpdiag_cli as pdg

    config = pdg.load_config("configs/paper.yaml")
    result = pdg.diagnose(config, "recording.csv")
    result.verdicts

Its functions are loaded on first use, so that ``import pumpdiag_cli`` (and every
``pumpdiag`` command, which refuses bad input before its heavy imports) stays quick.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pumpdiag_cli.version import __version__

if TYPE_CHECKING:
    from pumpdiag_cli.api import (
        DiagnosisResult,
        Monitor,
        calibrate,
        diagnose,
        load_config,
        read_measurements,
        simulate,
        sweep,
        train,
    )

__all__ = ["DiagnosisResult", "Monitor", "__version__", "calibrate", "diagnose", "load_config", "read_measurements",
           "simulate", "sweep", "train"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from pumpdiag_cli import api

        return getattr(api, name)
    raise AttributeError(f"module 'pumpdiag_cli' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
