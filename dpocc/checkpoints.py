"""Reading checkpoint files without running anything in them.

A ``.ckpt`` is a pickle; unpickled with ``torch.load(..., weights_only=False)`` it can call any
function (an object whose ``__reduce__`` returns ``os.system`` runs a command on loading), and
researchers load checkpoints made by others. Every checkpoint load of dpocc goes through
:func:`read_checkpoint` or :func:`load_forecaster`, which use ``weights_only=True``: only tensors
and plain Python values (dicts, lists, numbers, strings) are rebuilt, which is all a dpocc
checkpoint holds. A file with anything else, or one that is truncated or corrupt, is refused
with one line naming it (:class:`CheckpointError`), and nothing in it runs.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from dpocc.errors import DpoccError

__all__ = ["CheckpointError", "load_forecaster", "read_checkpoint"]


class CheckpointError(DpoccError):
    """A checkpoint file that was refused or could not be read (one line, naming the file)."""


def _refusal(path: Path, err: BaseException) -> CheckpointError:
    if isinstance(err, pickle.UnpicklingError):
        return CheckpointError(
            f"{path}: refused: the file holds objects other than tensors and plain values, "
            "which could run code when loaded; dpocc loads only weights (if you trust the "
            "file, convert it with torch.load(weights_only=False) yourself)"
        )
    first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt?): {first}")


_READ_ERRORS = (pickle.UnpicklingError, RuntimeError, EOFError, UnicodeDecodeError, ValueError)


def read_checkpoint(path: str | Path, *, mmap: bool = False) -> dict[str, Any]:
    """The content of a checkpoint file, on the CPU, with ``weights_only=True``.

    Args:
        path: a ``.ckpt`` file.
        mmap: map the tensors' storage instead of reading it (cheap when only a few fields are
            needed, e.g. the global step).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file holds objects other than tensors and plain values, or is not
            a readable checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except (*_READ_ERRORS, zipfile.BadZipFile) as err:
        raise _refusal(path, err) from err


def load_forecaster(path: str | Path) -> Any:
    """The :class:`dpocc.forecaster.OccupancyForecaster` of a checkpoint file, on the CPU.

    The file is first read by :func:`read_checkpoint` (mapped, so the check is cheap), then
    rebuilt by Lightning, also with ``weights_only=True``.

    Raises:
        FileNotFoundError, CheckpointError: as :func:`read_checkpoint`.
    """
    from dpocc.forecaster import OccupancyForecaster

    read_checkpoint(path, mmap=True)
    try:
        return OccupancyForecaster.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    except _READ_ERRORS as err:
        raise _refusal(Path(path), err) from err
