"""Whether the compiled loops run, and their compilation: numba is optional (the ``fast``
extra); without it, or with ``PUMPDIAG_NUMBA=0`` in the environment, the numpy reference of
each loop runs instead, with the same results to rounding (the tests hold the two equal to
1e-12).

Each compiled loop lives beside its numpy reference in its own concept's package
(:mod:`pumpdiag_cli.filters.bank_kernels`, :mod:`pumpdiag_cli.diagnosis.recursion_kernels`,
:mod:`pumpdiag_cli.diagnosis.svm_kernels`, :mod:`pumpdiag_cli.prognosis.rul.rul.severity_kernel`,
:mod:`pumpdiag_cli.io.csvtext`). Compiled code is cached on disk (``cache=True``), so the
compile cost (a few seconds) is paid once per installation, not per run.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable
from typing import Any

_HAVE_NUMBA = importlib.util.find_spec("numba") is not None   # numba itself is imported on first use
_COMPILED: dict[Callable, Any] = {}


def enabled() -> bool:
    """Whether the compiled loops run: numba is installed and ``PUMPDIAG_NUMBA`` is not 0."""
    return _HAVE_NUMBA and os.environ.get("PUMPDIAG_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")


def jit(loop: Callable, **options: Any) -> Any:
    """The numba version of the plain-Python ``loop``, compiled (or loaded from the disk cache)
    once per process: ``nopython``, ``nogil`` and numpy's error model, plus ``options``."""
    if loop not in _COMPILED:
        import numba

        _COMPILED[loop] = numba.njit(cache=True, nogil=True, error_model="numpy", **options)(loop)
    return _COMPILED[loop]
