"""The cyclic garbage collector paused over work that makes many long-lived objects and must keep
to a time budget: its collections there find little to free but scan the whole heap."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector off meanwhile, on again after (if it was on before: nested
    pauses leave it to the outermost). Garbage without cycles is freed at once all the same; what the
    collector would have found is collected after, in the caller's time. Process-wide: other threads'
    collections wait too, and of two overlapping pauses in threads the first to end turns it on."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
