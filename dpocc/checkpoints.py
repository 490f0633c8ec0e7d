"""Reading checkpoint files without running anything in them.

A ``.ckpt`` is a pickle; unpickled with ``torch.load(..., weights_only=False)`` it can call any
function (an object whose ``__reduce__`` returns ``os.system`` runs a command on loading), and
researchers load checkpoints made by others. Every checkpoint load of dpocc goes through
:func:`read_checkpoint` or :func:`load_forecaster`, which use ``weights_only=True``: only tensors
and plain Python values (dicts, lists, numbers, strings) are rebuilt, which is all a dpocc
checkpoint holds. A file with anything else, or one that is truncated or corrupt, is refused
with one line naming it (:class:`CheckpointError`), and nothing in it runs.

Checkpoints written by dpocc (:class:`AtomicCheckpointIO`) carry a SHA-256 digest of every tensor
in them (:func:`tensor_digest`: each tensor's place in the checkpoint, dtype, shape and bytes)
under the key :data:`CHECKSUM_KEY`; :func:`read_checkpoint` recomputes it, so a file whose
tensors changed after saving (flipped bytes on a disk, a bad copy) is refused in one line
instead of loading silently. A file without the key (written by other code) is read unchecked.
The digest of 23 MB of tensors (a paper-size double prong with Adam's moments) takes about
0.02 s on a 2-core EPYC.
"""

from __future__ import annotations

import errno
import hashlib
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from dpocc.commands import resume_command
from dpocc.errors import DpoccError

__all__ = [
    "CHECKSUM_KEY",
    "AtomicCheckpointIO",
    "CheckpointError",
    "CheckpointWriteError",
    "load_forecaster",
    "read_checkpoint",
    "tensor_digest",
]

# Where a dpocc checkpoint keeps the digest of its tensors: {"sha256": hex, "tensors": count}.
CHECKSUM_KEY = "dpocc_checksum"


class CheckpointError(DpoccError):
    """A checkpoint file that was refused or could not be read (one line, naming the file)."""


class CheckpointWriteError(DpoccError):
    """A checkpoint that could not be written (full disk, read-only directory): one line naming
    the file, saying what survived and how to go on."""


# Write failures that the user can fix (and then resume), by errno name.
_WRITE_FAULTS = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
}


def _refusal(path: Path, err: BaseException) -> CheckpointError:
    if isinstance(err, pickle.UnpicklingError):
        return CheckpointError(
            f"{path}: refused: the file holds objects other than tensors and plain values, "
            "which could run code when loaded; dpocc loads only weights (if you trust the "
            "file, convert it with torch.load(weights_only=False) yourself)"
        )
    first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt?): {first}")


def _tensors(obj: Any, place: str = ""):
    """``(place, tensor)`` for every tensor in nested dicts, lists and tuples, in a fixed order
    (dict keys sorted by their text)."""
    if isinstance(obj, torch.Tensor):
        yield place, obj
    elif isinstance(obj, dict):
        for key in sorted(obj, key=repr):
            if place == "" and key == CHECKSUM_KEY:
                continue
            yield from _tensors(obj[key], f"{place}/{key!r}")
    elif isinstance(obj, list | tuple):
        for i, item in enumerate(obj):
            yield from _tensors(item, f"{place}/{i}")


def tensor_digest(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """The SHA-256 digest of every tensor of ``checkpoint`` (its :data:`CHECKSUM_KEY` entry left
    out): ``{"sha256": hex digest, "tensors": how many}``. Each tensor contributes its place in
    the nesting, dtype, shape and raw bytes, so a moved, retyped or changed tensor changes it."""
    digest = hashlib.sha256()
    count = 0
    for place, tensor in _tensors(checkpoint):
        t = tensor.detach().cpu().contiguous().reshape(-1)
        digest.update(f"{place}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(memoryview(t.view(torch.uint8).numpy()) if t.numel() else b"")
        count += 1
    return {"sha256": digest.hexdigest(), "tensors": count}


def _verify(path: Path, checkpoint: dict[str, Any]) -> None:
    saved = checkpoint.get(CHECKSUM_KEY) if isinstance(checkpoint, dict) else None
    if saved is None:
        return
    found = tensor_digest(checkpoint)
    if found != saved:
        raise CheckpointError(
            f"{path}: corrupt: its tensors do not match the checksum written with them "
            f"({found['tensors']} tensors, {saved.get('tensors')} when saved)"
        )


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, with two guarantees: the file carries the digest of its
    tensors (:data:`CHECKSUM_KEY`, checked by :func:`read_checkpoint`), and it is written to a
    temporary file beside the target, flushed to disk, then renamed over it, so a process killed
    while saving leaves the previous checkpoint whole. A failed write (e.g. a full disk) removes
    the temporary file; a full disk, exhausted quota or read-only directory raises
    :class:`CheckpointWriteError` (one line), anything else the original error."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None
    ) -> None:
        checkpoint[CHECKSUM_KEY] = tensor_digest(checkpoint)
        if "://" in str(path) or storage_options is not None:
            return super().save_checkpoint(checkpoint, path, storage_options)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            with open(tmp, "wb") as fh:
                torch.save(checkpoint, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException as err:
            tmp.unlink(missing_ok=True)
            if isinstance(err, OSError) and err.errno in _WRITE_FAULTS:
                run = path.parent.parent
                raise CheckpointWriteError(
                    f"{path}: {_WRITE_FAULTS[err.errno]}: the checkpoint was not written (no "
                    f"temporary file left); the checkpoints already in {path.parent} are intact; "
                    f"make room, then resume with: {resume_command(run)}"
                ) from err
            raise
        return None


_READ_ERRORS = (pickle.UnpicklingError, RuntimeError, EOFError, UnicodeDecodeError, ValueError)


def read_checkpoint(path: str | Path, *, mmap: bool = False, verify: bool = True) -> dict[str, Any]:
    """The content of a checkpoint file, on the CPU, with ``weights_only=True``.

    Args:
        path: a ``.ckpt`` file.
        mmap: map the tensors' storage instead of reading it.
        verify: check the digest of the tensors (:data:`CHECKSUM_KEY`) where the file has one.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file holds objects other than tensors and plain values, is not a
            readable checkpoint, or its tensors do not match their checksum.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except (*_READ_ERRORS, zipfile.BadZipFile) as err:
        raise _refusal(path, err) from err
    if verify:
        _verify(path, checkpoint)
    return checkpoint


def load_forecaster(path: str | Path) -> Any:
    """The :class:`dpocc.forecaster.OccupancyForecaster` of a checkpoint file, on the CPU.

    The file is first read and its checksum verified by :func:`read_checkpoint`, then rebuilt
    by Lightning, also with ``weights_only=True``.

    Raises:
        FileNotFoundError, CheckpointError: as :func:`read_checkpoint`.
    """
    from dpocc.forecaster import OccupancyForecaster

    read_checkpoint(path, mmap=True)
    try:
        return OccupancyForecaster.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    except _READ_ERRORS as err:
        raise _refusal(Path(path), err) from err
