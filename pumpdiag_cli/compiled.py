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
_STREAMING: list[bool] = []


def stream_store(array: Any, index: Any, value: Any) -> None:
    """``array[index] = value``; compiled (``array`` a C-contiguous 1-d array), a
    non-temporal store: the line goes to memory without being read into the cache first,
    for outputs written once and read after the loop (it halves their memory traffic)."""
    array[index] = value


def store_fence() -> None:
    """After a loop's :func:`stream_store` calls: a memory fence, so that every other thread
    sees the streamed stores (they are weakly ordered). A no-op in plain Python."""


def _register_streaming() -> None:
    """The compiled forms of :func:`stream_store` and :func:`store_fence` (numba overloads)."""
    if _STREAMING:
        return
    import llvmlite.ir as ir
    from numba.core import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def _nontemporal(typingctx, array, index, value):
        def codegen(context, builder, signature, args):
            data = context.make_array(signature.args[0])(context, builder, args[0]).data
            value = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
            store = builder.store(value, builder.gep(data, [args[1]]))
            store.set_metadata("nontemporal", builder.module.add_metadata([ir.Constant(ir.IntType(32), 1)]))
            return context.get_dummy_value()
        return types.void(array, index, value), codegen

    @intrinsic
    def _fence(typingctx):
        def codegen(context, builder, signature, args):
            builder.fence("seq_cst")
            return context.get_dummy_value()
        return types.void(), codegen

    @overload(stream_store)
    def _stream_store(array, index, value):
        if isinstance(array, types.Array) and array.ndim == 1 and array.layout == "C" \
                and isinstance(index, types.Integer):
            return lambda array, index, value: _nontemporal(array, index, value)
        return None

    @overload(store_fence)
    def _store_fence():
        return lambda: _fence()

    _STREAMING.append(True)


def enabled() -> bool:
    """Whether the compiled loops run: numba is installed and ``PUMPDIAG_NUMBA`` is not 0."""
    return _HAVE_NUMBA and os.environ.get("PUMPDIAG_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")


def jit(loop: Callable, **options: Any) -> Any:
    """The numba version of the plain-Python ``loop``, compiled (or loaded from the disk cache)
    once per process: ``nopython``, ``nogil`` and numpy's error model, plus ``options``."""
    if loop not in _COMPILED:
        import numba

        _register_streaming()
        _COMPILED[loop] = numba.njit(cache=True, nogil=True, error_model="numpy", **options)(loop)
    return _COMPILED[loop]
