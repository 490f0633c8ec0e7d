"""Reading checkpoint files without running anything in them.

A ``.ckpt`` is a pickle; unpickled with ``torch.load(..., weights_only=False)`` it can call any
function (an object whose ``__reduce__`` returns ``os.system`` runs a command on loading), and
researchers load checkpoints made by others. Every checkpoint load of dpocc goes through
:func:`read_checkpoint` (also :func:`dpocc.forecaster.load_forecaster`), with
``weights_only=True``: only tensors and plain Python values (dicts, lists, numbers, strings)
are rebuilt, which is all a dpocc checkpoint holds. A file with anything else, or one that is
truncated or corrupt, is refused with one line naming it (:class:`CheckpointError`), and
nothing in it runs.

Checkpoints written by dpocc (:class:`AtomicCheckpointIO`) carry a SHA-256 digest of every tensor
in them (:func:`tensor_digest`: each tensor's place in the checkpoint, dtype, shape and bytes)
under the key :data:`CHECKSUM_KEY`; :func:`read_checkpoint` recomputes it, so a file whose
tensors changed after saving (flipped bytes on a disk, a bad copy) is refused in one line
instead of loading silently. A file without the key (written by other code) is read unchecked.
The digest of 23 MB of tensors (a paper-size double prong with Adam's moments) takes about
0.02 s on a 2-core EPYC.
"""

from __future__ import annotations

import hashlib
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from dpocc.atomic import StorageError, atomic_write
from dpocc.commands import resume_command
from dpocc.errors import DpoccError

__all__ = [
    "CHECKSUM_KEY",
    "READ_ERRORS",
    "AtomicCheckpointIO",
    "CheckpointError",
    "read_checkpoint",
    "refusal",
    "tensor_digest",
]

# Where a dpocc checkpoint keeps the digest of its tensors: {"sha256": hex, "tensors": count}.
CHECKSUM_KEY = "dpocc_checksum"


class CheckpointError(DpoccError):
    """A checkpoint file that was refused or could not be read (one line, naming the file)."""


def refusal(path: Path, err: BaseException) -> CheckpointError:
    """The one-line :class:`CheckpointError` of a failed ``torch.load`` of ``path`` (one of
    :data:`READ_ERRORS`): a refused pickle, or a truncated or corrupt file."""
    if isinstance(err, pickle.UnpicklingError):
        return CheckpointError(
            f"{path}: refused: the file holds objects other than tensors and plain values, "
            "which could run code when loaded; dpocc loads only weights (if you trust the "
            "file, convert it with torch.load(weights_only=False) yourself)"
        )
    first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    first = first.split(". ")[0].rstrip(".")  # torch adds sentences of advice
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
    temporary file beside the target, flushed to disk, then renamed over it
    (:func:`dpocc.atomic.atomic_write`), so a process killed while saving leaves the previous
    checkpoint whole. A full disk, exhausted quota or read-only directory raises
    :class:`dpocc.atomic.StorageError` (one line: the file, what survived, the command that
    resumes); any other failure removes the temporary file and raises the original error."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None
    ) -> None:
        checkpoint[CHECKSUM_KEY] = tensor_digest(checkpoint)
        if "://" in str(path) or storage_options is not None:
            return super().save_checkpoint(checkpoint, path, storage_options)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with atomic_write(path, "wb") as fh:
                torch.save(checkpoint, fh)
        except StorageError as err:
            raise StorageError(
                path,
                err.reason,
                "the checkpoint was not written (no temporary file left); the checkpoints "
                f"already in {path.parent} are intact; make room, then resume with: "
                f"{resume_command(path.parent.parent)}",
                err.errno,
            ) from err
        return None


READ_ERRORS = (pickle.UnpicklingError, RuntimeError, EOFError, UnicodeDecodeError, ValueError)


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
    except (*READ_ERRORS, zipfile.BadZipFile) as err:
        raise refusal(path, err) from err
    if verify:
        _verify(path, checkpoint)
    return checkpoint
