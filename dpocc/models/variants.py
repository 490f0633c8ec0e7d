"""The two forms of the recurrent baselines: as released by their authors, or as printed."""

from __future__ import annotations

__all__ = ["VARIANTS", "check_variant"]

#: ``"released"``: the equations of the authors' released code (the default); ``"paper"``: the
#: equations printed in the baselines' papers.
VARIANTS = ("released", "paper")


def check_variant(value: object, owner: str) -> str:
    """Return ``value`` if it is one of :data:`VARIANTS`, else raise naming the field."""
    if value not in VARIANTS:
        raise ValueError(f"{owner}: variant must be 'released' or 'paper', got {value!r}")
    return value  # type: ignore[return-value]
