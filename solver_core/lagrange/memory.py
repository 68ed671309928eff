"""Untouched memory for the value tensors, in small pages.

numpy asks the kernel for huge pages on large arrays (madvise), and where the kernel has none free it
compacts memory at the first touch (THP defrag `madvise`): 1.3 s for the 0.6 GB of slices of a 5 s
solve at 1000 Irish cars, against 0.17-0.33 s in small pages, with the backward passes no slower
(0.14-0.17 s a waited-steps DP either way; 2026-12-17).
"""

from __future__ import annotations

import mmap
import sys
from contextlib import suppress

import numpy as np

#: Whether `fresh_memory` maps small pages (else numpy's own allocation).
SMALL_PAGES = True
#: Linux's MADV_WIPEONFORK (since 4.14), which Python's mmap module names only from 3.12.
_WIPEONFORK = 18 if sys.platform.startswith("linux") else None
#: Linux's MADV_POPULATE_WRITE (since 5.14): the pages made at once, in one call, instead of one fault
#: each at the first touch (0.32-0.35 s against 0.43-0.44 s for the 0.7 GB of slices of a 5 s solve at
#: 1000 Irish cars, AMD EPYC, 2026-12-18).
_POPULATE_WRITE = 23 if sys.platform.startswith("linux") else None


def fresh_memory(shape: int | tuple[int, ...], dtype: np.dtype | type, *, fill: float | None = None,
                 wipe_on_fork: bool = False, populate: bool = False) -> np.ndarray:
    """An array of `shape` and `dtype` in small pages (SMALL_PAGES), untouched, or filled with `fill`
    (its pages then made at once, as with `populate`: for memory about to be written whole).
    With `wipe_on_fork` a forked child sees zeros there instead of sharing the pages: for memory no
    child reads, whose next fill in this process would otherwise copy every page the child shares
    (0.24 s against 0.06 s for 0.4 GB)."""
    out = _untouched(int(np.prod(shape)), dtype, wipe_on_fork, populate or fill is not None).reshape(shape)
    if fill is not None:
        out.fill(fill)
    return out


def _untouched(size: int, dtype: np.dtype | type, wipe_on_fork: bool, populate: bool) -> np.ndarray:
    """`size` elements, mapped as `fresh_memory` says (with `populate` its pages made, zero)."""
    if not SMALL_PAGES or size == 0 or not hasattr(mmap, "MAP_ANONYMOUS"):  # (Windows: numpy's own)
        return np.empty(size, dtype=dtype)
    mem = mmap.mmap(-1, size * np.dtype(dtype).itemsize, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    advice = [getattr(mmap, "MADV_NOHUGEPAGE", None)]
    if wipe_on_fork:
        advice.append(getattr(mmap, "MADV_WIPEONFORK", _WIPEONFORK))
    if populate:  # after the page size is chosen (MAP_POPULATE would make them before the advice)
        advice.append(getattr(mmap, "MADV_POPULATE_WRITE", _POPULATE_WRITE))
    for a in advice:
        if a is not None:
            with suppress(OSError):  # a kernel without it: its default
                mem.madvise(a)
    return np.frombuffer(mem, dtype=dtype, count=size)
