"""Field parsing shared by the text loaders (TNTP, the Irish CSVs)."""

from __future__ import annotations

import math

from solver_core.errors import LoaderError


def finite_number(text: str, where: str) -> float:
    """A finite float from `text`, else a LoaderError located at `where`."""
    try:
        value = float(text)
    except ValueError:
        raise LoaderError(where, f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise LoaderError(where, f"not a finite number: {text!r}")
    return value
