"""Whole-file writes, and a full or read-only disk as one line naming the path.

:func:`atomic_write` (and :func:`write_text` / :func:`write_bytes` on it) guarantees that a
file is either its earlier version or the complete new one, never part of it: the new contents
(text, bytes, a figure: :func:`save_figure`, or whatever a library writes to an open file)
go to a temporary file in the same directory (``.<name>.<pid>.<random>.tmp``), flushed and
fsynced, then :func:`os.replace`-d over the target. When anything fails before that rename
(a full disk, a read-only directory, an exception of the code writing), the temporary file is
removed and the earlier file, if any, is left as it was. A process killed with ``kill -9`` in
the middle may leave its temporary file behind; the target is intact in that case too.

A write that fails because no space is left (``ENOSPC``, ``EDQUOT``) or the directory cannot be
written (``EROFS``, ``EACCES``, ``EPERM``) is raised as a :class:`StorageError`, a
:class:`~dpocc.errors.DpoccError` that the entry points print as one line (``one_line_errors``):
the path, what went wrong and what survived. :func:`storage_errors` turns such an ``OSError``
raised anywhere inside it into the same one line. Any other error propagates unchanged.

Importing this module imports neither torch nor numpy.
"""

from __future__ import annotations

import contextlib
import errno
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from dpocc.errors import DpoccError

__all__ = [
    "STORAGE_ERRNOS",
    "StorageError",
    "atomic_write",
    "save_figure",
    "storage_advice",
    "storage_error",
    "storage_errors",
    "storage_reason",
    "write_bytes",
    "write_text",
]

STORAGE_ERRNOS: dict[int, str] = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "no space left on device (disk quota exceeded)",
    errno.EROFS: "the directory is read-only (read-only file system)",
    errno.EACCES: "the directory is read-only for this user (permission denied)",
    errno.EPERM: "the directory is read-only for this user (operation not permitted)",
}
"""The errnos of a full or unwritable disk, and how the one line words them."""


class StorageError(DpoccError):
    """Writing ``path`` failed for lack of space or of write permission.

    The message is one line: ``<path>: <reason>; <what survived>``. ``errno`` is the errno of
    the ``OSError`` that caused it.
    """

    def __init__(self, path: str | Path, reason: str, survived: str, errno_: int | None = None):
        super().__init__(f"{path}: {reason}; {survived}")
        self.path = str(path)
        self.reason = reason
        self.survived = survived
        self.errno = errno_

    def __reduce__(self) -> tuple[Any, ...]:  # keeps the fields across a process pool
        return (type(self), (self.path, self.reason, self.survived, self.errno))


def storage_reason(exc: BaseException) -> str | None:
    """How the one line words ``exc`` when it is an ``OSError`` of a full or read-only disk
    (:data:`STORAGE_ERRNOS`); None for any other exception."""
    if isinstance(exc, OSError) and not isinstance(exc, StorageError):
        return STORAGE_ERRNOS.get(exc.errno or -1)
    return None


def storage_advice(errno_: int | None) -> str:
    """What to do about a :class:`StorageError` of ``errno_``: free space, or make the
    directory writable, then rerun the same command."""
    if errno_ in (errno.ENOSPC, errno.EDQUOT):
        return "free space and rerun the same command"
    return "make the directory writable (or write elsewhere) and rerun the same command"


def storage_error(exc: OSError, path: str | Path, survived: str | None = None) -> StorageError:
    """The :class:`StorageError` of ``exc`` (see :func:`storage_reason`) when writing ``path``.

    Args:
        exc: the ``OSError`` (a write error carries no file name: ``path`` says which).
        path: the file or directory that could not be written.
        survived: what is left intact (default: nothing half-written is left); the advice of
            :func:`storage_advice` follows it.
    """
    reason = storage_reason(exc) or (exc.strerror or str(exc))
    survived = survived or "nothing half-written is left"
    return StorageError(path, reason, f"{survived}; {storage_advice(exc.errno)}", exc.errno)


@contextlib.contextmanager
def storage_errors(path: str | Path, survived: str | None = None) -> Iterator[None]:
    """Raise an ``OSError`` of a full or read-only disk (:func:`storage_reason`) raised inside
    as a :func:`storage_error`, naming the exception's own file when it has one, else
    ``path``; any other exception propagates unchanged.

    A permission error (``EACCES``, ``EPERM``) is taken for a read-only directory only when
    it names no file, or ``path``, a file under it or a directory above it (made on the way):
    one on an input elsewhere (a file this user may not read) propagates unchanged.
    """
    try:
        yield
    except OSError as exc:
        if storage_reason(exc) is None:
            raise
        if exc.errno in (errno.EACCES, errno.EPERM) and not _on_the_way(exc.filename, path):
            raise
        where = exc.filename if exc.filename is not None else path
        raise storage_error(exc, where, survived) from exc


def _on_the_way(filename: Any, path: str | Path) -> bool:
    """Whether ``filename`` (None: no file named) is ``path``, lies under it or above it."""
    if filename is None:
        return True
    try:
        name, where = Path(os.fsdecode(filename)).resolve(), Path(path).resolve()
    except (TypeError, ValueError, OSError):
        return False
    return name.is_relative_to(where) or where.is_relative_to(name)


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


@contextlib.contextmanager
def atomic_write(
    path: str | Path,
    mode: str = "wb",
    *,
    encoding: str | None = None,
    newline: str | None = None,
) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; on a normal exit it replaces ``path``.

    Guarantees (module docstring): ``path`` holds its earlier contents or the complete new
    ones; on any exception inside, or a failed flush, fsync or rename, the temporary file is
    removed and ``path`` is untouched. A full or read-only disk raises :class:`StorageError`
    naming ``path`` and saying whether an earlier version of it is kept.

    Args:
        path: the file to write; its directory must exist.
        mode: ``"wb"`` or ``"w"``.
        encoding, newline: as for :func:`open` (text mode only).

    Yields:
        The open file, to be written like ``open(path, mode)``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write writes whole files: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    tmp = _temporary(path)
    try:
        kwargs = {"encoding": encoding or "utf-8", "newline": newline} if mode == "w" else {}
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        left = _remove(tmp)
        if storage_reason(exc) is None:
            raise
        kept = (
            f"the earlier {path.name} is kept unchanged"
            if path.exists()
            else f"no {path.name} is written"
        )
        temporary = f"its temporary {tmp} is left" if left else "no temporary file is left"
        raise storage_error(exc, path, f"{kept}, {temporary}") from exc


def _remove(tmp: Path) -> bool:
    """Remove ``tmp`` if it is there; whether it is still there."""
    try:
        tmp.unlink()
    except FileNotFoundError:
        return False
    except OSError:
        return tmp.exists()
    return False


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` with :func:`atomic_write`; returns ``path``."""
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` with :func:`atomic_write`; returns ``path``."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def save_figure(fig: Any, path: str | Path, **savefig: Any) -> Path:
    """Save a matplotlib figure to ``path`` with :func:`atomic_write`, in the format its suffix
    names (``.png``, ``.pdf``, ...); ``savefig`` goes to ``Figure.savefig``. Returns ``path``."""
    path = Path(path)
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format=path.suffix.lstrip(".").lower() or None, **savefig)
    return path
