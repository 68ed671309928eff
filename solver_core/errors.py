"""Errors raised by the model layer: every one names the offending field and the reason."""

from __future__ import annotations


class ModelError(ValueError):
    """Invalid model input; `field` is a dotted path (e.g. ``cars[3].destination``)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class LoaderError(ModelError):
    """A network or problem file that cannot be read; `field` locates the bad entry."""
