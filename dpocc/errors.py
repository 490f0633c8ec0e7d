"""Errors whose message alone says what is wrong, and how the command-line entry points print them.

:class:`DpoccError` marks them: a config value that is not allowed (:class:`ConfigError`), a
dataset or shard that is missing, broken or does not match (:class:`dpocc.shards.ShardError`),
network weights that stopped being finite (:class:`NonFiniteWeightsError`). The entry points
(``dpocc.generate``, ``dpocc.train``, ``dpocc.evaluate``, ``dpocc.report``, ``dpocc.shards
verify``, ``dpocc.pipeline``) print such an error, or a missing file, as one line
``<prog>: error: <message>`` on stderr and exit with status 1, without a traceback;
``HYDRA_FULL_ERROR=1`` (as for Hydra itself) raises it with its full traceback instead. Any other
exception keeps its traceback: it is a bug, not a bad input.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = [
    "ConfigError",
    "DpoccError",
    "ErrorExit",
    "NonFiniteWeightsError",
    "full_error",
    "one_line",
    "one_line_errors",
]


class ErrorExit(SystemExit):
    """Exit status 1 after a one-line error was printed; ``message`` is that line's message (a
    sweeper records it as the trial's error)."""

    def __init__(self, message: str) -> None:
        super().__init__(1)
        self.message = message


class DpoccError(Exception):
    """An error about the inputs or the state of a run that its message explains in full."""


class ConfigError(DpoccError, ValueError):
    """A config value is invalid; the message names the field and the allowed values."""


class NonFiniteWeightsError(DpoccError, FloatingPointError):
    """Network weights became NaN or infinite; no checkpoint of them is written."""


ONE_LINE_ERRORS = (DpoccError, FileNotFoundError)
"""What the entry points print as one line."""


def full_error() -> bool:
    """Whether ``HYDRA_FULL_ERROR=1`` asks for full tracebacks."""
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line.

    An exception re-raised by a DataLoader worker carries the worker's traceback in its message
    ("Caught ShardError in DataLoader worker process 0. Original Traceback ..."); its last line
    holds the original message, which is what is returned.
    """
    msg = str(exc)
    if isinstance(exc, FileNotFoundError) and exc.filename is not None and exc.strerror:
        msg = f"{exc.filename}: {exc.strerror}"
    lines = [line.strip() for line in msg.splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    if "Original Traceback" in msg:
        last = lines[-1]
        for name in (f"{type(exc).__module__}.{type(exc).__qualname__}", type(exc).__qualname__):
            if last.startswith(f"{name}: "):
                return last[len(name) + 2 :]
        return last
    return " ".join(lines)


@contextlib.contextmanager
def one_line_errors(prog: str, context: str | None = None) -> Iterator[None]:
    """Print a :data:`ONE_LINE_ERRORS` error raised inside as ``prog: error: message`` on stderr
    and exit with status 1 (unless :func:`full_error`, then it propagates).

    Args:
        prog: the command's name, e.g. ``dpocc.train``.
        context: put before the message, e.g. the overrides of a multirun job.
    """
    try:
        yield
    except ONE_LINE_ERRORS as exc:
        if full_error():
            raise
        where = f"{context}: " if context else ""
        sys.stdout.flush()
        print(f"{prog}: error: {where}{one_line(exc)}", file=sys.stderr, flush=True)
        raise ErrorExit(f"{where}{one_line(exc)}") from None
