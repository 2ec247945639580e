"""Python objects through a pipe between a process and a child it forked: each one pickled,
after its length (8 bytes, little-endian). Only between processes of one run, which forked
each other: nothing read here comes from a file or from another user."""

from __future__ import annotations

import os
import pickle
from typing import Any


def send(fd: int, value: Any) -> None:
    """Write ``value`` to the pipe ``fd`` (blocks while the pipe is full)."""
    write_frame(fd, pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))


def receive(fd: int) -> Any:
    """The next object :func:`send` wrote to the pipe ``fd``; EOFError once its writer closed it."""
    return pickle.loads(read_frame(fd))


def write_frame(fd: int, data: bytes) -> None:
    """``data`` (a pickle, say) after its length."""
    view = memoryview(len(data).to_bytes(8, "little") + data)
    while view:
        view = view[os.write(fd, view):]


def read_frame(fd: int) -> bytes:
    """The next bytes :func:`write_frame` wrote; EOFError once the writer closed the pipe."""
    def exactly(n: int) -> bytes:
        parts, got = [], 0
        while got < n:
            part = os.read(fd, min(n - got, 1 << 20))
            if not part:
                raise EOFError
            parts.append(part)
            got += len(part)
        return b"".join(parts)

    return exactly(int.from_bytes(exactly(8), "little"))
