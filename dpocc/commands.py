"""Command lines that dpocc prints for the user to paste (resume hints), quoted so that the
shell and then Hydra read them back as written: a multirun job's directory holds ``=`` and
``,``, which Hydra reads only inside a quoted value."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

__all__ = ["hydra_quoted", "override_word", "resume_command", "shell_word"]


def hydra_quoted(value: str) -> str:
    """``value`` as one single-quoted Hydra override value."""
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def shell_word(text: str) -> str:
    """``text`` as one word of a POSIX shell command line: as it is where it holds only safe
    characters, else quoted (double quotes where that keeps it readable)."""
    if re.fullmatch(r"[\w./:@%+=,-]+", text):
        return text
    if not re.search(r'["$`\\!]', text):
        return f'"{text}"'
    return shlex.quote(text)


def override_word(key: str, value: str) -> str:
    """``key=value`` as one shell word that Hydra parses back to ``value``."""
    if re.fullmatch(r"[\w./+-]+", value):
        return f"{key}={value}"
    return shell_word(f"{key}={hydra_quoted(value)}")


def resume_command(run: str | Path) -> str:
    """The command that resumes the run directory ``run``, ready to paste."""
    return f"python -m dpocc.train {override_word('resume', str(run))}"
