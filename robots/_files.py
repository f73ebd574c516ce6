"""The robots layer's one atomic writer (robots does not import gmrgp, whose gmrgp.io.atomic_write is the same)."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from typing import IO


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """Yield a new temporary file in the folder of ``path`` (umask permissions); when the block ends without an
    error, fsync it and ``os.replace`` it over ``path``; on any error remove it: a failed write leaves the previous
    file as it was."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(folder, f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise _named(path, exc) from None
    try:
        with os.fdopen(fd, mode, encoding="utf-8" if mode == "w" else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _named(path, exc) from None
        raise


def _named(path: str, exc: OSError) -> OSError:
    """``exc`` as the same kind of OSError naming ``path``, the caller's file, not the temporary one."""
    if exc.errno is None:
        return exc
    err = OSError(exc.errno, exc.strerror, path)  # the errno's subclass (FileNotFoundError, PermissionError, ...)
    return err if isinstance(err, type(exc)) else exc
